//! HTML building blocks: escaping, the page with its inline style, sections, paragraphs
//! and tables. Everything that comes from an input goes through [`esc`].

use std::fmt::Write;

/// Escapes text for HTML element content and quoted attribute values (and so for inline
/// SVG, which the HTML parser reads with the same rules).
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

// Small on purpose: the page must render the same anywhere, offline, with no assets.
const STYLE: &str = "\
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,'Helvetica Neue',Arial,sans-serif;\
margin:2rem auto;max-width:1200px;padding:0 1rem;color:#1d1d1f;line-height:1.4}\
h1{font-size:1.6rem;margin-bottom:.2rem}h2{font-size:1.25rem;border-bottom:1px solid #ccc;\
padding-bottom:.2rem;margin-top:2.2rem}h3{font-size:1rem;margin:1.2rem 0 .4rem}\
table{border-collapse:collapse;margin:.5rem 0 1rem;font-size:.85rem}\
th,td{border:1px solid #bbb;padding:.2rem .5rem;text-align:left;vertical-align:top}\
th{background:#f0f0f2}td.n{text-align:right;font-variant-numeric:tabular-nums}\
code{font-family:ui-monospace,SFMono-Regular,Menlo,Consolas,monospace;font-size:.8rem;\
word-break:break-all}p.note{color:#555;font-style:italic}\
svg.plot{display:block;max-width:100%;height:auto;margin:.5rem 0 1rem}\
.plots{display:flex;flex-wrap:wrap;gap:0 1rem}nav a{margin-right:.8rem}";

/// The whole page: one document with the style inline and no external references.
pub fn page(title: &str, nav: &[(&str, &str)], body: &str) -> String {
    let mut links = String::new();
    for (id, heading) in nav {
        let _ = write!(links, "<a href=\"#{}\">{}</a>", esc(id), esc(heading));
    }
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <title>{t}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{t}</h1>\n\
         <nav>{links}</nav>\n{body}</body>\n</html>\n",
        t = esc(title)
    )
}

/// A `<section>` with its id (the report's contract) and heading.
pub fn section(id: &str, heading: &str, body: &str) -> String {
    format!(
        "<section id=\"{}\">\n<h2>{}</h2>\n{body}</section>\n",
        esc(id),
        esc(heading)
    )
}

pub fn h3(text: &str) -> String {
    format!("<h3>{}</h3>\n", esc(text))
}

pub fn para(text: &str) -> String {
    format!("<p>{}</p>\n", esc(text))
}

/// A remark on what is absent or left out, set apart from the findings.
pub fn note(text: &str) -> String {
    format!("<p class=\"note\">{}</p>\n", esc(text))
}

/// Plots side by side where the page is wide enough.
pub fn plots(svgs: &[String]) -> String {
    format!("<div class=\"plots\">\n{}</div>\n", svgs.concat())
}

/// Characters of a [`Cell::Short`] id that are shown.
const SHORT: usize = 12;

/// A table cell; text is escaped, numbers are right-aligned, code is monospaced.
pub enum Cell {
    Text(String),
    Num(String),
    Code(String),
    /// A long id shown by its first characters, the whole id in its tooltip.
    Short(String),
}

impl Cell {
    pub fn text(s: impl Into<String>) -> Cell {
        Cell::Text(s.into())
    }

    pub fn num(s: impl Into<String>) -> Cell {
        Cell::Num(s.into())
    }

    pub fn code(s: impl Into<String>) -> Cell {
        Cell::Code(s.into())
    }

    fn render(&self) -> String {
        match self {
            Cell::Short(s) if s.chars().count() > SHORT => {
                let short: String = s.chars().take(SHORT).collect();
                format!(
                    "<td><code title=\"{}\">{}…</code></td>",
                    esc(s),
                    esc(&short)
                )
            }
            Cell::Short(s) => format!("<td><code>{}</code></td>", esc(s)),
            Cell::Text(s) => format!("<td>{}</td>", esc(s)),
            Cell::Num(s) => format!("<td class=\"n\">{}</td>", esc(s)),
            Cell::Code(s) => format!("<td><code>{}</code></td>", esc(s)),
        }
    }
}

/// A table with a header row; `class` lets tests and readers find it.
pub fn table(class: &str, head: &[&str], rows: &[Vec<Cell>]) -> String {
    let mut out = format!("<table class=\"{}\">\n<thead><tr>", esc(class));
    for h in head {
        let _ = write!(out, "<th>{}</th>", esc(h));
    }
    out.push_str("</tr></thead>\n<tbody>\n");
    for row in rows {
        out.push_str("<tr>");
        for c in row {
            out.push_str(&c.render());
        }
        out.push_str("</tr>\n");
    }
    out.push_str("</tbody>\n</table>\n");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(
            esc(r#"<script>"a" & 'b'</script>"#),
            "&lt;script&gt;&quot;a&quot; &amp; &#39;b&#39;&lt;/script&gt;"
        );
    }

    #[test]
    fn table_escapes_every_cell() {
        let t = table(
            "t",
            &["a<b"],
            &[vec![
                Cell::text("<i>"),
                Cell::num("1"),
                Cell::code("&"),
                Cell::Short("0123456789abcdef".into()),
            ]],
        );
        assert!(t.contains("<code title=\"0123456789abcdef\">0123456789ab…</code>"));
        assert!(t.contains("<th>a&lt;b</th>"));
        assert!(t.contains("<td>&lt;i&gt;</td><td class=\"n\">1</td><td><code>&amp;</code></td>"));
    }
}
