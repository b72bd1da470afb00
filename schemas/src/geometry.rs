//! Plane geometry shared by the stages that map between image pixels and the ground: one
//! 3×3 homography algebra ([`H3`], row-major) and the continuous-area IoU of `[x, y, w, h]`
//! boxes. Every function keeps its arithmetic in a fixed order, so a run computed through
//! it is the same to the bit wherever it is called from.

/// A 3×3 homography, row-major: `(x, y)` maps to `(h0 x + h1 y + h2, h3 x + h4 y + h5) / w`
/// with `w = h6 x + h7 y + h8`.
pub type H3 = [f64; 9];

/// The point `(x, y)` in homogeneous coordinates after `h`: `(x', y', w)`, not yet divided.
fn homogeneous(h: &H3, x: f64, y: f64) -> (f64, f64, f64) {
    (
        h[0] * x + h[1] * y + h[2],
        h[3] * x + h[4] * y + h[5],
        h[6] * x + h[7] * y + h[8],
    )
}

/// `(x, y)` through `h`, divided by `w` whatever it is (infinite or NaN at `w = 0`).
///
/// ```
/// use schemas::geometry::apply;
/// let scale = [2.0, 0.0, 1.0, 0.0, 3.0, 0.0, 0.0, 0.0, 1.0];
/// assert_eq!(apply(&scale, 1.0, 1.0), (3.0, 3.0));
/// ```
pub fn apply(h: &H3, x: f64, y: f64) -> (f64, f64) {
    let (px, py, w) = homogeneous(h, x, y);
    (px / w, py / w)
}

/// `(x, y)` through `h`, or None where `|w| < 1e-12` (the point maps to infinity: a pixel on
/// or beyond the horizon) or the result is not finite.
pub fn map_point(h: &H3, x: f64, y: f64) -> Option<(f64, f64)> {
    let (px, py, w) = homogeneous(h, x, y);
    if w.abs() < 1e-12 {
        return None;
    }
    let p = (px / w, py / w);
    (p.0.is_finite() && p.1.is_finite()).then_some(p)
}

/// `(x, y)` through `h` where it lands in front of the camera (`w > 1e-9`), else None; for
/// a ground-to-image homography scaled as [`invert_towards`] scales it.
pub fn map_in_front(h: &H3, x: f64, y: f64) -> Option<(f64, f64)> {
    let (px, py, w) = homogeneous(h, x, y);
    if w <= 1e-9 {
        return None;
    }
    let p = (px / w, py / w);
    (p.0.is_finite() && p.1.is_finite()).then_some(p)
}

/// The product `a · b`.
pub fn mul(a: &H3, b: &H3) -> H3 {
    let mut m = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            m[3 * i + j] = (0..3).map(|k| a[3 * i + k] * b[3 * k + j]).sum();
        }
    }
    m
}

/// The inverse of an image-to-ground homography, scaled so that ground points in front of
/// the camera map with a positive last coordinate; `ground_pixel` is any pixel that shows
/// the ground. None when `h` is singular.
///
/// ```
/// use schemas::geometry::{invert_towards, map_in_front, map_point};
/// let h = [0.02, 0.001, -3.0, 0.0005, 0.05, -10.0, 0.0, 0.0004, 1.0];
/// let back = invert_towards(&h, (640.0, 700.0)).unwrap();
/// let (x, y) = map_point(&h, 100.0, 400.0).unwrap();
/// let (u, v) = map_in_front(&back, x, y).unwrap();
/// assert!((u - 100.0).abs() < 1e-6 && (v - 400.0).abs() < 1e-6);
/// ```
pub fn invert_towards(h: &H3, ground_pixel: (f64, f64)) -> Option<H3> {
    let [a, b, c, d, e, f, g, hh, i] = *h;
    let cof = [
        e * i - f * hh,
        c * hh - b * i,
        b * f - c * e,
        f * g - d * i,
        a * i - c * g,
        c * d - a * f,
        d * hh - e * g,
        b * g - a * hh,
        a * e - b * d,
    ];
    let det = a * cof[0] + b * cof[3] + c * cof[6];
    if det.abs() < 1e-15 || !det.is_finite() {
        return None;
    }
    // A pixel (u, v, 1) on the ground maps to (x, y, w) with the same sign of w for every
    // visible ground pixel; the inverse must send (x, y, 1) to a positive multiple of
    // (u, v, 1), so it takes that sign, read at a pixel known to be on the ground.
    let (u, v) = ground_pixel;
    let (_, _, w) = homogeneous(h, u, v);
    let sign = if w < 0.0 { -1.0 } else { 1.0 };
    Some(cof.map(|c| sign * c / det))
}

/// Intersection over union of two `[x, y, w, h]` boxes with continuous areas (`w * h`);
/// 0 when they do not overlap.
///
/// ```
/// use schemas::geometry::iou;
/// assert_eq!(iou(&[0.0, 0.0, 2.0, 2.0], &[1.0, 0.0, 2.0, 2.0]), 2.0 / 6.0);
/// assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[5.0, 5.0, 1.0, 1.0]), 0.0);
/// ```
pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let ix = (a[0] + a[2]).min(b[0] + b[2]) - a[0].max(b[0]);
    let iy = (a[1] + a[3]).min(b[1] + b[3]) - a[1].max(b[1]);
    if ix <= 0.0 || iy <= 0.0 {
        return 0.0;
    }
    let inter = ix * iy;
    let union = a[2] * a[3] + b[2] * b[3] - inter;
    if union <= 0.0 {
        return 0.0;
    }
    inter / union
}

/// The eight corners of a box of `size` (length along `yaw`, width, height) whose base's
/// centre stands at `(x, y)` at height `z0`: the four of the base, then the four of the top,
/// each counter-clockwise from the rear right. The arithmetic is fixed (the simulator renders
/// with it and replay fits boxes with it), so both see the same corners to the bit.
///
/// ```
/// let c = schemas::geometry::box_corners((1.0, 2.0), 0.0, [4.0, 2.0, 3.0], 0.0);
/// assert_eq!((c[0], c[6]), ([-1.0, 1.0, 0.0], [3.0, 3.0, 3.0]));
/// ```
pub fn box_corners((x, y): (f64, f64), z0: f64, size: [f64; 3], yaw: f64) -> [[f64; 3]; 8] {
    const UNIT: [(f64, f64, f64); 8] = [
        (-1.0, -1.0, 0.0),
        (1.0, -1.0, 0.0),
        (1.0, 1.0, 0.0),
        (-1.0, 1.0, 0.0),
        (-1.0, -1.0, 1.0),
        (1.0, -1.0, 1.0),
        (1.0, 1.0, 1.0),
        (-1.0, 1.0, 1.0),
    ];
    let (s, c) = yaw.sin_cos();
    let (hl, hw) = (size[0] / 2.0, size[1] / 2.0);
    UNIT.map(|(dx, dy, dz)| {
        let (lx, ly) = (dx * hl, dy * hw);
        [x + c * lx - s * ly, y + s * lx + c * ly, z0 + dz * size[2]]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_map_through_a_scale_and_not_through_the_horizon() {
        let scale: H3 = [0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(
            map_point(&scale, 12.0, 28.0),
            Some((1.2000000000000002, 2.8000000000000003))
        );
        let horizon: H3 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, -10.0];
        assert_eq!(map_point(&horizon, 5.0, 10.0), None);
        assert!(apply(&horizon, 5.0, 10.0).0.is_infinite());
        // Behind the camera (w < 0) is not in front.
        assert_eq!(map_in_front(&horizon, 5.0, 0.0), None);
        assert_eq!(
            map_in_front(&scale, 12.0, 28.0),
            map_point(&scale, 12.0, 28.0)
        );
    }

    #[test]
    fn the_inverse_homography_takes_ground_points_back_to_their_pixels() {
        let h: H3 = [0.02, 0.001, -3.0, 0.0005, 0.05, -10.0, 0.0, 0.0004, 1.0];
        let inv = invert_towards(&h, (640.0, 700.0)).expect("invertible");
        for (u, v) in [(100.0, 400.0), (640.0, 700.0), (1200.0, 360.0)] {
            let (x, y) = map_point(&h, u, v).expect("on the ground");
            let (pu, pv) = map_in_front(&inv, x, y).expect("in front of the camera");
            assert!((pu - u).abs() < 1e-6 && (pv - v).abs() < 1e-6, "{pu},{pv}");
        }
        assert!(invert_towards(&[0.0; 9], (0.0, 0.0)).is_none());
        // The same homography scaled by -1 maps the same way.
        let neg = invert_towards(&h.map(|v| -v), (640.0, 700.0)).expect("invertible");
        let (x, y) = map_point(&h, 640.0, 700.0).expect("on the ground");
        assert!(map_in_front(&neg, x, y).is_some());
        // h times its inverse is the identity up to scale.
        let id = mul(&h, &inv);
        for (k, v) in id.iter().enumerate() {
            let want = if k % 4 == 0 { id[0] } else { 0.0 };
            assert!((v - want).abs() < 1e-9, "{id:?}");
        }
    }

    #[test]
    fn iou_of_nested_touching_and_degenerate_boxes() {
        assert_eq!(iou(&[0.0, 0.0, 4.0, 4.0], &[1.0, 1.0, 2.0, 2.0]), 0.25);
        assert_eq!(iou(&[0.0, 0.0, 1.0, 1.0], &[1.0, 0.0, 1.0, 1.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 0.0]), 0.0);
        let a = [3.0, 4.0, 10.0, 7.0];
        assert_eq!(iou(&a, &a), 1.0);
    }
}
