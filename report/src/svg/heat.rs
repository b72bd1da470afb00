//! A heat table for a confusion matrix: truth rows × predicted columns, each cell shaded
//! by its share of the row (so a rare truth class is as readable as a common one), the
//! diagonal in blue and the errors in red.

use super::{c, Anchor, Svg, FONT};
use crate::format;
use crate::html::esc;

pub struct HeatTable {
    pub title: String,
    pub row_axis: String,
    pub col_axis: String,
    pub rows: Vec<String>,
    pub cols: Vec<String>,
    /// `values[row][col]`.
    pub values: Vec<Vec<Option<f64>>>,
}

const CELL_W: f64 = 110.0;
const CELL_H: f64 = 44.0;
const LEFT: f64 = 130.0;
const TOP: f64 = 64.0;

fn share(values: &[Option<f64>], v: f64) -> f64 {
    let total: f64 = values.iter().flatten().filter(|x| x.is_finite()).sum();
    if total > 0.0 {
        v / total
    } else {
        0.0
    }
}

fn cell(svg: &mut Svg, h: &HeatTable, r: usize, k: usize) {
    let row = &h.values[r];
    let v = row.get(k).copied().flatten().filter(|v| v.is_finite());
    let s = v.map(|v| share(row, v)).unwrap_or(0.0);
    let (x, y) = (LEFT + k as f64 * CELL_W, TOP + r as f64 * CELL_H);
    let hue = if r == k { "#2b6cb0" } else { "#c53030" };
    let tip = format!(
        "{} {} → {} {}: {}",
        h.row_axis,
        h.rows[r],
        h.col_axis,
        h.cols[k],
        format::opt(v)
    );
    let opacity = format!("{:.3}", 0.06 + 0.84 * s);
    svg.push(&format!(
        "<g class=\"cell\"><title>{}</title><rect x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" \
         fill=\"{hue}\" fill-opacity=\"{opacity}\" stroke=\"#bbb\"/>",
        esc(&tip),
        c(x),
        c(y),
        c(CELL_W),
        c(CELL_H),
    ));
    let ink = if s > 0.5 { " fill=\"#fff\"" } else { "" };
    let (cx, cy) = (x + CELL_W / 2.0, y + CELL_H / 2.0);
    svg.text_attr(cx, cy, Anchor::Middle, FONT + 1.0, &format::opt(v), ink);
    let pct = v.map(|_| format::percent(s)).unwrap_or_default();
    svg.text_attr(cx, cy + 14.0, Anchor::Middle, FONT - 2.0, &pct, ink);
    svg.push("</g>");
}

pub fn heat_table(h: &HeatTable) -> String {
    let width = LEFT + h.cols.len() as f64 * CELL_W + 20.0;
    let height = TOP + h.rows.len() as f64 * CELL_H + 20.0;
    let mut svg = Svg::new(width, height, "heat");
    let mid_x = LEFT + h.cols.len() as f64 * CELL_W / 2.0;
    svg.text(mid_x, 38.0, Anchor::Middle, FONT, &h.col_axis);
    for (k, name) in h.cols.iter().enumerate() {
        let x = LEFT + k as f64 * CELL_W + CELL_W / 2.0;
        svg.text(x, TOP - 8.0, Anchor::Middle, FONT - 1.0, name);
    }
    for (r, name) in h.rows.iter().enumerate() {
        let y = TOP + r as f64 * CELL_H + CELL_H / 2.0 + 4.0;
        svg.text(LEFT - 8.0, y, Anchor::End, FONT - 1.0, name);
        for k in 0..h.cols.len() {
            cell(&mut svg, h, r, k);
        }
    }
    let (x, y) = (16.0, TOP + h.rows.len() as f64 * CELL_H / 2.0);
    let rotate = format!(" transform=\"rotate(-90 {} {})\"", c(x), c(y));
    svg.text_attr(x, y, Anchor::Middle, FONT, &h.row_axis, &rotate);
    svg.finish(&h.title)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nine_cells_shaded_by_row_share() {
        let levels: Vec<String> = ["safe", "cautious", "hazardous"].map(String::from).to_vec();
        let h = HeatTable {
            title: "verdicts".into(),
            row_axis: "truth".into(),
            col_axis: "predicted".into(),
            rows: levels.clone(),
            cols: levels,
            values: vec![
                vec![Some(8.0), Some(2.0), Some(0.0)],
                vec![Some(1.0), Some(3.0), None],
                vec![Some(0.0), Some(0.0), Some(0.0)],
            ],
        };
        let out = heat_table(&h);
        assert_eq!(out.matches("class=\"cell\"").count(), 9);
        assert!(
            out.contains("fill-opacity=\"0.732\""),
            "80 % of the safe row"
        );
        assert_eq!(share(&h.values[2], 0.0), 0.0);
    }
}
