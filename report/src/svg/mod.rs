//! A small SVG plotting kit for the report: an element buffer ([`Svg`]), axes with nice
//! ticks ([`axes`]), line plots, grouped bar charts, a forest plot of deltas and a heat
//! table. Output is plain text with coordinates rounded to 0.1 px, so the same data always
//! gives the same bytes; all text goes through HTML escaping.

pub mod axes;
pub mod bar;
pub mod forest;
pub mod heat;
pub mod line;

use crate::html::esc;
use std::fmt::Write;

/// Tableau 10: distinguishable, and readable on white and in greyscale print.
pub const PALETTE_LEN: usize = 10;
const PALETTE: [&str; PALETTE_LEN] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

pub fn color(i: usize) -> &'static str {
    PALETTE[i % PALETTE.len()]
}

pub const FONT: f64 = 12.0;

/// A coordinate, rounded so output does not depend on float noise past what is visible.
pub fn c(v: f64) -> String {
    let s = format!("{v:.1}");
    match s.strip_suffix(".0") {
        Some(t) if t != "-0" => t.to_string(),
        Some(_) => "0".to_string(),
        None => s,
    }
}

/// Cuts long labels so they fit their slot; the full text stays in the element's title.
pub fn clip(s: &str, max: usize) -> String {
    if s.chars().count() <= max {
        s.to_string()
    } else {
        let mut t: String = s.chars().take(max.saturating_sub(1)).collect();
        t.push('…');
        t
    }
}

#[derive(Clone, Copy)]
pub enum Anchor {
    Start,
    Middle,
    End,
}

impl Anchor {
    fn name(self) -> &'static str {
        match self {
            Anchor::Start => "start",
            Anchor::Middle => "middle",
            Anchor::End => "end",
        }
    }
}

/// An SVG document being built: elements are appended in drawing order.
pub struct Svg {
    width: f64,
    height: f64,
    kind: &'static str,
    body: String,
}

impl Svg {
    /// `kind` (`line`, `bars`, `forest`, `heat`) lets tests and styles tell plots apart.
    pub fn new(width: f64, height: f64, kind: &'static str) -> Svg {
        Svg {
            width,
            height,
            kind,
            body: String::new(),
        }
    }

    pub fn push(&mut self, element: &str) {
        self.body.push_str(element);
        self.body.push('\n');
    }

    pub fn text(&mut self, x: f64, y: f64, anchor: Anchor, size: f64, text: &str) {
        self.text_attr(x, y, anchor, size, text, "");
    }

    /// Text with extra attributes (already escaped, built by this crate).
    pub fn text_attr(&mut self, x: f64, y: f64, anchor: Anchor, size: f64, text: &str, attr: &str) {
        let _ = writeln!(
            self.body,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"{}\" font-size=\"{}\"{attr}>{}</text>",
            c(x),
            c(y),
            anchor.name(),
            c(size),
            esc(text)
        );
    }

    pub fn line(&mut self, (x1, y1): (f64, f64), (x2, y2): (f64, f64), stroke: &str, width: f64) {
        let _ = writeln!(
            self.body,
            "<line x1=\"{}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"{stroke}\" stroke-width=\"{}\"/>",
            c(x1),
            c(y1),
            c(x2),
            c(y2),
            c(width)
        );
    }

    /// The plot's title, drawn at the top and also its accessible name.
    pub fn finish(self, title: &str) -> String {
        let (w, h) = (c(self.width), c(self.height));
        format!(
            "<svg class=\"plot\" data-kind=\"{kind}\" xmlns=\"http://www.w3.org/2000/svg\" \
             width=\"{w}\" height=\"{h}\" viewBox=\"0 0 {w} {h}\" role=\"img\">\n\
             <title>{t}</title>\n<rect width=\"100%\" height=\"100%\" fill=\"#fff\"/>\n\
             <text x=\"{x}\" y=\"18\" text-anchor=\"middle\" font-size=\"14\" \
             font-weight=\"600\">{t}</text>\n{body}</svg>\n",
            kind = self.kind,
            t = esc(title),
            x = c(self.width / 2.0),
            body = self.body
        )
    }
}

/// One legend entry: a swatch (line, dashed line or box) and its label.
pub struct LegendEntry {
    pub label: String,
    pub color: String,
    pub dashed: bool,
    pub boxed: bool,
}

pub const LEGEND_WIDTH: f64 = 190.0;
const LEGEND_ROW: f64 = 16.0;

/// Height a legend of `n` entries needs.
pub fn legend_height(n: usize) -> f64 {
    n as f64 * LEGEND_ROW + 8.0
}

/// Draws a legend with its top-left corner at (`x`, `y`).
pub fn legend(svg: &mut Svg, x: f64, y: f64, entries: &[LegendEntry]) {
    for (i, e) in entries.iter().enumerate() {
        let cy = y + 8.0 + i as f64 * LEGEND_ROW;
        let swatch = if e.boxed {
            format!(
                "<rect x=\"{}\" y=\"{}\" width=\"12\" height=\"10\" fill=\"{}\"/>",
                c(x),
                c(cy - 5.0),
                e.color
            )
        } else {
            format!(
                "<line x1=\"{}\" y1=\"{y}\" x2=\"{}\" y2=\"{y}\" stroke=\"{}\" stroke-width=\"2.5\"{}/>",
                c(x),
                c(x + 18.0),
                e.color,
                if e.dashed { " stroke-dasharray=\"5 3\"" } else { "" },
                y = c(cy)
            )
        };
        svg.push(&format!(
            "<g class=\"legend-entry\"><title>{}</title>{swatch}",
            esc(&e.label)
        ));
        svg.text(x + 24.0, cy + 4.0, Anchor::Start, 11.0, &clip(&e.label, 28));
        svg.push("</g>");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_are_compact_and_stable() {
        assert_eq!(c(1.0), "1");
        assert_eq!(c(1.25), "1.2");
        assert_eq!(c(-0.01), "0");
        assert_eq!(c(12.34), "12.3");
    }

    #[test]
    fn finished_svg_has_class_title_and_escaped_text() {
        let mut s = Svg::new(100.0, 50.0, "line");
        s.text(1.0, 2.0, Anchor::Start, FONT, "<b>");
        let out = s.finish("a & b");
        assert!(out.starts_with("<svg class=\"plot\" data-kind=\"line\""));
        assert!(out.contains("<title>a &amp; b</title>"));
        assert!(out.contains("&lt;b&gt;") && !out.contains("<b>"));
    }

    #[test]
    fn clip_keeps_short_labels() {
        assert_eq!(clip("abc", 5), "abc");
        assert_eq!(clip("abcdef", 4), "abc…");
    }
}
