//! The rectify stage, seed §2.6: edges of the reference object inside its detected box
//! (Gaussian 7x7, sigma 1; Canny with hysteresis at 0.24 and 0.6 of the strongest gradient),
//! four contours by RANSAC line fitting (2,000 iterations, 1 px inlier band), their crossings
//! as anchor points, the homography to the object's known square by DLT (SVD), and the
//! outlier filter (an estimate whose anchors stray more than 50 px from the mean of the two
//! previous estimates is replaced by that mean). Stateful: frames go through in order.
//! Between RANSAC and the crossings, each line is refitted to the image to a small fraction of
//! a pixel, past whatever stands on the object's corners (`refine_lines`; docs/decisions.md).

use opencv::core::{self, Mat, Rect, Size, CV_16S, CV_64F};
use opencv::imgproc;
use opencv::prelude::*;
use schemas::geometry;
use schemas::rng::SplitMix64;

pub use schemas::geometry::H3;

/// Parameters of the stage (seed defaults).
#[derive(Debug, Clone)]
pub struct RectifyParams {
    pub gaussian_ksize: i32,
    pub gaussian_sigma: f64,
    pub canny_low: f64,
    pub canny_high: f64,
    pub ransac_iterations: u32,
    pub ransac_band_px: f64,
    pub outlier_buffer_px: f64,
    /// Consecutive frames the filter may stand in for the reference object (hidden by a
    /// machine, or its contours unusable) before the stage reports failure and starts afresh:
    /// the seed's filter alone would hold a stale estimate for as long as the object is hidden,
    /// and then refuse every new one as an outlier once the camera has moved.
    pub max_hold_frames: u32,
    /// Side of the square reference object, metres.
    pub reference_width_m: f64,
    /// Margin added around the detected box before looking for edges, as a fraction.
    pub box_margin: f64,
    pub seed: u64,
}

impl Default for RectifyParams {
    fn default() -> Self {
        RectifyParams {
            gaussian_ksize: 7,
            gaussian_sigma: 1.0,
            canny_low: 0.24,
            canny_high: 0.6,
            ransac_iterations: 2000,
            ransac_band_px: 1.0,
            outlier_buffer_px: 50.0,
            max_hold_frames: 5,
            reference_width_m: 2.89,
            box_margin: 0.12,
            seed: 0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Four anchors found and accepted.
    Ok,
    /// The estimate was an outlier (or failed) and the filter replaced it.
    Replaced,
    /// No estimate and no history to fall back on.
    Failed,
}

#[derive(Debug, Clone)]
pub struct Estimate {
    pub outcome: Outcome,
    /// Image pixels -> metres on the ground, in the reference object's frame.
    pub homography: Option<H3>,
    pub corners: Vec<(f64, f64)>,
    pub reason: String,
}

/// The rectifier and its filter's memory of the two previous estimates.
pub struct Rectifier {
    pub params: RectifyParams,
    history: Vec<[(f64, f64); 4]>,
    /// Consecutive frames the filter has stood in for the object.
    held: u32,
}

impl Rectifier {
    pub fn new(params: RectifyParams) -> Self {
        Rectifier {
            params,
            history: Vec::new(),
            held: 0,
        }
    }

    /// Estimates the frame's homography from the reference object's box (x, y, w, h).
    pub fn estimate(
        &mut self,
        bgr: &Mat,
        reference_box: Option<[f64; 4]>,
        frame_index: u64,
    ) -> opencv::Result<Estimate> {
        let found = match reference_box {
            Some(b) => anchors(bgr, b, &self.params, frame_index)?,
            None => Err("no reference object detected".to_string()),
        };
        let size = (f64::from(bgr.cols()), f64::from(bgr.rows()));
        let found = found.and_then(|c| horizon_outside(&c, size, &self.params).map(|()| c));
        Ok(self.filter(found))
    }

    fn filter(&mut self, found: Result<[(f64, f64); 4], String>) -> Estimate {
        if self.held >= self.params.max_hold_frames && self.history.len() == 2 {
            self.history.clear();
            self.held = 0;
            if let Err(e) = &found {
                return Estimate {
                    outcome: Outcome::Failed,
                    homography: None,
                    corners: Vec::new(),
                    reason: format!(
                        "{e}; the filter already stood in for {} frames",
                        self.params.max_hold_frames
                    ),
                };
            }
        }
        let mean =
            (self.history.len() == 2).then(|| mean_corners(&self.history[0], &self.history[1]));
        let (corners, outcome, reason) = match (found, mean) {
            (Ok(c), Some(m)) => {
                let c = align(&c, &m);
                let worst = c
                    .iter()
                    .zip(&m)
                    .map(|(a, b)| dist(*a, *b))
                    .fold(0.0, f64::max);
                if worst > self.params.outlier_buffer_px {
                    (m, Outcome::Replaced, format!("anchors {worst:.1} px from the mean of the two previous estimates (> {} px)", self.params.outlier_buffer_px))
                } else {
                    (c, Outcome::Ok, String::new())
                }
            }
            (Ok(c), None) => (c, Outcome::Ok, String::new()),
            (Err(e), Some(m)) => (
                m,
                Outcome::Replaced,
                format!("{e}; replaced by the mean of the two previous estimates"),
            ),
            (Err(e), None) => {
                return Estimate {
                    outcome: Outcome::Failed,
                    homography: None,
                    corners: Vec::new(),
                    reason: e,
                }
            }
        };
        self.held = if outcome == Outcome::Replaced {
            self.held + 1
        } else {
            0
        };
        self.history.push(corners);
        if self.history.len() > 2 {
            self.history.remove(0);
        }
        let w = self.params.reference_width_m;
        let square = [(0.0, 0.0), (w, 0.0), (w, w), (0.0, w)];
        match dlt(&corners, &square) {
            Some(h) => Estimate {
                outcome,
                homography: Some(h),
                corners: corners.to_vec(),
                reason,
            },
            None => Estimate {
                outcome: Outcome::Failed,
                homography: None,
                corners: corners.to_vec(),
                reason: "degenerate anchor points".into(),
            },
        }
    }
}

/// The mean of four corners: inside the quadrilateral they make.
fn centroid(c: &[(f64, f64); 4]) -> (f64, f64) {
    (
        c.iter().map(|q| q.0).sum::<f64>() / 4.0,
        c.iter().map(|q| q.1).sum::<f64>() / 4.0,
    )
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

fn mean_corners(a: &[(f64, f64); 4], b: &[(f64, f64); 4]) -> [(f64, f64); 4] {
    let b = align(b, a);
    let mut m = [(0.0, 0.0); 4];
    for i in 0..4 {
        m[i] = ((a[i].0 + b[i].0) / 2.0, (a[i].1 + b[i].1) / 2.0);
    }
    m
}

/// Rotates the cyclic order of `c` to match `reference` corner for corner.
fn align(c: &[(f64, f64); 4], reference: &[(f64, f64); 4]) -> [(f64, f64); 4] {
    let cost = |k: usize| {
        (0..4)
            .map(|i| dist(c[(i + k) % 4], reference[i]))
            .sum::<f64>()
    };
    let best = (0..4)
        .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
        .unwrap_or(0);
    std::array::from_fn(|i| c[(i + best) % 4])
}

/// The four anchor points of the reference object inside `b`, ordered around it.
fn anchors(
    bgr: &Mat,
    b: [f64; 4],
    p: &RectifyParams,
    frame_index: u64,
) -> opencv::Result<Result<[(f64, f64); 4], String>> {
    let (iw, ih) = (bgr.cols(), bgr.rows());
    let (mx, my) = (b[2] * p.box_margin, b[3] * p.box_margin);
    let x0 = ((b[0] - mx).floor() as i32).clamp(0, iw - 1);
    let y0 = ((b[1] - my).floor() as i32).clamp(0, ih - 1);
    let x1 = ((b[0] + b[2] + mx).ceil() as i32).clamp(x0 + 1, iw);
    let y1 = ((b[1] + b[3] + my).ceil() as i32).clamp(y0 + 1, ih);
    if x1 - x0 < 8 || y1 - y0 < 8 {
        return Ok(Err("the reference box is too small to find edges in".into()));
    }
    let roi = Mat::roi(bgr, Rect::new(x0, y0, x1 - x0, y1 - y0))?.try_clone()?;
    let (points, gray) = edge_points(&roi, p)?;
    if points.len() < 20 {
        return Ok(Err(format!(
            "only {} edge pixels inside the reference box",
            points.len()
        )));
    }
    let mut rng = SplitMix64(p.seed ^ frame_index.wrapping_mul(0x2545_F491_4F6C_DD1D));
    let mut rest = points;
    let mut lines = Vec::new();
    for _ in 0..4 {
        let Some((line, inliers)) = ransac_line(&rest, p, &mut rng) else {
            return Ok(Err("fewer than four contour lines".into()));
        };
        lines.push(line);
        rest = rest
            .into_iter()
            .enumerate()
            .filter(|(i, _)| !inliers.contains(i))
            .map(|(_, q)| q)
            .collect();
    }
    let (w, h) = ((x1 - x0) as f64, (y1 - y0) as f64);
    let mut corners = corners_of(&lines, w, h);
    let grad = Gradients::of(&gray)?;
    for _ in 0..REFINE_ROUNDS {
        let Ok(c) = &corners else { break };
        lines = refine_lines(&lines, c, &grad)?;
        corners = corners_of(&lines, w, h);
    }
    Ok(corners
        .map(|c| c.map(|(x, y)| (x + x0 as f64, y + y0 as f64)))
        .and_then(|c| spans_box(&c, b).map(|()| c)))
}

/// Pixels of a line's end this close to a corner are left out of its refit (1, 2, 3, 4 and
/// 6 px measured: 2 was best, by a little).
const CORNER_TRIM_PX: f64 = 2.0;
const REFINE_ROUNDS: usize = 2;
/// Spacing of the caliper's samples along a line, and how far across it a peak is looked for.
const CALIPER_STEP_PX: f64 = 0.5;
const CALIPER_REACH_PX: i32 = 2;

/// Refits each contour line to the edge as the image shows it: at every half pixel along the
/// line, away from its corners, the peak of the derivative across the line (a parabola through
/// three samples a pixel apart) gives one point, and the line is fitted to those points.
/// Why, measured in docs/decisions.md: Canny's pixels sit where the gradient's magnitude
/// peaks, and the texture of the ground beside the object adds magnitude on the outer side
/// only (its gradient along the edge adds in quadrature), pushing the edge outwards; the
/// derivative across the line has no such bias. And the blur rounds the corners, so edge
/// points there lie inside the true contour and pull a line inwards.
fn refine_lines(
    lines: &[Line],
    corners: &[(f64, f64); 4],
    grad: &Gradients,
) -> opencv::Result<Vec<Line>> {
    let centre = centroid(corners);
    let mut out = Vec::with_capacity(lines.len());
    for l in lines {
        let off = |q: &(f64, f64)| (l.0 * q.0 + l.1 * q.1 - l.2).abs();
        // The line's own corners are the two on it.
        let mut own: Vec<&(f64, f64)> = corners.iter().collect();
        own.sort_by(|a, b| off(a).total_cmp(&off(b)));
        let pts = unoccluded(caliper(l, *own[0], *own[1], centre, grad));
        out.push(robust_fit(pts).unwrap_or(*l));
    }
    Ok(out)
}

/// One caliper sample: the edge point, and the grey level a few pixels either side of it.
struct Sample {
    point: (f64, f64),
    inside: f64,
    outside: f64,
}

/// Where the caliper samples the object's and the ground's levels, pixels off the line: clear
/// of the edge's blur, near enough that a corner's occluder shows.
const LEVEL_REACH_PX: f64 = 3.0;
/// How far (a fraction of the edge's contrast) the object's level beside a sample may be from
/// its median along the line.
const LEVEL_TOLERANCE: f64 = 0.2;

/// Edge points along line `l` between its corners `a` and `b` (trimmed); `centre` is inside.
fn caliper(
    l: &Line,
    a: (f64, f64),
    b: (f64, f64),
    centre: (f64, f64),
    g: &Gradients,
) -> Vec<Sample> {
    let (nx, ny) = (l.0, l.1);
    let (dx, dy) = (-ny, nx);
    let inward = (nx * centre.0 + ny * centre.1 - l.2).signum();
    let along = |q: (f64, f64)| dx * q.0 + dy * q.1;
    let (ta, tb) = (along(a), along(b));
    let (lo, hi) = (ta.min(tb) + CORNER_TRIM_PX, ta.max(tb) - CORNER_TRIM_PX);
    let (w, h) = (g.fx.w as f64, g.fx.h as f64);
    let r = f64::from(CALIPER_REACH_PX + 1);
    let mut pts = Vec::new();
    let mut t = lo;
    while t <= hi {
        // The point of the line at `t` along it.
        let p = (nx * l.2 + dx * t, ny * l.2 + dy * t);
        t += CALIPER_STEP_PX;
        if p.0 < r || p.1 < r || p.0 > w - 1.0 - r || p.1 > h - 1.0 - r {
            continue;
        }
        pts.extend(sample_across(p, (nx, ny), inward, g));
    }
    pts
}

/// The edge across the line at `p` (normal `n`; `inward` the object's side along it).
fn sample_across(p: (f64, f64), n: (f64, f64), inward: f64, g: &Gradients) -> Option<Sample> {
    let at = |k: f64| g.across(n.0, n.1, p.0 + k * n.0, p.1 + k * n.1);
    let mut d: Vec<f64> = (-CALIPER_REACH_PX - 1..=CALIPER_REACH_PX + 1)
        .map(|k| at(f64::from(k)))
        .collect();
    // The edge's polarity is the sign at the line.
    let c = CALIPER_REACH_PX as usize + 1;
    let sign = d[c].signum();
    let first = peak(&d, sign)?;
    // The ground's own slope across the edge, measured clear of it outside, is taken off the
    // samples on the ground's side of the edge found: it shifts the peak by the same amount in
    // every frame, since the texture is fixed on the ground. A steeper slope is something else
    // beside the edge (a tyre track, sand, a machine), and is left alone.
    let slope =
        OUTER_SLOPE_PX.iter().map(|&o| at(-inward * o)).sum::<f64>() / OUTER_SLOPE_PX.len() as f64;
    let height = d.iter().map(|v| v * sign).fold(0.0, f64::max);
    if slope.abs() <= OUTER_SLOPE_LIMIT * height {
        for (j, v) in d.iter_mut().enumerate() {
            let inward_of_edge = (j as f64 - c as f64 - first) * inward;
            *v -= slope * ground_share(inward_of_edge);
        }
    }
    let s = peak(&d, sign)?;
    let level = |side: f64| {
        let k = side * inward * LEVEL_REACH_PX;
        g.grey.bilinear(p.0 + k * n.0, p.1 + k * n.1)
    };
    Some(Sample {
        point: (p.0 + s * n.0, p.1 + s * n.1),
        inside: level(1.0),
        outside: level(-1.0),
    })
}

/// How much of a derivative sample this far inward of the edge (pixels) lies on the ground.
fn ground_share(inward_of_edge: f64) -> f64 {
    if inward_of_edge < -0.5 {
        1.0
    } else if inward_of_edge > 0.5 {
        0.0
    } else {
        0.5
    }
}

/// Where the ground's slope is measured, pixels outside the line: beyond the edge's own
/// response (the blur and the 3x3 derivative reach 2-3 px). 3, 4, 5 and 4-5 measured on lab
/// seeds 1-5: 4-5 was best.
const OUTER_SLOPE_PX: [f64; 2] = [4.0, 5.0];
/// The steepest ground slope corrected for, a fraction of the edge's peak derivative. Lab seeds
/// 1-5 and patterns seeds 1-2 (docs/decisions.md): without a limit the lab gained and the
/// patterns lost 0.5-0.8 points; 0.05, 0.1, 0.15 and 0.2 measured, 0.15 kept both.
const OUTER_SLOPE_LIMIT: f64 = 0.15;

/// The offset (samples from the middle) of the peak of `sign * d`, by a parabola through it
/// and its neighbours; none if it is no maximum.
fn peak(d: &[f64], sign: f64) -> Option<f64> {
    let c = d.len() / 2;
    let k = (1..d.len() - 1).max_by(|&i, &j| (sign * d[i]).total_cmp(&(sign * d[j])))?;
    let (mm, m0, mp) = (sign * d[k - 1], sign * d[k], sign * d[k + 1]);
    let denom = mm - 2.0 * m0 + mp;
    if m0 <= 0.0 || denom >= 0.0 {
        return None;
    }
    Some((k as f64 - c as f64) + (0.5 * (mm - mp) / denom).clamp(-0.5, 0.5))
}

/// The samples where the object itself borders the edge: where something stands on or over
/// the object (a worker or a machine at its corner, sand over its edge) the object's level
/// beside the edge is not its usual one, and the edge found there is the occluder's. Without
/// this the `lab` footing's anchors were 0.4 px off (docs/decisions.md).
fn unoccluded(samples: Vec<Sample>) -> Vec<(f64, f64)> {
    let inside = median(samples.iter().map(|s| s.inside).collect());
    let outside = median(samples.iter().map(|s| s.outside).collect());
    let tolerance = LEVEL_TOLERANCE * (inside - outside).abs();
    samples
        .into_iter()
        .filter(|s| (s.inside - inside).abs() < tolerance)
        .map(|s| s.point)
        .collect()
}

/// The upper median (0 for none).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(0.0)
}

/// Rounds of refitting without the points far off the line.
const REJECT_ROUNDS: usize = 2;
/// Points further off the line than this many robust standard deviations (1.4826 MAD), or
/// this many pixels if more, are left out of the next fit.
const REJECT_SIGMAS: f64 = 3.0;
const REJECT_FLOOR_PX: f64 = 0.05;

/// Total least squares through the points, refitted without the outliers: edge points of an
/// occluder that the level test let through.
fn robust_fit(mut pts: Vec<(f64, f64)>) -> Option<Line> {
    if pts.len() < MIN_REFIT_POINTS {
        return None;
    }
    let fit = |p: &[(f64, f64)]| refit(p, &(0..p.len()).collect::<Vec<_>>());
    let mut line = fit(&pts)?;
    for _ in 0..REJECT_ROUNDS {
        let r: Vec<f64> = pts
            .iter()
            .map(|q| line.0 * q.0 + line.1 * q.1 - line.2)
            .collect();
        let med = median(r.clone());
        let mad = median(r.iter().map(|v| (v - med).abs()).collect());
        let band = (REJECT_SIGMAS * 1.4826 * mad).max(REJECT_FLOOR_PX);
        let kept: Vec<(f64, f64)> = pts
            .iter()
            .zip(&r)
            .filter(|(_, v)| (*v - med).abs() <= band)
            .map(|(q, _)| *q)
            .collect();
        if kept.len() < MIN_REFIT_POINTS {
            break;
        }
        pts = kept;
        line = fit(&pts)?;
    }
    Some(line)
}

/// Fewer edge points than this along a line, and RANSAC's line stands.
const MIN_REFIT_POINTS: usize = 8;

/// Anchors whose homography sends part of the frame beyond the horizon are refused (the filter
/// stands in). A camera that sees a reference object on the ground and has the horizon in
/// view looks so obliquely that the object says little about the far field; and with anchors
/// a dozen pixels off, which happens while a machine hides part of the object, the estimated
/// horizon swept through the frame, and workers near it were placed kilometres away
/// (`bench/accuracy`, patterns seed 2: one frame's 31 km made the run's MADE 33 m).
fn horizon_outside(
    c: &[(f64, f64); 4],
    (w, h): (f64, f64),
    p: &RectifyParams,
) -> Result<(), String> {
    let s = p.reference_width_m;
    let Some(hm) = dlt(c, &[(0.0, 0.0), (s, 0.0), (s, s), (0.0, s)]) else {
        return Err("degenerate anchor points".into());
    };
    let depth = |x: f64, y: f64| hm[6] * x + hm[7] * y + hm[8];
    let (cx, cy) = centroid(c);
    let here = depth(cx, cy);
    let beyond = [
        (0.0, 0.0),
        (w - 1.0, 0.0),
        (0.0, h - 1.0),
        (w - 1.0, h - 1.0),
    ]
    .iter()
    .any(|&(x, y)| depth(x, y) * here <= 0.0);
    if beyond {
        return Err(
            "the anchors put the horizon inside the frame (implausible perspective)".into(),
        );
    }
    Ok(())
}

/// The detected box of a reference object is its corners' bounding box, so each side of the
/// box must be touched by an anchor. A contour line fitted to something else (an edge inside
/// the object, a shadow or a blob across one side) moves an anchor off the box; such an
/// estimate is refused, and the outlier filter replaces it.
fn spans_box(c: &[(f64, f64); 4], b: [f64; 4]) -> Result<(), String> {
    let (min_x, max_x) = c
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, z), p| (a.min(p.0), z.max(p.0)));
    let (min_y, max_y) = c
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, z), p| (a.min(p.1), z.max(p.1)));
    let (tx, ty) = (
        (BOX_TOLERANCE * b[2]).max(3.0),
        (BOX_TOLERANCE * b[3]).max(3.0),
    );
    let off = [
        ("left", (min_x - b[0]).abs(), tx),
        ("right", (max_x - b[0] - b[2]).abs(), tx),
        ("top", (min_y - b[1]).abs(), ty),
        ("bottom", (max_y - b[1] - b[3]).abs(), ty),
    ];
    match off.iter().find(|(_, d, t)| d > t) {
        Some((side, d, _)) => Err(format!(
            "the anchor points do not span the reference box ({side} side {d:.1} px off)"
        )),
        None => Ok(()),
    }
}

/// How far (a fraction of the box's size) the anchors' extent may differ from the box.
const BOX_TOLERANCE: f64 = 0.1;

/// Canny edge pixels: Gaussian smoothing, Sobel gradients, hysteresis at fractions of the
/// strongest gradient magnitude (as the seed's thresholds are given); and the grey image.
fn edge_points(roi: &Mat, p: &RectifyParams) -> opencv::Result<(Vec<(f64, f64)>, Mat)> {
    let mut gray = Mat::default();
    imgproc::cvt_color_def(roi, &mut gray, imgproc::COLOR_BGR2GRAY)?;
    let mut smooth = Mat::default();
    imgproc::gaussian_blur(
        &gray,
        &mut smooth,
        Size::new(p.gaussian_ksize, p.gaussian_ksize),
        p.gaussian_sigma,
        p.gaussian_sigma,
        core::BORDER_REPLICATE,
    )?;
    let (mut dx, mut dy) = (Mat::default(), Mat::default());
    imgproc::sobel(
        &smooth,
        &mut dx,
        CV_16S,
        1,
        0,
        3,
        1.0,
        0.0,
        core::BORDER_REPLICATE,
    )?;
    imgproc::sobel(
        &smooth,
        &mut dy,
        CV_16S,
        0,
        1,
        3,
        1.0,
        0.0,
        core::BORDER_REPLICATE,
    )?;
    let (mut fx, mut fy, mut mag) = (Mat::default(), Mat::default(), Mat::default());
    dx.convert_to(&mut fx, CV_64F, 1.0, 0.0)?;
    dy.convert_to(&mut fy, CV_64F, 1.0, 0.0)?;
    core::magnitude(&fx, &fy, &mut mag)?;
    let mut max = 0.0;
    core::min_max_loc(&mag, None, Some(&mut max), None, None, &core::no_array())?;
    if max <= 0.0 {
        return Ok((Vec::new(), gray));
    }
    let mut edges = Mat::default();
    imgproc::canny_derivative(
        &dx,
        &dy,
        &mut edges,
        p.canny_low * max,
        p.canny_high * max,
        true,
    )?;
    let (mag, fx, fy) = (Grid::of(&mag)?, Grid::of(&fx)?, Grid::of(&fy)?);
    let mut pts = Vec::new();
    for y in 0..edges.rows() {
        let row = edges.at_row::<u8>(y)?;
        for (x, v) in row.iter().enumerate() {
            if *v != 0 {
                pts.push(subpixel(&mag, &fx, &fy, x, y as usize));
            }
        }
    }
    Ok((pts, gray))
}

/// Sobel gradients (CV_64F) of the grey image itself, for refining the contour lines. Not of
/// the smoothed one Canny needs: the texture beside the object shifts the derivative's peak
/// in proportion to the square of the blur, and on lab seeds 1-5 refining on the unsmoothed
/// image gave 98.5% mean accuracy against 97.7% (docs/decisions.md).
struct Gradients {
    fx: Grid,
    fy: Grid,
    /// The grey image itself, for the levels beside an edge.
    grey: Grid,
}

impl Gradients {
    fn of(gray: &Mat) -> opencv::Result<Self> {
        let sobel = |ox: i32, oy: i32| -> opencv::Result<Grid> {
            let (mut d, mut f) = (Mat::default(), Mat::default());
            imgproc::sobel(
                gray,
                &mut d,
                CV_16S,
                ox,
                oy,
                3,
                1.0,
                0.0,
                core::BORDER_REPLICATE,
            )?;
            d.convert_to(&mut f, CV_64F, 1.0, 0.0)?;
            Grid::of(&f)
        };
        let mut grey = Mat::default();
        gray.convert_to(&mut grey, CV_64F, 1.0, 0.0)?;
        Ok(Gradients {
            fx: sobel(1, 0)?,
            fy: sobel(0, 1)?,
            grey: Grid::of(&grey)?,
        })
    }

    /// The derivative along the unit normal (nx, ny) at (x, y).
    fn across(&self, nx: f64, ny: f64, x: f64, y: f64) -> f64 {
        nx * self.fx.bilinear(x, y) + ny * self.fy.bilinear(x, y)
    }
}

/// A CV_64F image as a plain array: the caliper and the sub-pixel step sample it tens of
/// thousands of times a frame on the pipeline's serial path, where OpenCV's checked element
/// access cost 3 ms a frame (`bench/replay`).
struct Grid {
    w: usize,
    h: usize,
    v: Vec<f64>,
}

impl Grid {
    fn of(m: &Mat) -> opencv::Result<Self> {
        let (w, h) = (m.cols().max(1) as usize, m.rows().max(1) as usize);
        let mut v = Vec::with_capacity(w * h);
        for y in 0..m.rows() {
            v.extend_from_slice(m.at_row::<f64>(y)?);
        }
        v.resize(w * h, 0.0);
        Ok(Grid { w, h, v })
    }

    fn at(&self, x: usize, y: usize) -> f64 {
        self.v[y * self.w + x]
    }

    /// Bilinear between pixels, clamped at the border.
    fn bilinear(&self, x: f64, y: f64) -> f64 {
        let x = x.clamp(0.0, (self.w - 1) as f64);
        let y = y.clamp(0.0, (self.h - 1) as f64);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (ax, ay) = (x - x0 as f64, y - y0 as f64);
        (1.0 - ay) * ((1.0 - ax) * self.at(x0, y0) + ax * self.at(x1, y0))
            + ay * ((1.0 - ax) * self.at(x0, y1) + ax * self.at(x1, y1))
    }
}

/// Moves an edge pixel to the peak of the gradient magnitude along the gradient direction
/// (a parabola through the magnitudes one pixel either side): lines fitted to these points
/// are accurate to a small fraction of a pixel, which the anchors need.
fn subpixel(mag: &Grid, fx: &Grid, fy: &Grid, x: usize, y: usize) -> (f64, f64) {
    let (gx, gy) = (fx.at(x, y), fy.at(x, y));
    let (x, y) = (x as f64, y as f64);
    let n = (gx * gx + gy * gy).sqrt();
    if n <= 0.0 {
        return (x, y);
    }
    let (ux, uy) = (gx / n, gy / n);
    let sample = |t: f64| mag.bilinear(x + t * ux, y + t * uy);
    let (m0, mm, mp) = (sample(0.0), sample(-1.0), sample(1.0));
    let denom = mm - 2.0 * m0 + mp;
    let t = if denom < 0.0 {
        (0.5 * (mm - mp) / denom).clamp(-0.5, 0.5)
    } else {
        0.0
    };
    (x + t * ux, y + t * uy)
}

/// A line a x + b y = c with a^2 + b^2 = 1.
type Line = (f64, f64, f64);

fn line_through(p: (f64, f64), q: (f64, f64)) -> Option<Line> {
    let (a, b) = (q.1 - p.1, p.0 - q.0);
    let n = (a * a + b * b).sqrt();
    (n > 1e-9).then(|| (a / n, b / n, (a * p.0 + b * p.1) / n))
}

/// RANSAC: the line through two random edge pixels with the most pixels within the band,
/// refined by a least-squares fit to its inliers.
fn ransac_line(
    pts: &[(f64, f64)],
    p: &RectifyParams,
    rng: &mut SplitMix64,
) -> Option<(Line, Vec<usize>)> {
    if pts.len() < 2 {
        return None;
    }
    let mut best: Option<(Line, usize)> = None;
    for _ in 0..p.ransac_iterations {
        let (i, j) = (rng.below(pts.len()), rng.below(pts.len()));
        if i == j {
            continue;
        }
        let Some(l) = line_through(pts[i], pts[j]) else {
            continue;
        };
        let n = pts
            .iter()
            .filter(|q| (l.0 * q.0 + l.1 * q.1 - l.2).abs() <= p.ransac_band_px)
            .count();
        if best.is_none_or(|(_, m)| n > m) {
            best = Some((l, n));
        }
    }
    let (l, n) = best?;
    if n < 8 {
        return None;
    }
    let inliers: Vec<usize> = (0..pts.len())
        .filter(|&k| (l.0 * pts[k].0 + l.1 * pts[k].1 - l.2).abs() <= p.ransac_band_px)
        .collect();
    Some((refit(pts, &inliers).unwrap_or(l), inliers))
}

/// Total least squares line through the given points.
fn refit(pts: &[(f64, f64)], idx: &[usize]) -> Option<Line> {
    let n = idx.len() as f64;
    let (mx, my) = idx.iter().fold((0.0, 0.0), |(a, b), &i| {
        (a + pts[i].0 / n, b + pts[i].1 / n)
    });
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for &i in idx {
        let (dx, dy) = (pts[i].0 - mx, pts[i].1 - my);
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    // The normal is the eigenvector of the smaller eigenvalue of the scatter matrix.
    let theta = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (dirx, diry) = (theta.cos(), theta.sin());
    let (a, b) = (-diry, dirx);
    Some((a, b, a * mx + b * my)).filter(|_| n >= 2.0)
}

fn intersect(l: &Line, m: &Line) -> Option<(f64, f64)> {
    let d = l.0 * m.1 - l.1 * m.0;
    (d.abs() > 1e-9).then(|| ((l.2 * m.1 - l.1 * m.2) / d, (l.0 * m.2 - l.2 * m.0) / d))
}

/// The four crossings of two roughly opposite pairs of lines, ordered around their centre.
fn corners_of(lines: &[Line], w: f64, h: f64) -> Result<[(f64, f64); 4], String> {
    let angle = |l: &Line| l.1.atan2(l.0).rem_euclid(std::f64::consts::PI);
    let diff = |a: f64, b: f64| {
        let d = (a - b).abs();
        d.min(std::f64::consts::PI - d)
    };
    // The pairing of the four lines into two pairs whose members are most nearly parallel.
    let pairings = [((0, 1), (2, 3)), ((0, 2), (1, 3)), ((0, 3), (1, 2))];
    let cost = |((a, b), (c, d)): ((usize, usize), (usize, usize))| {
        diff(angle(&lines[a]), angle(&lines[b])) + diff(angle(&lines[c]), angle(&lines[d]))
    };
    let ((a, b), (c, d)) = pairings
        .into_iter()
        .min_by(|x, y| cost(*x).total_cmp(&cost(*y)))
        .ok_or("no pairing")?;
    if diff(angle(&lines[a]), angle(&lines[c])) < 0.35 {
        return Err("the contour lines do not form a quadrilateral".into());
    }
    let mut pts = Vec::new();
    for (p, q) in [(a, c), (a, d), (b, c), (b, d)] {
        let x = intersect(&lines[p], &lines[q]).ok_or("parallel contours")?;
        if x.0 < -0.25 * w || x.0 > 1.25 * w || x.1 < -0.25 * h || x.1 > 1.25 * h {
            return Err("anchor points fall outside the reference box".into());
        }
        pts.push(x);
    }
    let (cx, cy) = (
        pts.iter().map(|p| p.0).sum::<f64>() / 4.0,
        pts.iter().map(|p| p.1).sum::<f64>() / 4.0,
    );
    pts.sort_by(|p, q| {
        (p.1 - cy)
            .atan2(p.0 - cx)
            .total_cmp(&(q.1 - cy).atan2(q.0 - cx))
    });
    let area = 0.5
        * (0..4)
            .map(|i| pts[i].0 * pts[(i + 1) % 4].1 - pts[(i + 1) % 4].0 * pts[i].1)
            .sum::<f64>()
            .abs();
    if area < 16.0 {
        return Err("the anchor points enclose no area".into());
    }
    Ok([pts[0], pts[1], pts[2], pts[3]])
}

/// The homography mapping `src` to `dst` (four correspondences) by DLT: the null vector of
/// the 8x9 system (seed eq. 2.4), found by SVD, with Hartley normalization for stability.
pub fn dlt(src: &[(f64, f64); 4], dst: &[(f64, f64); 4]) -> Option<H3> {
    let (ts, ns) = normalizer(src);
    let (td, nd) = normalizer(dst);
    let mut a = Mat::new_rows_cols_with_default(9, 9, CV_64F, core::Scalar::all(0.0)).ok()?;
    for i in 0..4 {
        let (x, y) = ns[i];
        let (u, v) = nd[i];
        let rows = [
            [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u],
            [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v],
        ];
        for (k, r) in rows.iter().enumerate() {
            for (j, val) in r.iter().enumerate() {
                *a.at_2d_mut::<f64>((2 * i + k) as i32, j as i32).ok()? = *val;
            }
        }
    }
    let (mut w, mut u, mut vt) = (Mat::default(), Mat::default(), Mat::default());
    core::sv_decomp(&a, &mut w, &mut u, &mut vt, core::SVD_FULL_UV).ok()?;
    let h: Vec<f64> = (0..9)
        .map(|j| vt.at_2d::<f64>(8, j).copied().unwrap_or(f64::NAN))
        .collect();
    let hn: H3 = h.try_into().ok()?;
    // H = Td^-1 * Hn * Ts
    let h = geometry::mul(&geometry::mul(&inverse_similarity(&td), &hn), &ts);
    (h[8].abs() > 1e-12)
        .then(|| h.map(|v| v / h[8]))
        .filter(|h| h.iter().all(|v| v.is_finite()))
}

/// Similarity moving the points' centroid to the origin with mean distance sqrt(2).
fn normalizer(p: &[(f64, f64); 4]) -> (H3, [(f64, f64); 4]) {
    let (cx, cy) = (
        p.iter().map(|q| q.0).sum::<f64>() / 4.0,
        p.iter().map(|q| q.1).sum::<f64>() / 4.0,
    );
    let md = p
        .iter()
        .map(|q| ((q.0 - cx).powi(2) + (q.1 - cy).powi(2)).sqrt())
        .sum::<f64>()
        / 4.0;
    let s = if md > 0.0 {
        std::f64::consts::SQRT_2 / md
    } else {
        1.0
    };
    let t = [s, 0.0, -s * cx, 0.0, s, -s * cy, 0.0, 0.0, 1.0];
    (t, p.map(|q| (s * (q.0 - cx), s * (q.1 - cy))))
}

fn inverse_similarity(t: &H3) -> H3 {
    let s = t[0];
    [
        1.0 / s,
        0.0,
        -t[2] / s,
        0.0,
        1.0 / s,
        -t[5] / s,
        0.0,
        0.0,
        1.0,
    ]
}

/// Applies a homography to a pixel (no check of the last coordinate).
pub fn apply(h: &H3, x: f64, y: f64) -> (f64, f64) {
    geometry::apply(h, x, y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Point, Scalar, Vector, CV_8UC3};

    #[test]
    fn anchors_must_span_the_detected_box() {
        let b = [100.0, 50.0, 80.0, 60.0];
        let good = [(140.0, 50.5), (179.0, 80.0), (140.0, 110.0), (100.5, 80.0)];
        assert!(spans_box(&good, b).is_ok());
        // A contour fitted to a blob across the right side pulls that anchor 20 px inwards.
        let pulled = [(140.0, 50.5), (159.0, 80.0), (140.0, 110.0), (100.5, 80.0)];
        let e = spans_box(&pulled, b).expect_err("refused");
        assert!(e.contains("right side 21.0 px off"), "{e}");
    }

    #[test]
    fn the_filter_stands_in_for_a_hidden_object_only_briefly() {
        let mut r = Rectifier::new(RectifyParams::default());
        let square = [(0.0, 0.0), (50.0, 0.0), (50.0, 50.0), (0.0, 50.0)];
        for _ in 0..2 {
            assert_eq!(r.filter(Ok(square)).outcome, Outcome::Ok);
        }
        for _ in 0..r.params.max_hold_frames {
            assert_eq!(r.filter(Err("hidden".into())).outcome, Outcome::Replaced);
        }
        let e = r.filter(Err("hidden".into()));
        assert_eq!(e.outcome, Outcome::Failed, "{}", e.reason);
        assert!(e.reason.contains("stood in for 5 frames"), "{}", e.reason);
        // Seen again 200 px away (the camera moved meanwhile): accepted afresh, not an outlier.
        let moved = square.map(|(x, y)| (x + 200.0, y));
        assert_eq!(r.filter(Ok(moved)).outcome, Outcome::Ok);
    }

    #[test]
    fn anchors_that_put_the_horizon_in_the_frame_are_refused() {
        let p = RectifyParams::default();
        let square = [
            (100.0, 100.0),
            (200.0, 100.0),
            (200.0, 200.0),
            (100.0, 200.0),
        ];
        assert!(horizon_outside(&square, (400.0, 300.0), &p).is_ok());
        // Sides converging 6 px above the object: its horizon runs through the frame.
        let steep = [
            (100.0, 200.0),
            (300.0, 200.0),
            (210.0, 150.0),
            (190.0, 150.0),
        ];
        let e = horizon_outside(&steep, (400.0, 300.0), &p).expect_err("refused");
        assert!(e.contains("horizon"), "{e}");
        // The same object at the frame's top edge, the horizon just above the frame, is fine.
        let top = steep.map(|(x, y)| (x, y - 149.0));
        assert!(horizon_outside(&top, (400.0, 60.0), &p).is_ok());
    }

    #[test]
    fn dlt_recovers_a_known_homography() {
        let h: H3 = [1.2, 0.1, 5.0, -0.05, 0.9, 3.0, 0.001, 0.0005, 1.0];
        let src = [(10.0, 10.0), (200.0, 15.0), (210.0, 180.0), (5.0, 190.0)];
        let dst = src.map(|(x, y)| apply(&h, x, y));
        let got = dlt(&src, &dst).expect("solvable");
        for (a, b) in got.iter().zip(h.iter()) {
            assert!((a - b).abs() < 1e-9, "{got:?}");
        }
    }

    fn scene(corners: &[(i32, i32); 4]) -> Mat {
        let mut img = Mat::new_rows_cols_with_default(
            300,
            400,
            CV_8UC3,
            Scalar::new(90.0, 100.0, 110.0, 0.0),
        )
        .expect("mat");
        let pts: Vector<Point> = corners.iter().map(|(x, y)| Point::new(*x, *y)).collect();
        imgproc::fill_convex_poly(&mut img, &pts, Scalar::all(190.0), imgproc::LINE_AA, 0)
            .expect("draw");
        img
    }

    #[test]
    fn finds_the_corners_of_a_drawn_quadrilateral() {
        let truth = [(120, 80), (260, 95), (250, 220), (110, 200)];
        let img = scene(&truth);
        let mut r = Rectifier::new(RectifyParams::default());
        let e = r
            .estimate(&img, Some([100.0, 70.0, 170.0, 160.0]), 0)
            .expect("runs");
        assert_eq!(e.outcome, Outcome::Ok, "{}", e.reason);
        for t in truth {
            let best = e
                .corners
                .iter()
                .map(|c| dist(*c, (t.0 as f64, t.1 as f64)))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1.5, "corner {t:?} found within {best} px");
        }
        // The homography maps the square's side to 2.89 m.
        let h = e.homography.expect("homography");
        let (a, b) = (
            apply(&h, e.corners[0].0, e.corners[0].1),
            apply(&h, e.corners[1].0, e.corners[1].1),
        );
        assert!((dist(a, b) - 2.89).abs() < 1e-9);
    }

    #[test]
    fn the_filter_replaces_outliers_and_failures_with_the_mean_of_the_two_previous() {
        let mut r = Rectifier::new(RectifyParams::default());
        let img = scene(&[(120, 80), (260, 95), (250, 220), (110, 200)]);
        let b = Some([100.0, 70.0, 170.0, 160.0]);
        assert_eq!(r.estimate(&img, b, 0).expect("runs").outcome, Outcome::Ok);
        assert_eq!(r.estimate(&img, b, 1).expect("runs").outcome, Outcome::Ok);
        let moved = scene(&[(20, 10), (390, 20), (380, 290), (10, 280)]);
        let e = r
            .estimate(&moved, Some([0.0, 0.0, 400.0, 300.0]), 2)
            .expect("runs");
        assert_eq!(e.outcome, Outcome::Replaced, "{}", e.reason);
        let e = r.estimate(&img, None, 3).expect("runs");
        assert_eq!(e.outcome, Outcome::Replaced);
        let mut fresh = Rectifier::new(RectifyParams::default());
        assert_eq!(
            fresh.estimate(&img, None, 0).expect("runs").outcome,
            Outcome::Failed
        );
    }
}

/// Anchors on quadrilaterals drawn with exact pixel coverage, where the truth is known to
/// the last bit: the stage's own bias, free of any renderer's.
#[cfg(test)]
mod exact_coverage {
    use super::*;
    use opencv::core::{Scalar, CV_8UC3};

    /// The quadrilateral in `fg` over `bg`, each pixel blended by the share of its square
    /// inside it (the simulator's exact coverage).
    fn render(q: &[(f64, f64); 4], w: i32, h: i32, fg: f64, bg: f64) -> Mat {
        let mut img = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(bg)).expect("mat");
        let shape = simulate::coverage::Convex::new(q).expect("convex");
        for y in 0..h {
            for x in 0..w {
                let a = shape.coverage(x, y);
                let v = (bg * (1.0 - a) + fg * a).round() as u8;
                let p = img.at_2d_mut::<core::Vec3b>(y, x).expect("px");
                *p = core::Vec3b::from([v, v, v]);
            }
        }
        img
    }

    #[test]
    fn anchors_are_within_a_few_hundredths_of_a_pixel() {
        let quads = [
            [(40.3, 30.7), (101.2, 33.1), (97.6, 71.4), (37.9, 66.8)],
            [(30.0, 30.0), (90.0, 30.0), (90.0, 90.0), (30.0, 90.0)],
            [(50.25, 20.5), (95.5, 55.75), (60.0, 100.25), (15.75, 60.5)],
        ];
        for q in quads {
            for (fg, bg) in [(200.0, 100.0), (60.0, 160.0)] {
                let img = render(&q, 130, 120, fg, bg);
                for (t, e) in q.iter().zip(anchor_errors(&img, &q)) {
                    // Before the lines were refitted, 0.07-0.2 px (docs/decisions.md).
                    assert!(e < 0.05, "{q:?} on {bg}: corner {t:?} off by {e:.3} px");
                }
            }
        }
    }

    /// How far each true corner of `q` is from the nearest anchor found in its box.
    fn anchor_errors(img: &Mat, q: &[(f64, f64); 4]) -> Vec<f64> {
        let (x0, x1) = q
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
        let (y0, y1) = q
            .iter()
            .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
        let b = [x0, y0, x1 - x0, y1 - y0];
        let c = anchors(img, b, &RectifyParams::default(), 0)
            .expect("cv")
            .expect("found");
        q.iter()
            .map(|t| c.iter().map(|a| dist(*a, *t)).fold(f64::INFINITY, f64::min))
            .collect()
    }

    #[test]
    fn blocks_standing_on_corners_do_not_move_the_anchors() {
        // As the `lab` targets and worker stand on the corners of its reference square: blocks
        // of another shade over three corners, reaching a fifth of a side along each edge.
        let q = [(40.3, 30.7), (101.2, 33.1), (97.6, 71.4), (37.9, 66.8)];
        let mut img = render(&q, 130, 120, 225.0, 100.0);
        for &(cx, cy) in &q[..3] {
            let r = Rect::new(cx as i32 - 6, cy as i32 - 9, 12, 14);
            imgproc::rectangle(&mut img, r, core::Scalar::all(60.0), -1, imgproc::LINE_8, 0)
                .expect("block");
        }
        for (t, e) in q.iter().zip(anchor_errors(&img, &q)) {
            // 0.03-0.05 px; with the blocks' edges taken for the object's, 0.15 px.
            assert!(e < 0.075, "corner {t:?} off by {e:.3} px");
        }
    }
}
