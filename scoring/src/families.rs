//! Per-frame scoring of the families that need more than boxes: localization (ALE and the
//! position error), worker–machine proximity, verdicts, and the per-frame pair table. Every
//! function takes a joined frame whose run side is already in the truth's track ids ([`crate::join::in_truth_ids`]).

use crate::join::{level_name, matched_verdicts};
use annotate::FrameAnnotations;
use metrics::localization::LocalizationState;
use metrics::proximity::ProximityState;
use metrics::report::PairRow;
use metrics::verdict::VerdictState;
use metrics::Result;
use schemas::proto::rectification::Status;
use schemas::proto::{Box2D, DetectedObject, Rectification};
use std::collections::{BTreeMap, BTreeSet};

/// What localization needs of a joined frame: both sides' objects (the run's in the truth's
/// track ids) and, where the layers have them, each side's rectification of the frame.
pub struct LocalizationFrame<'a> {
    pub gt: &'a FrameAnnotations,
    pub run: &'a FrameAnnotations,
    pub gt_rectification: Option<&'a Rectification>,
    pub run_rectification: Option<&'a Rectification>,
}

/// The seed's SF at a pixel: the ground's metres per pixel there, `sqrt(|det J|)` of the
/// image-to-ground homography's Jacobian (the side of the ground square one pixel covers,
/// the same measure `simulate` records as `metres_per_pixel`). None where the pixel maps to
/// infinity or the scale is not a positive number.
pub fn metres_per_pixel(h: &[f64; 9], (u, v): (f64, f64)) -> Option<f64> {
    let w = h[6] * u + h[7] * v + h[8];
    let (x, y) = schemas::geometry::map_point(h, u, v)?;
    let det =
        ((h[0] - x * h[6]) * (h[4] - y * h[7]) - (h[1] - x * h[7]) * (h[3] - y * h[6])) / (w * w);
    let s = det.abs().sqrt();
    (s.is_finite() && s > 0.0).then_some(s)
}

fn homography(r: Option<&Rectification>) -> Option<[f64; 9]> {
    r?.image_to_ground
        .as_ref()
        .and_then(|h| <[f64; 9]>::try_from(h.h.as_slice()).ok())
}

/// A run frame rectified from a reference object has its positions in that object's frame,
/// not the truth's: the ground-frame position error means nothing there.
fn in_reference_frame(r: Option<&Rectification>) -> bool {
    r.is_some_and(|r| {
        !r.reference_object.is_empty()
            && matches!(
                Status::try_from(r.status),
                Ok(Status::Ok | Status::ReplacedByFilter)
            )
    })
}

fn centre(b: &Box2D) -> [f64; 2] {
    [b.x + b.width / 2.0, b.y + b.height / 2.0]
}

/// The true object's ground contact pixel: its `ground_point` when the layer gives a finite
/// one, else the bottom centre of its box.
fn true_ground_pixel(g: &DetectedObject, b: &Box2D) -> (f64, f64) {
    match &g.ground_point {
        Some(p) if p.x.is_finite() && p.y.is_finite() => (p.x, p.y),
        _ => (b.x + b.width / 2.0, b.y + b.height),
    }
}

/// Localization of `class` in one frame: each ground truth of the class (not ignored) and
/// the detection of the same class that overlaps it best (IoU >= 0.5, highest score first,
/// each used once). ALE (eq. 2.3) takes SF times the pixel distance of the two box centres,
/// SF the metres per pixel at the true ground point, from the truth's homography (exact),
/// else the run's own (calibrated or from the reference object, in metres either way); a
/// match with neither counts as `unscaled`. The position error takes the ground distance of
/// the two world positions, where both have one and the run's frame is the truth's.
pub fn localize(loc: &mut LocalizationState, class: &str, f: &LocalizationFrame<'_>) -> Result<()> {
    let mut dets: Vec<&DetectedObject> = f
        .run
        .objects
        .iter()
        .filter(|o| o.class_name == class)
        .collect();
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut used = vec![false; dets.len()];
    let h = homography(f.gt_rectification).or_else(|| homography(f.run_rectification));
    let site_frame = !in_reference_frame(f.run_rectification);
    for g in
        f.gt.objects
            .iter()
            .filter(|o| o.class_name == class && !o.ignore)
    {
        let Some(gb) = g.r#box.as_ref() else {
            continue;
        };
        let best = dets.iter().enumerate().position(|(i, d)| {
            !used[i] && d.r#box.as_ref().is_some_and(|b| metrics::iou(b, gb) >= 0.5)
        });
        let Some(i) = best else {
            continue;
        };
        used[i] = true;
        let d = dets[i];
        let db = d.r#box.as_ref().unwrap_or(gb);
        match h.and_then(|h| metres_per_pixel(&h, true_ground_pixel(g, gb))) {
            Some(sf) => loc.ale.add(class, centre(gb), centre(db), sf)?,
            None => loc.unscaled += 1,
        }
        let world = |o: &DetectedObject| {
            o.world_position
                .as_ref()
                .filter(|_| o.has_world_position)
                .map(|p| [p.x, p.y])
        };
        if let (true, Some(gw), Some(dw)) = (site_frame, world(g), world(d)) {
            loc.position.add(class, gw, dw, 1.0)?;
        }
    }
    Ok(())
}

/// Worker–machine pairs of joined frames: on both sides, or on one only (counted, not scored).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PairCounts {
    pub joined: u64,
    pub only_run: u64,
    pub only_gt: u64,
}

impl PairCounts {
    pub fn add(&mut self, other: &PairCounts) {
        self.joined += other.joined;
        self.only_run += other.only_run;
        self.only_gt += other.only_gt;
    }
}

/// MADE / MAPE of the run's worker–machine distances against the truth, pairs matched by
/// their (worker, machine) track ids.
pub fn proximities(
    prox: &mut ProximityState,
    counts: &mut PairCounts,
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
) -> Result<()> {
    let key = |p: &schemas::proto::Proximity| (p.worker_track_id, p.machine_track_id);
    let run_pairs: BTreeMap<(u32, u32), f64> = run
        .proximities
        .iter()
        .map(|p| (key(p), p.distance_m))
        .collect();
    for g in &gt.proximities {
        match run_pairs.get(&key(g)) {
            Some(d) if g.distance_m > 0.0 => {
                prox.add(&g.machine_class, g.distance_m, *d)?;
                counts.joined += 1;
            }
            Some(_) => counts.joined += 1,
            None => counts.only_gt += 1,
        }
    }
    let gt_keys: BTreeSet<(u32, u32)> = gt.proximities.iter().map(key).collect();
    counts.only_run += run_pairs.keys().filter(|k| !gt_keys.contains(k)).count() as u64;
    Ok(())
}

/// Verdict confusion: each true verdict against the run's for the same pair and frame.
/// `scope` prefixes the pair keys, so that pairs of different sessions never meet.
pub fn judge(
    st: &mut VerdictState,
    scope: &str,
    ts: u64,
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
) -> Result<()> {
    for (g, truth, pred, phase) in matched_verdicts(gt, run) {
        let pair = format!("{scope}{}-{}", g.worker_track_id, g.machine_track_id);
        st.add(&pair, ts as i64, truth, pred, phase)?;
    }
    Ok(())
}

/// Every pair of a joined frame, with the truth's and the run's distance and level.
pub fn pair_table(
    key: &(String, u64),
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
) -> Vec<PairRow> {
    let mut rows: BTreeMap<(u32, u32), PairRow> = BTreeMap::new();
    let index = i64::from(gt.frame_index.max(run.frame_index));
    let blank = |w: u32, m: u32, class: &str| PairRow {
        camera: key.0.clone(),
        timestamp_ns: key.1 as i64,
        frame_index: index,
        worker_track_id: i64::from(w),
        machine_track_id: i64::from(m),
        machine_class: class.to_string(),
        ..Default::default()
    };
    for p in &gt.proximities {
        let row = rows.entry((p.worker_track_id, p.machine_track_id));
        row.or_insert_with(|| blank(p.worker_track_id, p.machine_track_id, &p.machine_class))
            .gt_distance_m = Some(p.distance_m);
    }
    for p in &run.proximities {
        let row = rows.entry((p.worker_track_id, p.machine_track_id));
        row.or_insert_with(|| blank(p.worker_track_id, p.machine_track_id, &p.machine_class))
            .run_distance_m = Some(p.distance_m);
    }
    for v in &gt.verdicts {
        let row = rows.entry((v.worker_track_id, v.machine_track_id));
        row.or_insert_with(|| blank(v.worker_track_id, v.machine_track_id, &v.machine_class))
            .gt_level = level_name(v.level);
    }
    for v in &run.verdicts {
        let row = rows.entry((v.worker_track_id, v.machine_track_id));
        row.or_insert_with(|| blank(v.worker_track_id, v.machine_track_id, &v.machine_class))
            .run_level = level_name(v.level);
    }
    rows.into_values().collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::proto::{Proximity, Verdict};

    fn pair(w: u32, m: u32, d: f64) -> Proximity {
        Proximity {
            worker_track_id: w,
            machine_track_id: m,
            machine_class: "excavator".into(),
            distance_m: d,
            ..Default::default()
        }
    }

    #[test]
    fn pairs_on_one_side_are_counted_not_scored() {
        let gt = FrameAnnotations {
            proximities: vec![pair(1, 2, 4.0), pair(3, 2, 5.0)],
            ..Default::default()
        };
        let run = FrameAnnotations {
            proximities: vec![pair(1, 2, 5.0), pair(9, 2, 1.0)],
            ..Default::default()
        };
        let (mut prox, mut counts) = (ProximityState::default(), PairCounts::default());
        proximities(&mut prox, &mut counts, &gt, &run).unwrap();
        assert_eq!((counts.joined, counts.only_run, counts.only_gt), (1, 1, 1));
        let st = prox.overall().unwrap();
        assert_eq!((st.n, st.made, st.mape), (1, 1.0, 25.0));
        let rows = pair_table(&("cam".into(), 5), &gt, &run);
        assert_eq!(rows.len(), 3);
        assert_eq!(
            (rows[0].gt_distance_m, rows[0].run_distance_m),
            (Some(4.0), Some(5.0))
        );
    }

    fn object(b: [f64; 4], world: [f64; 2], score: f64) -> DetectedObject {
        DetectedObject {
            class_name: "worker".into(),
            score,
            r#box: Some(Box2D {
                x: b[0],
                y: b[1],
                width: b[2],
                height: b[3],
            }),
            world_position: Some(schemas::proto::Point3 {
                x: world[0],
                y: world[1],
                z: 0.0,
            }),
            has_world_position: true,
            ..Default::default()
        }
    }

    fn rect(h: [f64; 9], reference: &str) -> Rectification {
        Rectification {
            status: Status::Ok as i32,
            image_to_ground: Some(schemas::proto::Homography { h: h.to_vec() }),
            reference_object: reference.into(),
            ..Default::default()
        }
    }

    #[test]
    fn metres_per_pixel_is_the_jacobian_scale() {
        let scale = [0.05, 0.0, 3.0, 0.0, 0.05, -1.0, 0.0, 0.0, 1.0];
        assert!((metres_per_pixel(&scale, (10.0, 20.0)).unwrap() - 0.05).abs() < 1e-15);
        // A perspective one against the area of the ground square a pixel covers.
        let h = [0.04, 0.01, 1.0, -0.005, 0.06, 2.0, 1e-5, 2e-4, 1.0];
        let (u, v) = (320.0, 240.0);
        let m = |du: f64, dv: f64| schemas::geometry::map_point(&h, u + du, v + dv).unwrap();
        let (p, px, py) = (m(0.0, 0.0), m(1e-3, 0.0), m(0.0, 1e-3));
        let area = ((px.0 - p.0) * (py.1 - p.1) - (px.1 - p.1) * (py.0 - p.0)).abs() / 1e-6;
        let got = metres_per_pixel(&h, (u, v)).unwrap();
        assert!(
            (got - area.sqrt()).abs() < 1e-6 * got,
            "{got} {}",
            area.sqrt()
        );
        let horizon = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, -5.0];
        assert_eq!(metres_per_pixel(&horizon, (0.0, 5.0)), None);
    }

    #[test]
    fn ale_scales_centre_pixels_and_position_error_needs_the_site_frame() {
        let gt = FrameAnnotations {
            objects: vec![object([100.0, 100.0, 20.0, 40.0], [5.0, 5.0], 1.0)],
            ..Default::default()
        };
        // 3 px right, 4 px down: 5 px between the centres; positions 24 m apart (another frame).
        let run = FrameAnnotations {
            objects: vec![object([103.0, 104.0, 20.0, 40.0], [29.0, 5.0], 0.9)],
            ..Default::default()
        };
        let truth = rect([0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 1.0], "");
        let own = rect([0.2, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0], "footing");
        let score = |g: Option<&Rectification>, r: Option<&Rectification>| {
            let mut loc = LocalizationState::default();
            let f = LocalizationFrame {
                gt: &gt,
                run: &run,
                gt_rectification: g,
                run_rectification: r,
            };
            localize(&mut loc, "worker", &f).unwrap();
            loc
        };
        let both = score(Some(&truth), Some(&own));
        assert!((both.ale.class("worker").unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(
            both.position.overall(),
            None,
            "reference frame: no position error"
        );
        let run_only = score(None, Some(&own));
        assert!(
            (run_only.ale.overall().unwrap() - 1.0).abs() < 1e-12,
            "the run's SF"
        );
        let neither = score(None, None);
        assert_eq!((neither.ale.overall(), neither.unscaled), (None, 1));
        assert_eq!(
            neither.position.overall(),
            Some(24.0),
            "no reference: the site frame"
        );
    }

    #[test]
    fn verdicts_are_judged_per_pair() {
        let v = |level: i32| Verdict {
            worker_track_id: 1,
            machine_track_id: 2,
            level,
            ..Default::default()
        };
        let gt = FrameAnnotations {
            verdicts: vec![v(3)],
            ..Default::default()
        };
        let run = FrameAnnotations {
            verdicts: vec![v(1)],
            ..Default::default()
        };
        let mut st = VerdictState::default();
        judge(&mut st, "s/", 0, &gt, &run).unwrap();
        let s = st.summarize();
        assert_eq!(s.frames, 1);
        assert_eq!(s.confusion[2][0], 1, "a hazard judged safe");
        assert_eq!(s.missed_hazard_rate, Some(1.0));
    }
}
