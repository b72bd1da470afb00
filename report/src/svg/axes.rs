//! Linear scales, "nice" ticks (1, 2, 5 × 10ᵏ) and drawing a plot's axes.

use super::{c, Anchor, Svg, FONT};

/// Maps the data interval [d0, d1] onto the pixel interval [r0, r1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scale {
    pub d0: f64,
    pub d1: f64,
    pub r0: f64,
    pub r1: f64,
}

impl Scale {
    pub fn map(&self, v: f64) -> f64 {
        let span = self.d1 - self.d0;
        if span == 0.0 {
            return (self.r0 + self.r1) / 2.0;
        }
        self.r0 + (v - self.d0) / span * (self.r1 - self.r0)
    }
}

/// Ticks covering a domain, and the decimals their labels need.
#[derive(Clone, Debug, PartialEq)]
pub struct Ticks {
    pub lo: f64,
    pub hi: f64,
    pub values: Vec<f64>,
    pub decimals: usize,
}

impl Ticks {
    pub fn label(&self, v: f64) -> String {
        let s = format!("{v:.prec$}", prec = self.decimals);
        if s.trim_start_matches('-')
            .chars()
            .all(|ch| ch == '0' || ch == '.')
        {
            "0".to_string()
        } else {
            s
        }
    }
}

fn nice_step(span: f64, count: usize) -> f64 {
    let raw = span / count.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let m = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    m * mag
}

/// About `count` ticks over [lo, hi], the domain widened to whole steps. A degenerate or
/// non-finite domain becomes a unit interval so a plot of one constant still draws.
pub fn ticks(lo: f64, hi: f64, count: usize) -> Ticks {
    let (lo, hi) = match (lo.is_finite() && hi.is_finite(), hi - lo) {
        (false, _) => (0.0, 1.0),
        (true, d) if d <= 0.0 => (lo - 0.5, lo + 0.5),
        _ => (lo, hi),
    };
    let step = nice_step(hi - lo, count);
    // Whole multiples of the step, so no tick label carries accumulated rounding.
    let k0 = (lo / step + 1e-9).floor() as i64;
    let k1 = (hi / step - 1e-9).ceil() as i64;
    let values: Vec<f64> = (k0..=k1).map(|k| k as f64 * step).collect();
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    Ticks {
        lo: k0 as f64 * step,
        hi: k1 as f64 * step,
        values,
        decimals,
    }
}

/// The finite extent of `values`, if any.
pub fn extent(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// The plot area (inside the margins) with its scales.
#[derive(Clone, Debug)]
pub struct Frame {
    pub left: f64,
    pub top: f64,
    pub width: f64,
    pub height: f64,
    pub x: Scale,
    pub y: Scale,
    pub x_ticks: Ticks,
    pub y_ticks: Ticks,
}

impl Frame {
    /// A frame whose scales cover the tick domains; y grows upwards.
    pub fn new(area: (f64, f64, f64, f64), x_ticks: Ticks, y_ticks: Ticks) -> Frame {
        let (left, top, width, height) = area;
        Frame {
            left,
            top,
            width,
            height,
            x: Scale {
                d0: x_ticks.lo,
                d1: x_ticks.hi,
                r0: left,
                r1: left + width,
            },
            y: Scale {
                d0: y_ticks.lo,
                d1: y_ticks.hi,
                r0: top + height,
                r1: top,
            },
            x_ticks,
            y_ticks,
        }
    }

    pub fn bottom(&self) -> f64 {
        self.top + self.height
    }

    pub fn right(&self) -> f64 {
        self.left + self.width
    }
}

const GRID: &str = "#e5e5e5";
const AXIS: &str = "#444";

/// Horizontal grid lines and the y axis with its ticks, labels and title.
pub fn y_axis(svg: &mut Svg, f: &Frame, label: &str) {
    for &v in &f.y_ticks.values {
        let y = f.y.map(v);
        svg.line((f.left, y), (f.right(), y), GRID, 1.0);
        svg.line((f.left - 4.0, y), (f.left, y), AXIS, 1.0);
        svg.text(
            f.left - 7.0,
            y + 4.0,
            Anchor::End,
            FONT - 1.0,
            &f.y_ticks.label(v),
        );
    }
    svg.line((f.left, f.top), (f.left, f.bottom()), AXIS, 1.0);
    let (x, y) = (f.left - 44.0, f.top + f.height / 2.0);
    let rotate = format!(" transform=\"rotate(-90 {} {})\"", c(x), c(y));
    svg.text_attr(x, y, Anchor::Middle, FONT, label, &rotate);
}

/// The x axis with numeric ticks, labels and title.
pub fn x_axis(svg: &mut Svg, f: &Frame, label: &str) {
    let b = f.bottom();
    for &v in &f.x_ticks.values {
        let x = f.x.map(v);
        svg.line((x, b), (x, b + 4.0), AXIS, 1.0);
        svg.text(x, b + 16.0, Anchor::Middle, FONT - 1.0, &f.x_ticks.label(v));
    }
    svg.line((f.left, b), (f.right(), b), AXIS, 1.0);
    svg.text(
        f.left + f.width / 2.0,
        b + 34.0,
        Anchor::Middle,
        FONT,
        label,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice_and_cover_the_domain() {
        let t = ticks(0.0, 1.0, 5);
        assert_eq!(t.values, vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]);
        assert_eq!(t.label(t.values[3]), "0.6");
        let t = ticks(3.2, 47.0, 5);
        assert_eq!((t.lo, t.hi), (0.0, 50.0));
        assert_eq!(t.decimals, 0);
        let t = ticks(2.0, 2.0, 5);
        assert!(t.lo < 2.0 && t.hi > 2.0);
        let t = ticks(f64::NAN, 1.0, 5);
        assert_eq!((t.lo, t.hi), (0.0, 1.0));
        assert_eq!(ticks(-1.0, 1.0, 4).label(-0.0), "0");
    }

    #[test]
    fn scale_maps_ends_and_flips_y() {
        let f = Frame::new(
            (10.0, 20.0, 100.0, 50.0),
            ticks(0.0, 1.0, 5),
            ticks(0.0, 10.0, 5),
        );
        assert_eq!(f.x.map(0.0), 10.0);
        assert_eq!(f.x.map(1.0), 110.0);
        assert_eq!(f.y.map(0.0), 70.0);
        assert_eq!(f.y.map(10.0), 20.0);
    }

    #[test]
    fn extent_skips_non_finite() {
        assert_eq!(
            extent([1.0, f64::NAN, -2.0, f64::INFINITY]),
            Some((-2.0, 1.0))
        );
        assert_eq!(extent(Vec::<f64>::new()), None);
    }
}
