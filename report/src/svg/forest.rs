//! A forest plot of A/B deltas: one row per metric, the delta as a dot with its confidence
//! interval as whiskers. Metrics have different units and sizes (AP in [0, 1], MADE in
//! metres, lead time in seconds), so each row has its own symmetric scale
//! ±max(|Δ|, |CI|) around zero; the numbers themselves are printed at the row's end.

use super::{c, clip, Anchor, Svg, FONT};
use crate::html::esc;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tone {
    /// B is better (an improvement).
    Better,
    /// A is better (a regression of B).
    Worse,
    Neutral,
}

impl Tone {
    fn color(self) -> &'static str {
        match self {
            Tone::Better => "#2e7d32",
            Tone::Worse => "#c62828",
            Tone::Neutral => "#777",
        }
    }
}

pub struct ForestRow {
    pub label: String,
    pub delta: Option<f64>,
    pub lo: Option<f64>,
    pub hi: Option<f64>,
    pub tone: Tone,
    /// The numbers, printed to the right of the row.
    pub note: String,
}

const LABEL_W: f64 = 230.0;
const PLOT_W: f64 = 340.0;
const NOTE_W: f64 = 290.0;
const ROW: f64 = 20.0;
const TOP: f64 = 48.0;

/// The half-width of a row's scale: the largest magnitude it must show.
fn half_range(r: &ForestRow) -> f64 {
    let m = [r.delta, r.lo, r.hi]
        .into_iter()
        .flatten()
        .filter(|v| v.is_finite())
        .fold(0.0_f64, |m, v| m.max(v.abs()));
    if m > 0.0 {
        m * 1.05
    } else {
        1.0
    }
}

fn draw_row(svg: &mut Svg, i: usize, r: &ForestRow) {
    let y = TOP + i as f64 * ROW + ROW / 2.0;
    let half = half_range(r);
    let x = |v: f64| LABEL_W + PLOT_W / 2.0 + v / half * (PLOT_W / 2.0 - 8.0);
    let color = r.tone.color();
    svg.push(&format!(
        "<g class=\"forest-row\"><title>{}: {}</title>",
        esc(&r.label),
        esc(&r.note)
    ));
    svg.text(
        LABEL_W - 8.0,
        y + 4.0,
        Anchor::End,
        FONT - 1.0,
        &clip(&r.label, 34),
    );
    if let (Some(lo), Some(hi)) = (
        r.lo.filter(|v| v.is_finite()),
        r.hi.filter(|v| v.is_finite()),
    ) {
        svg.line((x(lo), y), (x(hi), y), color, 1.5);
        svg.line((x(lo), y - 4.0), (x(lo), y + 4.0), color, 1.5);
        svg.line((x(hi), y - 4.0), (x(hi), y + 4.0), color, 1.5);
    }
    match r.delta.filter(|v| v.is_finite()) {
        Some(d) => svg.push(&format!(
            "<circle class=\"delta\" cx=\"{}\" cy=\"{}\" r=\"4\" fill=\"{color}\"/>",
            c(x(d)),
            c(y)
        )),
        None => svg.text(x(0.0), y + 4.0, Anchor::Middle, FONT - 1.0, "—"),
    }
    svg.text(
        LABEL_W + PLOT_W + 10.0,
        y + 4.0,
        Anchor::Start,
        FONT - 1.0,
        &r.note,
    );
    svg.push("</g>");
}

pub fn forest_plot(title: &str, rows: &[ForestRow]) -> String {
    let height = TOP + rows.len() as f64 * ROW + 16.0;
    let mut svg = Svg::new(LABEL_W + PLOT_W + NOTE_W, height, "forest");
    let mid = LABEL_W + PLOT_W / 2.0;
    svg.text(
        mid,
        36.0,
        Anchor::Middle,
        FONT - 1.0,
        "Δ = B − A, each row on its own scale ±max(|Δ|, |CI|)",
    );
    for (i, _) in rows.iter().enumerate().filter(|(i, _)| i % 2 == 1) {
        svg.push(&format!(
            "<rect x=\"0\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"#f6f6f8\"/>",
            c(TOP + i as f64 * ROW),
            c(LABEL_W + PLOT_W + NOTE_W),
            c(ROW)
        ));
    }
    svg.line((mid, TOP - 4.0), (mid, height - 12.0), "#999", 1.0);
    for (i, r) in rows.iter().enumerate() {
        draw_row(&mut svg, i, r);
    }
    svg.finish(title)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_row_per_metric_and_missing_delta_drawn_as_dash() {
        let rows = vec![
            ForestRow {
                label: "coco AP".into(),
                delta: Some(0.02),
                lo: Some(-0.01),
                hi: Some(0.05),
                tone: Tone::Better,
                note: "0.02".into(),
            },
            ForestRow {
                label: "MADE_m".into(),
                delta: None,
                lo: None,
                hi: None,
                tone: Tone::Neutral,
                note: "—".into(),
            },
        ];
        let out = forest_plot("deltas", &rows);
        assert_eq!(out.matches("class=\"forest-row\"").count(), 2);
        assert_eq!(out.matches("class=\"delta\"").count(), 1);
        assert!(half_range(&rows[0]) > 0.05);
        assert_eq!(half_range(&rows[1]), 1.0);
    }
}
