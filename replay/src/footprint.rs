//! A machine's ground centre from its detected box and its class's size (issue #18). The
//! bottom centre of a large machine's box is a point of its footprint's near edge, metres
//! short of the centre that proximity measures to. Here the camera is recovered from the
//! frame's image-to-ground homography (focal length from the two constraints a plane's
//! homography puts on it, principal point at the image centre), and the class's box
//! (length, width, height) is stood on the ground at the position and heading whose
//! projected image box best matches the detection's. Everything is plain f64 arithmetic in
//! a fixed order, so a run is the same to the bit at any thread count.

use schemas::geometry::{self, H3};

type V3 = [f64; 3];

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn scaled(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// A pinhole camera over the ground plane: a world point (x, y, z), z up, is seen at
/// `f · (x r1 + y r2 + z r3 + t) / depth + c`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub focal: f64,
    pub centre: (f64, f64),
    r1: V3,
    r2: V3,
    r3: V3,
    t: V3,
}

impl Camera {
    /// The focal length (pixels) an image-to-ground homography of a `width` × `height`
    /// image implies, or None where it does not determine one (singular, or a view straight
    /// down, where the focal length is not observable).
    pub fn focal_of(h: &H3, width: f64, height: f64) -> Option<f64> {
        let (a1, a2, _) = centred_columns(h, width, height)?;
        // r1 ⟂ r2 and |r1| = |r2|, each linear in w = 1/f²; least squares over both.
        let p = [
            a1[0] * a2[0] + a1[1] * a2[1],
            a1[0] * a1[0] + a1[1] * a1[1] - a2[0] * a2[0] - a2[1] * a2[1],
        ];
        let q = [a1[2] * a2[2], a1[2] * a1[2] - a2[2] * a2[2]];
        let w = -(p[0] * q[0] + p[1] * q[1]) / (p[0] * p[0] + p[1] * p[1]);
        let focal = 1.0 / w.sqrt();
        (w.is_finite() && w > 0.0 && focal.is_finite()).then_some(focal)
    }

    /// The camera of an image-to-ground homography of a `width` × `height` image with the
    /// given focal length (a reference object's homography is too noisy to give one per
    /// frame; the caller pools [`Camera::focal_of`] over frames), or None where the
    /// homography is singular or puts the ground behind the camera.
    pub fn from_homography(h: &H3, width: f64, height: f64, focal: f64) -> Option<Camera> {
        let (a1, a2, a3) = centred_columns(h, width, height)?;
        let unk = |a: V3| [a[0] / focal, a[1] / focal, a[2]];
        let (b1, b2, b3) = (unk(a1), unk(a2), unk(a3));
        let s = (dot(b1, b1).sqrt() + dot(b2, b2).sqrt()) / 2.0;
        let (r1, r2, t) = (
            scaled(b1, 1.0 / s),
            scaled(b2, 1.0 / s),
            scaled(b3, 1.0 / s),
        );
        let n = cross(r1, r2);
        let mut r3 = scaled(n, 1.0 / dot(n, n).sqrt());
        // Up is the side of the ground the camera is on (a reference object's frame may be
        // mirrored, which flips r1 × r2).
        if dot(r3, t) > 0.0 {
            r3 = scaled(r3, -1.0);
        }
        (focal.is_finite() && t[2] > 0.0).then_some(Camera {
            focal,
            centre: (width / 2.0, height / 2.0),
            r1,
            r2,
            r3,
            t,
        })
    }

    /// The pixel of a world point, or None behind the camera.
    pub fn project(&self, p: V3) -> Option<(f64, f64)> {
        let c = |i: usize| p[0] * self.r1[i] + p[1] * self.r2[i] + p[2] * self.r3[i] + self.t[i];
        let z = c(2);
        (z > 1e-6).then(|| {
            (
                self.focal * c(0) / z + self.centre.0,
                self.focal * c(1) / z + self.centre.1,
            )
        })
    }
}

/// The columns of the ground-to-image homography with the principal point (the image
/// centre) moved to the origin: s·diag(f, f, 1)·[r1 r2 t].
fn centred_columns(h: &H3, width: f64, height: f64) -> Option<(V3, V3, V3)> {
    let (cx, cy) = (width / 2.0, height / 2.0);
    let g = geometry::invert_towards(h, (cx, height))?;
    let col = |j: usize| [g[j] - cx * g[6 + j], g[3 + j] - cy * g[6 + j], g[6 + j]];
    Some((col(0), col(1), col(2)))
}

/// A class's box: length (along its heading), width, height, metres.
pub type Size = [f64; 3];

/// The image box (x0, y0, x1, y1) of a `size` box standing on the ground at `at` with
/// `heading`, before clipping, or None if a corner is behind the camera.
fn image_box(cam: &Camera, size: Size, at: (f64, f64), heading: f64) -> Option<[f64; 4]> {
    let mut b = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in schemas::geometry::box_corners(at, 0.0, size, heading) {
        let (u, v) = cam.project(p)?;
        b = [b[0].min(u), b[1].min(v), b[2].max(u), b[3].max(v)];
    }
    Some(b)
}

/// Headings tried (a box is the same turned half a turn).
const HEADINGS: usize = 12;
const ITERATIONS: usize = 8;
/// A detection's edge this close to the image border is the border's, not the object's.
const BORDER_PX: f64 = 2.0;

/// The residuals (pixels) of the box edges the detection observes.
fn residuals(
    cam: &Camera,
    size: Size,
    at: (f64, f64),
    heading: f64,
    seen: &[Option<f64>; 4],
) -> Option<[f64; 4]> {
    let b = image_box(cam, size, at, heading)?;
    Some(std::array::from_fn(|i| seen[i].map_or(0.0, |e| b[i] - e)))
}

fn sse(r: &[f64; 4]) -> f64 {
    r.iter().map(|x| x * x).sum()
}

/// Gauss–Newton with a damped step on (x, y) at one heading; the end point and its error.
fn refine(
    cam: &Camera,
    size: Size,
    start: (f64, f64),
    heading: f64,
    seen: &[Option<f64>; 4],
) -> Option<((f64, f64), f64)> {
    let mut at = start;
    let mut r = residuals(cam, size, at, heading, seen)?;
    let mut err = sse(&r);
    let mut damping = 1e-3;
    for _ in 0..ITERATIONS {
        let eps = 1e-3;
        let rx = residuals(cam, size, (at.0 + eps, at.1), heading, seen)?;
        let ry = residuals(cam, size, (at.0, at.1 + eps), heading, seen)?;
        let jx: [f64; 4] = std::array::from_fn(|i| (rx[i] - r[i]) / eps);
        let jy: [f64; 4] = std::array::from_fn(|i| (ry[i] - r[i]) / eps);
        // The normal equations of the 2 × 2 problem: [a b; b d] step = (gx, gy).
        let (mut a, mut b2, mut d, mut gx, mut gy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for ((x, y), e) in jx.iter().zip(&jy).zip(&r) {
            a += x * x;
            b2 += x * y;
            d += y * y;
            gx += x * e;
            gy += y * e;
        }
        a += damping * (a + 1e-9);
        d += damping * (d + 1e-9);
        let det = a * d - b2 * b2;
        if det.abs() < 1e-18 {
            break;
        }
        let step = ((d * gx - b2 * gy) / det, (a * gy - b2 * gx) / det);
        let next = (at.0 - step.0, at.1 - step.1);
        match residuals(cam, size, next, heading, seen) {
            Some(nr) if sse(&nr) < err => {
                (at, r, err) = (next, nr, sse(&nr));
                damping *= 0.3;
            }
            _ => damping *= 10.0,
        }
    }
    Some((at, err))
}

/// The ground centre of an object of `size` whose detected box is `bbox` (x, y, w, h) in an
/// image of `width` × `height`, starting from `start` (its bottom centre on the ground); None
/// where no heading gives a box in front of the camera.
pub fn ground_centre(
    cam: &Camera,
    size: Size,
    bbox: &[f64; 4],
    (width, height): (f64, f64),
    start: (f64, f64),
) -> Option<(f64, f64)> {
    let edges = [bbox[0], bbox[1], bbox[0] + bbox[2], bbox[1] + bbox[3]];
    let inside = [
        edges[0] > BORDER_PX,
        edges[1] > BORDER_PX,
        edges[2] < width - BORDER_PX,
        edges[3] < height - BORDER_PX,
    ];
    let seen: [Option<f64>; 4] = std::array::from_fn(|i| inside[i].then_some(edges[i]));
    let mut best: Option<((f64, f64), f64)> = None;
    for k in 0..HEADINGS {
        let heading = std::f64::consts::PI * k as f64 / HEADINGS as f64;
        if let Some((at, err)) = refine(cam, size, start, heading, &seen) {
            if best.is_none_or(|(_, e)| err < e) {
                best = Some((at, err));
            }
        }
    }
    best.map(|(at, _)| at)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 30 m up, 30 m back, looking down 45° along +y, 1280 × 720, f = 1000.
    fn oblique() -> (Camera, H3) {
        let (f, cx, cy) = (1000.0, 640.0, 360.0);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        // Camera axes in the world: x right (+x), y down, z forward.
        let (xc, yc, zc) = ([1.0, 0.0, 0.0], [0.0, -s, -s], [0.0, s, -s]);
        let centre = [0.0, -30.0, 30.0];
        let row = |a: V3| [a[0], a[1], a[2], -dot(a, centre)];
        let (rx, ry, rz) = (row(xc), row(yc), row(zc));
        // Ground to image: K [r1 r2 t] with r1, r2, t the columns 0, 1, 3.
        let g = [
            f * rx[0] + cx * rz[0],
            f * rx[1] + cx * rz[1],
            f * rx[3] + cx * rz[3],
            f * ry[0] + cy * rz[0],
            f * ry[1] + cy * rz[1],
            f * ry[3] + cy * rz[3],
            rz[0],
            rz[1],
            rz[3],
        ];
        let h = geometry::invert_towards(&g, (0.0, 0.0)).unwrap();
        let focal = Camera::focal_of(&h, 1280.0, 720.0).unwrap();
        let cam = Camera::from_homography(&h, 1280.0, 720.0, focal).unwrap();
        (cam, h)
    }

    #[test]
    fn the_camera_comes_back_from_its_homography() {
        let (cam, _) = oblique();
        assert!((cam.focal - 1000.0).abs() < 1e-6, "{}", cam.focal);
        // The world origin is on the optical axis; a point 3 m up is seen above it.
        let (u, v) = cam.project([0.0, 0.0, 0.0]).unwrap();
        assert!((u - 640.0).abs() < 1e-6 && (v - 360.0).abs() < 1e-6);
        assert!(cam.project([0.0, 0.0, 3.0]).unwrap().1 < v);
    }

    #[test]
    fn a_box_stood_on_the_ground_gives_back_its_centre() {
        let (cam, h) = oblique();
        let size = [8.0, 2.5, 3.2];
        for (at, heading) in [((2.0, 1.0), 0.3), ((-4.0, 5.0), 1.2), ((0.0, -6.0), 2.5)] {
            let b = image_box(&cam, size, at, heading).unwrap();
            let bbox = [b[0], b[1], b[2] - b[0], b[3] - b[1]];
            let bottom = geometry::map_point(&h, bbox[0] + bbox[2] / 2.0, b[3]).unwrap();
            let near = ((bottom.0 - at.0).powi(2) + (bottom.1 - at.1).powi(2)).sqrt();
            assert!(
                near > 1.0,
                "the bottom centre is the near edge, {near} m off"
            );
            let got = ground_centre(&cam, size, &bbox, (1280.0, 720.0), bottom).unwrap();
            let off = ((got.0 - at.0).powi(2) + (got.1 - at.1).powi(2)).sqrt();
            assert!(off < 0.3, "{at:?} {heading}: {got:?} is {off} m off");
        }
    }

    #[test]
    fn a_view_straight_down_has_no_camera() {
        let h: H3 = [0.05, 0.0, -32.0, 0.0, 0.05, -18.0, 0.0, 0.0, 1.0];
        assert_eq!(Camera::focal_of(&h, 1280.0, 720.0), None);
    }
}
