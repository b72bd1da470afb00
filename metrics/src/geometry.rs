//! Box geometry shared by the detection and relation metrics.

use schemas::proto::Box2D;

/// How a box's extent turns into an area.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum AreaConvention {
    /// `w * h`: COCO, and every box in metres or sub-pixel coordinates.
    #[default]
    Continuous,
    /// `(w + 1) * (h + 1)`: the PASCAL VOC devkit, whose boxes are inclusive pixel indices
    /// (a box from column 10 to column 10 is one pixel wide).
    PlusOne,
}

impl AreaConvention {
    fn extra(self) -> f64 {
        match self {
            AreaConvention::Continuous => 0.0,
            AreaConvention::PlusOne => 1.0,
        }
    }

    /// Area of an `[x, y, w, h]` box.
    pub fn area(self, b: &[f64; 4]) -> f64 {
        let e = self.extra();
        (b[2] + e) * (b[3] + e)
    }
}

/// Intersection over union of two boxes with continuous (non-+1) areas; 0 for empty boxes.
pub fn iou(a: &Box2D, b: &Box2D) -> f64 {
    iou_with(
        &[a.x, a.y, a.width, a.height],
        &[b.x, b.y, b.width, b.height],
        AreaConvention::Continuous,
        false,
    )
}

/// IoU of a detection `d` and a ground truth `g`, both `[x, y, w, h]`.
///
/// The arithmetic follows pycocotools' `bbIou` operation for operation (so that a value
/// that lands exactly on a threshold compares the same way). With `crowd` the union is the
/// detection's own area, as COCO does for `iscrowd` regions.
pub fn iou_with(d: &[f64; 4], g: &[f64; 4], conv: AreaConvention, crowd: bool) -> f64 {
    let e = conv.extra();
    let w = (d[2] + d[0]).min(g[2] + g[0]) - d[0].max(g[0]) + e;
    if w <= 0.0 {
        return 0.0;
    }
    let h = (d[3] + d[1]).min(g[3] + g[1]) - d[1].max(g[1]) + e;
    if h <= 0.0 {
        return 0.0;
    }
    let i = w * h;
    let da = conv.area(d);
    let u = if crowd { da } else { da + conv.area(g) - i };
    if u <= 0.0 {
        0.0
    } else {
        i / u
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f64, y: f64, w: f64, h: f64) -> Box2D {
        Box2D {
            x,
            y,
            width: w,
            height: h,
        }
    }

    #[test]
    fn iou_of_known_boxes() {
        assert_eq!(iou(&b(0.0, 0.0, 10.0, 10.0), &b(0.0, 0.0, 10.0, 10.0)), 1.0);
        assert_eq!(
            iou(&b(0.0, 0.0, 10.0, 10.0), &b(20.0, 0.0, 10.0, 10.0)),
            0.0
        );
        // Half overlap: intersection 50, union 150.
        let v = iou(&b(0.0, 0.0, 10.0, 10.0), &b(5.0, 0.0, 10.0, 10.0));
        assert!((v - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&b(0.0, 0.0, 0.0, 10.0), &b(0.0, 0.0, 0.0, 10.0)), 0.0);
    }

    #[test]
    fn plus_one_counts_inclusive_pixels() {
        // Two boxes touching on one pixel column: 1 x 11 pixels shared, 11 x 11 each.
        let a = [0.0, 0.0, 10.0, 10.0];
        let c = [10.0, 0.0, 10.0, 10.0];
        assert_eq!(iou_with(&a, &c, AreaConvention::Continuous, false), 0.0);
        let v = iou_with(&a, &c, AreaConvention::PlusOne, false);
        assert_eq!(v, 11.0 / (121.0 + 121.0 - 11.0));
    }

    #[test]
    fn crowd_divides_by_the_detection_area() {
        let d = [0.0, 0.0, 10.0, 10.0];
        let g = [0.0, 0.0, 100.0, 100.0];
        assert_eq!(iou_with(&d, &g, AreaConvention::Continuous, true), 1.0);
        assert_eq!(iou_with(&d, &g, AreaConvention::Continuous, false), 0.01);
    }
}

/// A rigid motion of the plane, possibly with a reflection: `p -> R (s p) + t`, where
/// `s` flips the x axis when `reflect`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rigid2 {
    pub angle: f64,
    pub reflect: bool,
    pub t: [f64; 2],
}

impl Rigid2 {
    pub fn apply(&self, p: [f64; 2]) -> [f64; 2] {
        let x = if self.reflect { -p[0] } else { p[0] };
        let (c, s) = (self.angle.cos(), self.angle.sin());
        [c * x - s * p[1] + self.t[0], s * x + c * p[1] + self.t[1]]
    }
}

/// The least-squares rigid motion taking `src` points onto `dst` (2D Kabsch), with or
/// without a reflection, whichever fits better. Positions a run measures in its reference
/// object's ground frame differ from the site's frame by such a motion. None for fewer than
/// two pairs.
pub fn fit_rigid_2d(pairs: &[([f64; 2], [f64; 2])]) -> Option<Rigid2> {
    if pairs.len() < 2 {
        return None;
    }
    let fit = |reflect: bool| {
        let flip = |p: [f64; 2]| if reflect { [-p[0], p[1]] } else { p };
        let n = pairs.len() as f64;
        let (mut cs, mut cd) = ([0.0; 2], [0.0; 2]);
        for (s, d) in pairs {
            let s = flip(*s);
            (cs[0], cs[1], cd[0], cd[1]) = (
                cs[0] + s[0] / n,
                cs[1] + s[1] / n,
                cd[0] + d[0] / n,
                cd[1] + d[1] / n,
            );
        }
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (s, d) in pairs {
            let s = flip(*s);
            let (a, b) = ([s[0] - cs[0], s[1] - cs[1]], [d[0] - cd[0], d[1] - cd[1]]);
            sxx += a[0] * b[0] + a[1] * b[1];
            sxy += a[0] * b[1] - a[1] * b[0];
        }
        let angle = sxy.atan2(sxx);
        let (c, s) = (angle.cos(), angle.sin());
        let t = [
            cd[0] - (c * cs[0] - s * cs[1]),
            cd[1] - (s * cs[0] + c * cs[1]),
        ];
        let r = Rigid2 { angle, reflect, t };
        let residual: f64 = pairs
            .iter()
            .map(|(s, d)| {
                let p = r.apply(*s);
                (p[0] - d[0]).powi(2) + (p[1] - d[1]).powi(2)
            })
            .sum();
        (r, residual)
    };
    let (a, b) = (fit(false), fit(true));
    Some(if b.1 < a.1 { b.0 } else { a.0 })
}

#[cfg(test)]
mod rigid_tests {
    use super::*;

    #[test]
    fn a_rotated_mirrored_shifted_frame_is_recovered() {
        let truth = Rigid2 {
            angle: 0.7,
            reflect: true,
            t: [3.0, -2.0],
        };
        let pts = [[0.0, 0.0], [4.0, 1.0], [-2.0, 5.0], [7.0, -3.0]];
        let pairs: Vec<_> = pts.iter().map(|p| (*p, truth.apply(*p))).collect();
        let r = fit_rigid_2d(&pairs).expect("fit");
        assert!(r.reflect && (r.angle - 0.7).abs() < 1e-9, "{r:?}");
        for p in pts {
            let (a, b) = (r.apply(p), truth.apply(p));
            assert!((a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9);
        }
        assert!(fit_rigid_2d(&pairs[..1]).is_none());
    }
}
