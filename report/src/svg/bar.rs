//! Grouped bar charts: one group per category along x, one bar per series in each group.
//! A missing value is marked "—" at the base rather than drawn as a zero-height bar, so
//! "undefined" is not read as "zero".

use super::axes::{self, extent, Frame};
use super::{c, clip, legend, legend_height, Anchor, LegendEntry, Svg, FONT, LEGEND_WIDTH};
use crate::format;
use crate::html::esc;

pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub groups: Vec<String>,
    /// Series labels and colours, in bar order within a group.
    pub series: Vec<(String, String)>,
    /// `values[group][series]`.
    pub values: Vec<Vec<Option<f64>>>,
    pub y_domain: Option<(f64, f64)>,
}

const MARGIN_LEFT: f64 = 62.0;
const MARGIN_TOP: f64 = 30.0;
const BAR: f64 = 16.0;
const GROUP_GAP: f64 = 18.0;
const PLOT_HEIGHT: f64 = 220.0;
const LABEL_CHARS: usize = 18;
/// A generous average glyph width at 11 px, so estimated label lengths err long.
const CHAR_W: f64 = 6.5;

/// Labels are turned 35° when there are many groups or long names, so they never overlap.
fn rotated(groups: &[String]) -> bool {
    groups.len() > 6 || groups.iter().any(|g| g.chars().count() > 10)
}

/// The drawn length of the longest label.
fn longest_label(groups: &[String]) -> f64 {
    let chars = groups
        .iter()
        .map(|g| g.chars().count().min(LABEL_CHARS))
        .max()
        .unwrap_or(0);
    chars as f64 * CHAR_W
}

fn bottom_margin(groups: &[String]) -> f64 {
    if !rotated(groups) {
        return 40.0;
    }
    // Turned by 35°, plus room for the tick.
    24.0 + longest_label(groups) * 0.574
}

/// Room on the left for the y axis, and for a turned first label that reaches past it.
fn left_margin(groups: &[String], first_centre: f64) -> f64 {
    if !rotated(groups) {
        return MARGIN_LEFT;
    }
    let reach = groups
        .first()
        .map(|g| clip(g, LABEL_CHARS).chars().count())
        .unwrap_or(0);
    MARGIN_LEFT.max(reach as f64 * CHAR_W * 0.819 - first_centre + 8.0)
}

fn frame(b: &BarChart, group_width: f64) -> Frame {
    let vals = b.values.iter().flatten().flatten().copied();
    let (lo, hi) = b
        .y_domain
        .or_else(|| extent(vals).map(|(lo, hi)| (lo.min(0.0), hi.max(0.0))))
        .unwrap_or((0.0, 1.0));
    let width = (group_width * b.groups.len() as f64).max(160.0);
    let left = left_margin(&b.groups, group_width / 2.0);
    let x = axes::ticks(0.0, 1.0, 1);
    Frame::new(
        (left, MARGIN_TOP, width, PLOT_HEIGHT),
        x,
        axes::ticks(lo, hi, 5),
    )
}

fn bar(svg: &mut Svg, f: &Frame, x: f64, v: f64, color: &str, tip: &str) {
    let zero = f.y.map(0.0_f64.clamp(f.y_ticks.lo, f.y_ticks.hi));
    let top = f.y.map(v);
    let (y, h) = (top.min(zero), (top - zero).abs());
    svg.push(&format!(
        "<rect class=\"bar\" x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"{color}\"><title>{}</title></rect>",
        c(x),
        c(y),
        c(BAR - 2.0),
        c(h),
        esc(tip)
    ));
}

fn group_label(svg: &mut Svg, f: &Frame, cx: f64, label: &str, turn: bool) {
    let y = f.bottom() + 14.0;
    let text = clip(label, LABEL_CHARS);
    if turn {
        let attr = format!(" transform=\"rotate(-35 {} {})\"", c(cx), c(y));
        svg.text_attr(cx, y, Anchor::End, FONT - 1.0, &text, &attr);
    } else {
        svg.text(cx, y + 2.0, Anchor::Middle, FONT - 1.0, &text);
    }
}

pub fn bar_chart(b: &BarChart) -> String {
    let n = b.series.len().max(1);
    let group_width = n as f64 * BAR + GROUP_GAP;
    let f = frame(b, group_width);
    let bottom = bottom_margin(&b.groups);
    let height = (MARGIN_TOP + PLOT_HEIGHT + bottom).max(MARGIN_TOP + legend_height(n));
    let mut svg = Svg::new(f.right() + 16.0 + LEGEND_WIDTH, height, "bars");
    axes::y_axis(&mut svg, &f, &b.y_label);
    svg.line((f.left, f.bottom()), (f.right(), f.bottom()), "#444", 1.0);
    let turn = rotated(&b.groups);
    for (g, name) in b.groups.iter().enumerate() {
        let x0 = f.left + g as f64 * group_width + GROUP_GAP / 2.0;
        for (s, (label, color)) in b.series.iter().enumerate() {
            let x = x0 + s as f64 * BAR;
            match b.values.get(g).and_then(|v| v.get(s)).copied().flatten() {
                Some(v) if v.is_finite() => {
                    let tip = format!("{name} · {label}: {}", format::num(v));
                    bar(&mut svg, &f, x, v, color, &tip);
                }
                _ => svg.text_attr(
                    x + BAR / 2.0 - 1.0,
                    f.bottom() - 3.0,
                    Anchor::Middle,
                    FONT - 2.0,
                    format::MISSING,
                    " class=\"missing\"",
                ),
            }
        }
        group_label(&mut svg, &f, x0 + n as f64 * BAR / 2.0, name, turn);
    }
    let entries: Vec<LegendEntry> = b
        .series
        .iter()
        .map(|(label, color)| LegendEntry {
            label: label.clone(),
            color: color.clone(),
            dashed: false,
            boxed: true,
        })
        .collect();
    legend(&mut svg, f.right() + 16.0, f.top, &entries);
    svg.finish(&b.title)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rect_per_defined_value_and_a_dash_per_missing_one() {
        let b = BarChart {
            title: "AP".into(),
            y_label: "AP".into(),
            groups: vec!["worker".into(), "<script>".into()],
            series: vec![("a".into(), "#111".into()), ("b".into(), "#222".into())],
            values: vec![vec![Some(0.5), Some(0.7)], vec![None, Some(0.1)]],
            y_domain: Some((0.0, 1.0)),
        };
        let out = bar_chart(&b);
        assert_eq!(out.matches("class=\"bar\"").count(), 3);
        assert_eq!(out.matches("class=\"missing\"").count(), 1);
        assert!(out.contains("&lt;script&gt;") && !out.contains("<script>"));
    }
}
