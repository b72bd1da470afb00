//! Line plots: several series, each drawn as one or more polylines (a gap in the data
//! breaks the line instead of bridging it), with a legend on the right.

use super::axes::{self, extent, Frame};
use super::{c, legend, legend_height, LegendEntry, Svg, LEGEND_WIDTH};
use crate::html::esc;
use std::fmt::Write;

pub struct Series {
    pub label: String,
    pub color: String,
    pub dashed: bool,
    /// Runs of consecutive points; a missing value ends one and starts the next.
    pub segments: Vec<Vec<(f64, f64)>>,
}

impl Series {
    /// A series from optional y values: `None` breaks the line.
    pub fn from_optional(
        label: String,
        color: &str,
        dashed: bool,
        points: impl IntoIterator<Item = (f64, Option<f64>)>,
    ) -> Series {
        let mut segments = vec![];
        let mut current: Vec<(f64, f64)> = vec![];
        for (x, y) in points {
            match y.filter(|v| v.is_finite()) {
                Some(y) if x.is_finite() => current.push((x, y)),
                _ if !current.is_empty() => segments.push(std::mem::take(&mut current)),
                _ => {}
            }
        }
        if !current.is_empty() {
            segments.push(current);
        }
        Series {
            label,
            color: color.to_string(),
            dashed,
            segments,
        }
    }

    fn points(&self) -> impl Iterator<Item = &(f64, f64)> {
        self.segments.iter().flatten()
    }
}

pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed domains (e.g. [0, 1] for precision and recall); otherwise the data's extent.
    pub x_domain: Option<(f64, f64)>,
    pub y_domain: Option<(f64, f64)>,
    /// Whether the y domain should reach down to zero (distances, errors).
    pub y_from_zero: bool,
    /// Marks every point, for short series where the points are the data.
    pub markers: bool,
    pub width: f64,
    pub height: f64,
}

const MARGIN_LEFT: f64 = 62.0;
const MARGIN_TOP: f64 = 30.0;
const MARGIN_BOTTOM: f64 = 46.0;

fn frame(p: &LinePlot, height: f64) -> Frame {
    let xs = || p.series.iter().flat_map(|s| s.points().map(|q| q.0));
    let ys = || p.series.iter().flat_map(|s| s.points().map(|q| q.1));
    let (x0, x1) = p.x_domain.or_else(|| extent(xs())).unwrap_or((0.0, 1.0));
    let (mut y0, y1) = p.y_domain.or_else(|| extent(ys())).unwrap_or((0.0, 1.0));
    if p.y_from_zero && p.y_domain.is_none() {
        y0 = y0.min(0.0);
    }
    let area = (
        MARGIN_LEFT,
        MARGIN_TOP,
        p.width - MARGIN_LEFT - LEGEND_WIDTH - 10.0,
        height - MARGIN_TOP - MARGIN_BOTTOM,
    );
    Frame::new(area, axes::ticks(x0, x1, 6), axes::ticks(y0, y1, 5))
}

/// Keeps, per pixel column, the first, lowest, highest and last point: a long series
/// shrinks to a few points per pixel and looks exactly as drawn in full.
pub fn decimate(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    let mut i = 0;
    while i < points.len() {
        let col = points[i].0.floor();
        let mut j = i;
        while j < points.len() && points[j].0.floor() == col {
            j += 1;
        }
        let bucket = &points[i..j];
        let lowest = bucket
            .iter()
            .enumerate()
            .min_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let highest = bucket
            .iter()
            .enumerate()
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1));
        let mut keep: Vec<usize> = vec![0, bucket.len() - 1];
        keep.extend(lowest.map(|l| l.0));
        keep.extend(highest.map(|h| h.0));
        keep.sort_unstable();
        keep.dedup();
        out.extend(keep.into_iter().map(|k| bucket[k]));
        i = j;
    }
    out
}

fn draw_series(svg: &mut Svg, f: &Frame, s: &Series, markers: bool) {
    let dash = if s.dashed {
        " stroke-dasharray=\"6 4\""
    } else {
        ""
    };
    let mut g = format!(
        "<g class=\"series\" data-label=\"{l}\"><title>{l}</title>",
        l = esc(&s.label)
    );
    for seg in &s.segments {
        let px: Vec<(f64, f64)> = seg.iter().map(|&(x, y)| (f.x.map(x), f.y.map(y))).collect();
        let px = decimate(&px);
        let pts: Vec<String> = px
            .iter()
            .map(|&(x, y)| format!("{},{}", c(x), c(y)))
            .collect();
        if px.len() > 1 {
            let _ = write!(
                g,
                "<polyline class=\"line\" fill=\"none\" stroke=\"{}\" stroke-width=\"2\"{dash} points=\"{}\"/>",
                s.color,
                pts.join(" ")
            );
        }
        // A lone point has no line to show it, so it always gets a marker.
        if markers || px.len() == 1 {
            for (x, y) in &px {
                let _ = write!(
                    g,
                    "<circle class=\"marker\" cx=\"{}\" cy=\"{}\" r=\"2.5\" fill=\"{}\"/>",
                    c(*x),
                    c(*y),
                    s.color
                );
            }
        }
    }
    g.push_str("</g>");
    svg.push(&g);
}

pub fn line_plot(p: &LinePlot) -> String {
    let n = p.series.len();
    let height = p.height.max(MARGIN_TOP + legend_height(n));
    let f = frame(p, height);
    let mut svg = Svg::new(p.width, height, "line");
    axes::y_axis(&mut svg, &f, &p.y_label);
    axes::x_axis(&mut svg, &f, &p.x_label);
    for s in &p.series {
        draw_series(&mut svg, &f, s, p.markers);
    }
    let entries: Vec<LegendEntry> = p
        .series
        .iter()
        .map(|s| LegendEntry {
            label: s.label.clone(),
            color: s.color.clone(),
            dashed: s.dashed,
            boxed: false,
        })
        .collect();
    legend(&mut svg, f.right() + 16.0, f.top, &entries);
    svg.finish(&p.title)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_split_series_into_segments() {
        let s = Series::from_optional(
            "a".into(),
            "#000",
            false,
            [
                (0.0, Some(1.0)),
                (1.0, None),
                (2.0, Some(2.0)),
                (3.0, Some(f64::NAN)),
                (4.0, Some(3.0)),
                (5.0, Some(4.0)),
            ],
        );
        assert_eq!(
            s.segments,
            vec![
                vec![(0.0, 1.0)],
                vec![(2.0, 2.0)],
                vec![(4.0, 3.0), (5.0, 4.0)]
            ]
        );
    }

    #[test]
    fn decimation_keeps_extremes_per_pixel() {
        let pts: Vec<(f64, f64)> = (0..1000)
            .map(|i| (i as f64 / 100.0, (i % 7) as f64))
            .collect();
        let d = decimate(&pts);
        assert!(d.len() <= 40, "{}", d.len());
        assert_eq!(d.first(), pts.first());
        assert_eq!(d.last(), pts.last());
        assert!(d.iter().any(|p| p.1 == 6.0) && d.iter().any(|p| p.1 == 0.0));
    }

    #[test]
    fn plot_has_one_group_per_series_and_lone_points_get_markers() {
        let p = LinePlot {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            series: vec![
                Series::from_optional(
                    "a".into(),
                    "#111",
                    false,
                    [(0.0, Some(1.0)), (1.0, Some(2.0))],
                ),
                Series::from_optional("b".into(), "#222", true, [(0.5, Some(1.5))]),
            ],
            x_domain: None,
            y_domain: None,
            y_from_zero: true,
            markers: false,
            width: 600.0,
            height: 300.0,
        };
        let out = line_plot(&p);
        assert_eq!(out.matches("class=\"series\"").count(), 2);
        assert_eq!(out.matches("<polyline").count(), 1);
        assert_eq!(out.matches("class=\"marker\"").count(), 1);
    }
}
