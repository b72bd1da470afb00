//! Renders frames with OpenCV: a static textured ground plane (gravel, tyre tracks, the
//! checkerboard, the reference footing) warped through the exact ground-to-image homography,
//! then every entity drawn as projected 3D parts (far to near), then blur, sensor noise,
//! illumination change and occasional dust clouds. Projections of the same parts give the
//! ground-truth boxes (`truth.rs`), so boxes and pixels always agree.

use crate::camera::CameraPose;
use crate::coverage::Convex;
use crate::geometry::{self, Mat3, Rng};
use crate::scenario::{Effects, Ground, Reference};
use crate::skeleton::BONES;
use crate::world::{dimensions, State};
use opencv::core::{self, Mat, Point, Scalar, Size, Vector, CV_16SC3, CV_8UC3};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

pub type CvResult<T> = opencv::Result<T>;

/// Sub-pixel precision of drawing (OpenCV's `shift`): coordinates in 1/16 pixel.
const SHIFT: i32 = 4;
const ONE: f64 = (1 << SHIFT) as f64;

/// The ground plane pre-rendered top-down, and the map from world metres to its pixels.
pub struct GroundImage {
    pub image: Mat,
    /// World (X, Y, 1) -> ground-image pixel.
    pub world_to_px: Mat3,
}

/// Colours (BGR).
fn bgr(b: f64, g: f64, r: f64) -> Scalar {
    Scalar::new(b, g, r, 0.0)
}

/// Renders the ground over `bounds` (xmin, ymin, xmax, ymax): the scenario's extent grown to
/// everything the camera ever sees, so that no frame shows past the edge of the world.
pub fn build_ground(g: &Ground, bounds: [f64; 4], seed: u64) -> CvResult<GroundImage> {
    let [x0, y0, x1, y1] = bounds;
    let s = (4096.0 / (x1 - x0)).min(4096.0 / (y1 - y0)).min(60.0);
    let w = ((x1 - x0) * s).ceil() as i32;
    let h = ((y1 - y0) * s).ceil() as i32;
    let world_to_px = [[s, 0.0, -s * x0], [0.0, -s, s * y1], [0.0, 0.0, 1.0]];
    core::set_rng_seed((seed & 0x7fff_ffff) as i32)?;
    let mut img = gravel(w, h)?;
    let mut rng = Rng::new(seed, 0x7E27);
    for _ in 0..g.tyre_tracks {
        tyre_track(&mut img, &world_to_px, g, &mut rng)?;
    }
    // The checkerboard and the footing are drawn per frame in image space (`markings`), sharp
    // to a fraction of a pixel as rectification needs, whatever the ground image's resolution.
    Ok(GroundImage {
        image: img,
        world_to_px,
    })
}

/// The reference footing's corners on the ground, counter-clockwise.
pub fn footing_corners(r: &Reference) -> [[f64; 2]; 4] {
    let (s, c) = r.yaw_deg.to_radians().sin_cos();
    let h = r.width_m / 2.0;
    [[-h, -h], [h, -h], [h, h], [-h, h]]
        .map(|[x, y]| [r.center_m[0] + c * x - s * y, r.center_m[1] + s * x + c * y])
}

fn gravel(w: i32, h: i32) -> CvResult<Mat> {
    // Two scales of grey noise over an earthy tint: blotches of soil, and fine grit.
    let mut coarse = Mat::new_rows_cols_with_default(
        (h / 24).max(2),
        (w / 24).max(2),
        core::CV_8UC1,
        Scalar::all(0.0),
    )?;
    core::randn(&mut coarse, &Scalar::all(110.0), &Scalar::all(14.0))?;
    let mut blotches = Mat::default();
    imgproc::resize(
        &coarse,
        &mut blotches,
        Size::new(w, h),
        0.0,
        0.0,
        imgproc::INTER_CUBIC,
    )?;
    let mut grey = Mat::default();
    // Signed noise: add as 16-bit so that negative grit darkens.
    let (mut b16, mut g16) = (Mat::default(), Mat::default());
    blotches.convert_to(&mut b16, core::CV_16SC1, 1.0, 0.0)?;
    let mut signed = Mat::new_rows_cols_with_default(h, w, core::CV_16SC1, Scalar::all(0.0))?;
    core::randn(&mut signed, &Scalar::all(0.0), &Scalar::all(16.0))?;
    core::add(&b16, &signed, &mut g16, &core::no_array(), -1)?;
    g16.convert_to(&mut grey, core::CV_8UC1, 1.0, 0.0)?;
    let mut bgr_img = Mat::default();
    imgproc::cvt_color_def(&grey, &mut bgr_img, imgproc::COLOR_GRAY2BGR)?;
    // Tint toward brown-grey soil.
    let mut out = Mat::default();
    core::multiply(&bgr_img, &bgr(0.85, 0.97, 1.08), &mut out, 1.0, -1)?;
    Ok(out)
}

fn to_px(m: &Mat3, x: f64, y: f64) -> Point {
    let (u, v) = geometry::map_point(m, x, y);
    Point::new((u * ONE).round() as i32, (v * ONE).round() as i32)
}

fn tyre_track(img: &mut Mat, m: &Mat3, g: &Ground, rng: &mut Rng) -> CvResult<()> {
    let [x0, y0, x1, y1] = g.extent_m;
    let y_mid = rng.range(y0, y1);
    let amp = rng.range(1.0, 6.0);
    let phase = rng.range(0.0, std::f64::consts::TAU);
    let s = m[0][0];
    for offset in [-0.9, 0.9] {
        let pts: Vector<Point> = (0..=200)
            .map(|i| {
                let x = x0 + (x1 - x0) * i as f64 / 200.0;
                let y = y_mid + offset + amp * (x / 9.0 + phase).sin();
                to_px(m, x, y)
            })
            .collect();
        let mut v = Vector::<Vector<Point>>::new();
        v.push(pts);
        imgproc::polylines(
            img,
            &v,
            false,
            bgr(70.0, 80.0, 88.0),
            (0.35 * s).max(1.0) as i32,
            imgproc::LINE_AA,
            SHIFT,
        )?;
    }
    Ok(())
}

/// Flat markings on the ground drawn through the frame's exact homography: the checkerboard
/// and the reference footing.
fn markings(img: &mut Mat, f: &FrameInputs<'_>) -> CvResult<()> {
    let h = f.pose.ground_to_image();
    let to_px = |poly: &[[f64; 2]]| -> Option<Convex> {
        let px: Vec<(f64, f64)> = poly
            .iter()
            .map(|p| geometry::map_point(&h, p[0], p[1]))
            .collect();
        Convex::new(&px)
    };
    let mut base = Vec::new();
    if f.ground_spec.texture == "checkerboard" {
        let q = f.ground_spec.checker_size_m / 8.0;
        for i in 0..8 {
            for j in 0..8 {
                let (x, y) = (i as f64 * q, j as f64 * q);
                let v = if (i + j) % 2 == 0 { 225.0 } else { 35.0 };
                let square = [[x, y], [x + q, y], [x + q, y + q], [x, y + q]];
                if let Some(c) = to_px(&square) {
                    base.push((c, [v, v, v]));
                }
            }
        }
    }
    let top = f.reference.and_then(|r| {
        let colour = r.shade.map_or(CONCRETE, |v| [v, v, v]);
        to_px(&footing_corners(r)).map(|c| (c, colour))
    });
    composite(img, &base, top.as_ref())
}

/// The reference footing's colour (BGR) unless its scenario gives a shade.
const CONCRETE: [f64; 3] = [178.0, 182.0, 184.0];

/// Paints ground markings with exact-coverage anti-aliasing (`coverage`): each pixel takes
/// every polygon's visible share of its square, and the ground keeps the rest. `base` must not
/// overlap one another (the checkerboard's squares); `top` may lie over them (the footing).
/// Why: OpenCV's LINE_AA fill spreads an edge about half a pixel outwards (a 65 px footing
/// drawn a pixel wider reads 1.5% too big); and polygons blended one after another let the
/// ground show through their shared edges (a quarter of it where each covers half a pixel),
/// which moved the edges of the `lab` board's squares by a fifth of a pixel.
fn composite(
    img: &mut Mat,
    base: &[(Convex, [f64; 3])],
    top: Option<&(Convex, [f64; 3])>,
) -> CvResult<()> {
    let (w, hgt) = (img.cols(), img.rows());
    let Some(area) = base
        .iter()
        .chain(top)
        .map(|(c, _)| pixel_bounds(c, w, hgt))
        .reduce(|a, b| (a.0.min(b.0), a.1.min(b.1), a.2.max(b.2), a.3.max(b.3)))
    else {
        return Ok(());
    };
    let mut paint = Paint::new(area);
    for (c, colour) in base {
        paint.add(c, *colour, 1.0);
    }
    if let Some((t, colour)) = top {
        // What the footing covers of each square is not seen.
        for (c, below) in base {
            if let Some(hidden) = c.intersection(t) {
                paint.add(&hidden, *below, -1.0);
            }
        }
        paint.add(t, *colour, 1.0);
    }
    paint.onto(img)
}

/// The pixels (x0, y0, x1, y1; x1 and y1 exclusive) whose squares a polygon may touch.
fn pixel_bounds(c: &Convex, w: i32, hgt: i32) -> (i32, i32, i32, i32) {
    let (bx0, by0, bx1, by1) = c.bounds();
    let clampf = |v: f64, hi: i32| v.clamp(-1.0, f64::from(hi)) as i32;
    (
        (clampf(bx0.floor(), w) - 1).max(0),
        (clampf(by0.floor(), hgt) - 1).max(0),
        (clampf(bx1.ceil(), w) + 2).min(w),
        (clampf(by1.ceil(), hgt) + 2).min(hgt),
    )
}

/// Per pixel of an area of the image: the share of its square the markings cover, and their
/// colours weighted by those shares.
struct Paint {
    area: (i32, i32, i32, i32),
    cover: Vec<f64>,
    colour: Vec<[f64; 3]>,
}

impl Paint {
    fn new(area: (i32, i32, i32, i32)) -> Self {
        let n = ((area.2 - area.0).max(0) * (area.3 - area.1).max(0)) as usize;
        Paint {
            area,
            cover: vec![0.0; n],
            colour: vec![[0.0; 3]; n],
        }
    }

    /// Adds (`sign` 1) or takes away (-1) polygon `c` in `colour`.
    fn add(&mut self, c: &Convex, colour: [f64; 3], sign: f64) {
        // The area lies inside the image, so it bounds the polygon's pixels as the image would.
        let (x0, y0, x1, y1) = pixel_bounds(c, self.area.2, self.area.3);
        let stride = self.area.2 - self.area.0;
        for y in y0.max(self.area.1)..y1.min(self.area.3) {
            for x in x0.max(self.area.0)..x1.min(self.area.2) {
                let a = c.coverage(x, y);
                if a > 0.0 {
                    let k = ((y - self.area.1) * stride + (x - self.area.0)) as usize;
                    self.cover[k] += sign * a;
                    for (s, v) in self.colour[k].iter_mut().zip(colour) {
                        *s += sign * a * v;
                    }
                }
            }
        }
    }

    fn onto(&self, img: &mut Mat) -> CvResult<()> {
        let (x0, y0, x1, y1) = self.area;
        let stride = x1 - x0;
        for y in y0..y1 {
            let row = img.at_row_mut::<core::Vec3b>(y)?;
            for x in x0..x1 {
                let k = ((y - y0) * stride + (x - x0)) as usize;
                let a = self.cover[k];
                if a > 0.0 {
                    let p = &mut row[x as usize];
                    let ground = (1.0 - a).max(0.0);
                    for c in 0..3 {
                        p[c] = (f64::from(p[c]) * ground + self.colour[k][c]).round() as u8;
                    }
                }
            }
        }
        Ok(())
    }
}

/// A part of an entity to draw.
pub enum Part {
    /// An oriented box: centre on the ground plane (x, y), base height, size (l, w, h), yaw.
    Block {
        x: f64,
        y: f64,
        z0: f64,
        size: [f64; 3],
        yaw: f64,
        colour: Scalar,
    },
    /// A limb: a segment with a radius.
    Limb {
        a: [f64; 3],
        b: [f64; 3],
        radius: f64,
        colour: Scalar,
    },
    /// A ball (heads, hard hats).
    Ball {
        c: [f64; 3],
        radius: f64,
        colour: Scalar,
    },
}

impl Part {
    /// 3D points whose projections bound the part's extent in the image.
    pub fn extent_points(&self) -> Vec<[f64; 3]> {
        match self {
            Part::Block { .. } => self.corners().to_vec(),
            Part::Limb { a, b, radius, .. } => {
                let r = *radius;
                let mut v = Vec::new();
                for p in [a, b] {
                    for d in [
                        [r, 0.0, 0.0],
                        [-r, 0.0, 0.0],
                        [0.0, r, 0.0],
                        [0.0, -r, 0.0],
                        [0.0, 0.0, r],
                        [0.0, 0.0, -r],
                    ] {
                        v.push([p[0] + d[0], p[1] + d[1], p[2] + d[2]]);
                    }
                }
                v
            }
            Part::Ball { c, radius: r, .. } => [
                [*r, 0.0, 0.0],
                [-r, 0.0, 0.0],
                [0.0, *r, 0.0],
                [0.0, -r, 0.0],
                [0.0, 0.0, *r],
                [0.0, 0.0, -r],
            ]
            .iter()
            .map(|d| [c[0] + d[0], c[1] + d[1], c[2] + d[2]])
            .collect(),
        }
    }

    fn corners(&self) -> [[f64; 3]; 8] {
        let Part::Block {
            x,
            y,
            z0,
            size,
            yaw,
            ..
        } = self
        else {
            return [[0.0; 3]; 8];
        };
        schemas::geometry::box_corners((*x, *y), *z0, *size, *yaw)
    }

    fn centre(&self) -> [f64; 3] {
        match self {
            Part::Block { x, y, z0, size, .. } => [*x, *y, z0 + size[2] / 2.0],
            Part::Limb { a, b, .. } => [
                (a[0] + b[0]) / 2.0,
                (a[1] + b[1]) / 2.0,
                (a[2] + b[2]) / 2.0,
            ],
            Part::Ball { c, .. } => *c,
        }
    }
}

fn block(x: f64, y: f64, z0: f64, size: [f64; 3], yaw: f64, colour: Scalar) -> Part {
    Part::Block {
        x,
        y,
        z0,
        size,
        yaw,
        colour,
    }
}

/// Point `d` metres ahead of (x, y) along `yaw`, and `l` to its left.
fn ahead(x: f64, y: f64, yaw: f64, d: f64, l: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    (x + c * d - s * l, y + s * d + c * l)
}

/// The parts an entity is drawn with (and whose projections bound its box).
pub fn parts(e: &State) -> Vec<Part> {
    let [x, y] = e.position;
    let h = e.heading;
    let yellow = bgr(20.0, 190.0, 245.0);
    let dark = bgr(45.0, 45.0, 50.0);
    match e.class.as_str() {
        "worker" => worker_parts(e),
        "excavator" => {
            let yaw = h + e.slew;
            let (bx, by) = ahead(x, y, yaw, 2.6, 0.0);
            let (tx, ty) = ahead(x, y, yaw, 5.2, 0.0);
            vec![
                block(x, y, 0.0, [4.6, 3.0, 0.9], h, dark),
                block(x, y, 0.9, [3.4, 2.6, 1.3], yaw, yellow),
                block(
                    ahead(x, y, yaw, 0.5, 0.7).0,
                    ahead(x, y, yaw, 0.5, 0.7).1,
                    2.2,
                    [1.3, 1.0, 0.9],
                    yaw,
                    bgr(60.0, 50.0, 40.0),
                ),
                Part::Limb {
                    a: [x, y, 2.0],
                    b: [bx, by, 3.1],
                    radius: 0.28,
                    colour: yellow,
                },
                Part::Limb {
                    a: [bx, by, 3.1],
                    b: [tx, ty, 1.0],
                    radius: 0.22,
                    colour: yellow,
                },
                block(tx, ty, 0.3, [0.9, 1.1, 0.8], yaw, dark),
            ]
        }
        "wheel loader" => {
            let (fx, fy) = ahead(x, y, h, 3.1, 0.0);
            let (cx, cy) = ahead(x, y, h, -0.9, 0.0);
            let mut v = vec![
                block(x, y, 0.5, [5.0, 2.4, 1.5], h, yellow),
                block(cx, cy, 2.0, [1.5, 1.5, 1.3], h, bgr(30.0, 170.0, 230.0)),
                block(fx, fy, 0.1, [0.9, 2.6, 0.9], h, dark),
            ];
            for (d, l) in [(1.6, 1.1), (1.6, -1.1), (-1.6, 1.1), (-1.6, -1.1)] {
                let (wx, wy) = ahead(x, y, h, d, l);
                v.push(block(wx, wy, 0.0, [1.2, 0.5, 1.2], h, dark));
            }
            v
        }
        "truck" => {
            let (cx, cy) = ahead(x, y, h, 2.9, 0.0);
            let (bx, by) = ahead(x, y, h, -0.9, 0.0);
            vec![
                block(cx, cy, 0.4, [2.0, 2.5, 2.6], h, bgr(235.0, 235.0, 240.0)),
                block(bx, by, 0.6, [5.6, 2.5, 1.8], h, bgr(150.0, 110.0, 60.0)),
                block(x, y, 0.0, [7.6, 2.2, 0.6], h, dark),
            ]
        }
        "robot" => robot_parts(e),
        "footing" => vec![block(
            x,
            y,
            0.0,
            dimensions("footing"),
            h,
            bgr(178.0, 182.0, 184.0),
        )],
        _ => vec![block(x, y, 0.0, [0.6, 0.6, 0.4], h, bgr(40.0, 40.0, 220.0))],
    }
}

fn robot_parts(e: &State) -> Vec<Part> {
    let [x, y] = e.position;
    let grey = bgr(150.0, 140.0, 130.0);
    let orange = bgr(20.0, 110.0, 250.0);
    match &e.arm {
        Some(arm) => {
            let [s, el, tool] = arm.points;
            vec![
                block(x, y, 0.0, [0.5, 0.5, s[2]], e.heading, grey),
                Part::Limb {
                    a: s,
                    b: el,
                    radius: 0.07,
                    colour: orange,
                },
                Part::Limb {
                    a: el,
                    b: tool,
                    radius: 0.055,
                    colour: orange,
                },
                Part::Ball {
                    c: tool,
                    radius: 0.07,
                    colour: bgr(60.0, 60.0, 60.0),
                },
            ]
        }
        None => vec![
            block(
                x,
                y,
                0.1,
                [1.0, 0.8, 0.5],
                e.heading,
                bgr(170.0, 110.0, 40.0),
            ),
            block(x, y, 0.6, [0.2, 0.2, 0.3], e.heading, grey),
            Part::Ball {
                c: [x, y, 1.0],
                radius: 0.12,
                colour: orange,
            },
        ],
    }
}

fn worker_parts(e: &State) -> Vec<Part> {
    let Some(j) = &e.joints else {
        return Vec::new();
    };
    let vest = bgr(40.0, 250.0, 210.0);
    let trousers = bgr(90.0, 60.0, 40.0);
    let skin = bgr(120.0, 150.0, 200.0);
    let mut v: Vec<Part> = BONES
        .iter()
        .map(|&(a, b)| {
            let colour = match b {
                1..=6 => trousers,
                7 | 8 | 11 | 14 => vest,
                12 | 13 | 15 | 16 => vest,
                _ => skin,
            };
            let radius = if matches!(b, 7 | 8) { 0.16 } else { 0.065 };
            Part::Limb {
                a: j[a],
                b: j[b],
                radius,
                colour,
            }
        })
        .collect();
    // Hard hat over the head.
    v.push(Part::Ball {
        c: j[10],
        radius: 0.14,
        colour: bgr(255.0, 255.0, 255.0),
    });
    v
}

/// Renders one frame.
pub struct FrameInputs<'a> {
    pub ground: &'a GroundImage,
    pub ground_spec: &'a Ground,
    pub pose: &'a CameraPose,
    pub states: &'a [State],
    pub reference: Option<&'a Reference>,
    pub effects: &'a Effects,
    pub width: u32,
    pub height: u32,
    pub t: f64,
    pub frame_index: u64,
    pub seed: u64,
}

/// A dust cloud over part of the image: an axis-aligned ellipse.
#[derive(Debug, Clone, Copy)]
pub struct Dust {
    pub cx: f64,
    pub cy: f64,
    pub ax: f64,
    pub ay: f64,
}

impl Dust {
    /// Fraction of a box (x, y, w, h) inside the cloud, sampled on a 12x12 grid.
    pub fn covers(&self, x: f64, y: f64, w: f64, h: f64) -> f64 {
        let mut inside = 0;
        for i in 0..12 {
            for k in 0..12 {
                let px = x + w * (i as f64 + 0.5) / 12.0;
                let py = y + h * (k as f64 + 0.5) / 12.0;
                if ((px - self.cx) / self.ax).powi(2) + ((py - self.cy) / self.ay).powi(2) <= 1.0 {
                    inside += 1;
                }
            }
        }
        inside as f64 / 144.0
    }
}

/// The dust cloud of frame time `t`, if any: one decision per 2-second window.
pub fn dust_at(effects: &Effects, width: u32, height: u32, t: f64, seed: u64) -> Option<Dust> {
    if effects.occlusion <= 0.0 {
        return None;
    }
    let window = (t / 2.0).floor() as u64;
    let mut rng = Rng::new(seed, 0xD057 + window);
    if rng.uniform() >= effects.occlusion {
        return None;
    }
    let (w, h) = (width as f64, height as f64);
    Some(Dust {
        cx: rng.range(0.2 * w, 0.8 * w),
        cy: rng.range(0.2 * h, 0.8 * h),
        ax: rng.range(0.08 * w, 0.2 * w),
        ay: rng.range(0.08 * h, 0.25 * h),
    })
}

pub fn render(f: &FrameInputs<'_>) -> CvResult<Mat> {
    let size = Size::new(f.width as i32, f.height as i32);
    // Ground-image pixel -> image pixel = (world -> image) after (ground pixel -> world).
    let px_to_world = geometry::invert(&f.ground.world_to_px).unwrap_or(f.ground.world_to_px);
    let h = geometry::mul(&f.pose.ground_to_image(), &px_to_world);
    let hm = Mat::from_slice_2d(&h)?;
    let mut img = Mat::default();
    imgproc::warp_perspective(
        &f.ground.image,
        &mut img,
        &hm,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_REFLECT,
        Scalar::all(0.0),
    )?;
    markings(&mut img, f)?;
    if let Some(r) = f.reference {
        soil(&mut img, f, r)?;
    }
    draw_entities(&mut img, f)?;
    effects(&mut img, f)
}

/// Sand over the footing's edges on some frames (seed §2.8), which defeats corner detection.
fn soil(img: &mut Mat, f: &FrameInputs<'_>, r: &Reference) -> CvResult<()> {
    let mut rng = Rng::new(f.seed, 0x5A4D_0000 + f.frame_index);
    if r.soiled <= 0.0 || rng.uniform() >= r.soiled {
        return Ok(());
    }
    let corners = footing_corners(r);
    for k in 0..4 {
        let (a, b) = (corners[k], corners[(k + 1) % 4]);
        for _ in 0..3 {
            let s = rng.uniform();
            let (x, y) = (a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]));
            let radius = rng.range(0.25, 0.6);
            draw_ball(img, f.pose, [x, y, 0.0], radius, bgr(105.0, 135.0, 150.0))?;
        }
    }
    Ok(())
}

fn draw_entities(img: &mut Mat, f: &FrameInputs<'_>) -> CvResult<()> {
    let mut all: Vec<(f64, Part)> = Vec::new();
    for e in f.states {
        for p in parts(e) {
            let d = geometry::norm(geometry::sub(p.centre(), f.pose.centre));
            all.push((d, p));
        }
    }
    // Painter's order: far parts first. Ties keep their order (stable sort).
    all.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, p) in &all {
        draw_part(img, f.pose, p)?;
    }
    Ok(())
}

fn pt(u: f64, v: f64) -> Point {
    Point::new((u * ONE).round() as i32, (v * ONE).round() as i32)
}

fn draw_part(img: &mut Mat, pose: &CameraPose, p: &Part) -> CvResult<()> {
    match p {
        Part::Block { colour, .. } => draw_block(img, pose, p, *colour),
        Part::Limb {
            a,
            b,
            radius,
            colour,
        } => {
            let (Some(pa), Some(pb)) = (pose.project(*a), pose.project(*b)) else {
                return Ok(());
            };
            let depth = pose.to_camera(p.centre())[2].max(0.1);
            let thick = (2.0 * radius * pose.k[0][0] / depth).round().max(1.0) as i32;
            imgproc::line(
                img,
                pt(pa.0, pa.1),
                pt(pb.0, pb.1),
                *colour,
                thick,
                imgproc::LINE_AA,
                SHIFT,
            )
        }
        Part::Ball { c, radius, colour } => draw_ball(img, pose, *c, *radius, *colour),
    }
}

fn draw_ball(
    img: &mut Mat,
    pose: &CameraPose,
    c: [f64; 3],
    radius: f64,
    colour: Scalar,
) -> CvResult<()> {
    let Some((u, v)) = pose.project(c) else {
        return Ok(());
    };
    let depth = pose.to_camera(c)[2].max(0.1);
    let r = (radius * pose.k[0][0] / depth * ONE).round().max(ONE) as i32;
    imgproc::circle(img, pt(u, v), r, colour, -1, imgproc::LINE_AA, SHIFT)
}

/// Draws the faces of a block that face the camera, shaded by orientation.
fn draw_block(img: &mut Mat, pose: &CameraPose, p: &Part, colour: Scalar) -> CvResult<()> {
    let c = p.corners();
    // Faces as corner indices, outward; top first for shading.
    const FACES: [([usize; 4], f64); 5] = [
        ([4, 5, 6, 7], 1.0),
        ([0, 1, 5, 4], 0.7),
        ([1, 2, 6, 5], 0.8),
        ([2, 3, 7, 6], 0.65),
        ([3, 0, 4, 7], 0.75),
    ];
    let centre = p.centre();
    for (face, shade) in FACES {
        let fc = face.iter().fold([0.0; 3], |acc, &i| {
            [
                acc[0] + c[i][0] / 4.0,
                acc[1] + c[i][1] / 4.0,
                acc[2] + c[i][2] / 4.0,
            ]
        });
        let normal = geometry::sub(fc, centre);
        if geometry::dot(normal, geometry::sub(pose.centre, fc)) <= 0.0 {
            continue;
        }
        let mut pts = Vector::<Point>::new();
        for &i in &face {
            let Some((u, v)) = pose.project(c[i]) else {
                return Ok(());
            };
            pts.push(pt(u, v));
        }
        let col = Scalar::new(colour[0] * shade, colour[1] * shade, colour[2] * shade, 0.0);
        imgproc::fill_convex_poly(img, &pts, col, imgproc::LINE_AA, SHIFT)?;
    }
    Ok(())
}

fn effects(img: &mut Mat, f: &FrameInputs<'_>) -> CvResult<Mat> {
    let e = f.effects;
    if let Some(d) = dust_at(e, f.width, f.height, f.t, f.seed) {
        let mut cloud = img.try_clone()?;
        imgproc::ellipse(
            &mut cloud,
            Point::new(d.cx as i32, d.cy as i32),
            Size::new(d.ax as i32, d.ay as i32),
            0.0,
            0.0,
            360.0,
            bgr(150.0, 170.0, 180.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
        let mut mixed = Mat::default();
        core::add_weighted(&cloud, 0.85, &*img, 0.15, 0.0, &mut mixed, -1)?;
        *img = mixed;
    }
    let gain = 1.0 + e.illumination * (std::f64::consts::TAU * f.t / 20.0).sin();
    let mut lit = Mat::default();
    img.convert_to(&mut lit, -1, gain, 0.0)?;
    let mut blurred = Mat::default();
    if e.blur_sigma > 0.0 {
        imgproc::gaussian_blur_def(&lit, &mut blurred, Size::new(0, 0), e.blur_sigma)?;
    } else {
        blurred = lit;
    }
    if e.noise_sigma <= 0.0 {
        return Ok(blurred);
    }
    // Sensor noise, seeded per frame so every frame is reproducible on its own.
    core::set_rng_seed(
        ((f.seed.wrapping_mul(1_000_003) ^ f.frame_index.wrapping_mul(7919)) & 0x7fff_ffff) as i32,
    )?;
    let mut noise = Mat::new_rows_cols_with_default(
        blurred.rows(),
        blurred.cols(),
        CV_16SC3,
        Scalar::all(0.0),
    )?;
    core::randn(&mut noise, &Scalar::all(0.0), &Scalar::all(e.noise_sigma))?;
    let mut wide = Mat::default();
    blurred.convert_to(&mut wide, CV_16SC3, 1.0, 0.0)?;
    let mut sum = Mat::default();
    core::add(&wide, &noise, &mut sum, &core::no_array(), -1)?;
    let mut out = Mat::default();
    sum.convert_to(&mut out, CV_8UC3, 1.0, 0.0)?;
    Ok(out)
}

pub fn encode_jpeg(img: &Mat, quality: u8) -> CvResult<Vec<u8>> {
    let params = Vector::<i32>::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, i32::from(quality)]);
    let mut buf = Vector::<u8>::new();
    imgcodecs::imencode(".jpg", img, &mut buf, &params)?;
    Ok(buf.to_vec())
}
