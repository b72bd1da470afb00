//! Joining a run's frame to the truth's: categories over both layers, the greedy
//! one-to-one matching of detections to true objects, and the run's track ids put into the
//! truth's so that pairs and verdicts join on one set of ids.

use annotate::{Annotations, FrameAnnotations};
use metrics::detection::{DetBox, GtBox};
use metrics::verdict::{Level, Phase};
use schemas::proto::{DetectedObject, Verdict};
use std::collections::{BTreeMap, BTreeSet};

/// An object's box as `[x, y, w, h]`, when it has one.
pub fn boxed(o: &DetectedObject) -> Option<[f64; 4]> {
    o.r#box.as_ref().map(|b| [b.x, b.y, b.width, b.height])
}

/// Class name -> category id (from 1, in name order) over every class the layers name.
///
/// ```
/// let mut a = annotate::Annotations::default();
/// for class in ["worker", "excavator"] {
///     let o = schemas::proto::DetectedObject { class_name: class.into(), ..Default::default() };
///     a.frame("cam", 0, 0).objects.push(o);
/// }
/// let ids = scoring::join::categories([&a].into_iter());
/// assert_eq!(ids["excavator"], 1);
/// assert_eq!(ids["worker"], 2);
/// ```
pub fn categories<'a>(layers: impl Iterator<Item = &'a Annotations>) -> BTreeMap<String, i64> {
    let names: BTreeSet<&str> = layers
        .flat_map(|l| l.frames.values())
        .flat_map(|f| f.objects.iter().map(|o| o.class_name.as_str()))
        .collect();
    names
        .into_iter()
        .enumerate()
        .map(|(i, n)| (n.to_string(), i as i64 + 1))
        .collect()
}

/// A frame's ground truths and detections of one class, as the detection metrics take them.
pub fn class_boxes(
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
    class: &str,
) -> (Vec<GtBox>, Vec<DetBox>) {
    let gts = gt
        .objects
        .iter()
        .filter(|o| o.class_name == class)
        .filter_map(|o| boxed(o).map(|b| (o, b)))
        .enumerate()
        .map(|(i, (o, b))| GtBox {
            id: i as i64 + 1,
            bbox: b,
            area: b[2] * b[3],
            crowd: o.ignore,
        })
        .collect();
    let dets = run
        .objects
        .iter()
        .filter(|o| o.class_name == class)
        .filter_map(|o| boxed(o).map(|b| (o, b)))
        .enumerate()
        .map(|(i, (o, b))| DetBox {
            index: i as u32,
            bbox: b,
            score: o.score,
        })
        .collect();
    (gts, dets)
}

/// Marks a run track id that no ground-truth object of the frame took: it can never equal a
/// truth id, so its pairs count as the run's alone.
const UNMATCHED: u32 = 0x8000_0000;

/// The run's frame with its track ids replaced by the ids of the ground-truth objects they
/// found (same class, IoU >= 0.5, highest score first, each truth taken once), so that pairs
/// and verdicts join on the truth's ids. Runs tracked from the annotations already share them.
pub fn in_truth_ids(gt: &FrameAnnotations, run: &FrameAnnotations) -> FrameAnnotations {
    let ids = truth_ids(gt, run);
    let map = |id: u32| ids.get(&id).copied().unwrap_or(UNMATCHED | id);
    let mut out = run.clone();
    for o in &mut out.objects {
        o.track_id = map(o.track_id);
    }
    for p in &mut out.proximities {
        (p.worker_track_id, p.machine_track_id) = (map(p.worker_track_id), map(p.machine_track_id));
    }
    for v in &mut out.verdicts {
        (v.worker_track_id, v.machine_track_id) = (map(v.worker_track_id), map(v.machine_track_id));
    }
    out
}

/// Run track id -> the truth's track id, for the tracked run objects of a frame that found one.
pub fn truth_ids(gt: &FrameAnnotations, run: &FrameAnnotations) -> BTreeMap<u32, u32> {
    greedy_matches(gt, run, |o| o.track_id != 0)
        .into_iter()
        .enumerate()
        .filter_map(|(i, g)| Some((run.objects[i].track_id, gt.objects[g?].track_id)))
        .collect()
}

/// For each run object, the truth object it found, if any: the run's objects that `take`
/// admits, highest score first (ties in order), each take the free truth object of the same
/// class with the highest IoU >= 0.5 (ties: the first).
pub fn greedy_matches(
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
    take: impl Fn(&DetectedObject) -> bool,
) -> Vec<Option<usize>> {
    let mut order: Vec<usize> = (0..run.objects.len())
        .filter(|&i| take(&run.objects[i]))
        .collect();
    order.sort_by(|&a, &b| run.objects[b].score.total_cmp(&run.objects[a].score));
    let mut taken = vec![false; gt.objects.len()];
    let mut found = vec![None; run.objects.len()];
    for i in order {
        let o = &run.objects[i];
        let Some(ob) = o.r#box.as_ref() else { continue };
        let best = gt
            .objects
            .iter()
            .enumerate()
            .filter(|(k, g)| !taken[*k] && g.class_name == o.class_name)
            .filter_map(|(k, g)| Some((k, metrics::iou(g.r#box.as_ref()?, ob))))
            .filter(|(_, iou)| *iou >= 0.5)
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
        if let Some((k, _)) = best {
            taken[k] = true;
            found[i] = Some(k);
        }
    }
    found
}

/// A verdict level of the wire format (1 safe, 2 cautious, 3 hazardous).
pub fn level(v: i32) -> Option<Level> {
    match v {
        1 => Some(Level::Safe),
        2 => Some(Level::Cautious),
        3 => Some(Level::Hazardous),
        _ => None,
    }
}

/// A wire verdict level's name ("safe", "cautious", "hazardous").
pub fn level_name(v: i32) -> Option<String> {
    level(v).map(|l| format!("{l:?}").to_lowercase())
}

/// Each true verdict with the run's for the same pair: (truth's, truth, predicted, phase).
pub fn matched_verdicts<'a>(
    gt: &'a FrameAnnotations,
    run: &'a FrameAnnotations,
) -> impl Iterator<Item = (&'a Verdict, Level, Level, Phase)> + 'a {
    gt.verdicts.iter().filter_map(|g| {
        let r = run.verdicts.iter().find(|r| {
            r.worker_track_id == g.worker_track_id && r.machine_track_id == g.machine_track_id
        })?;
        let phase = match r.phase {
            2 => Phase::Relation,
            3 => Phase::Pose,
            _ => Phase::Proximity,
        };
        Some((g, level(g.level)?, level(r.level)?, phase))
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub fn object(class: &str, track: u32, b: [f64; 4], score: f64) -> DetectedObject {
        DetectedObject::boxed(class, track, b, score)
    }

    fn frame(objects: Vec<DetectedObject>) -> FrameAnnotations {
        FrameAnnotations {
            objects,
            ..Default::default()
        }
    }

    #[test]
    fn the_best_scored_detection_takes_the_truth_first() {
        let gt = frame(vec![object("worker", 7, [0.0, 0.0, 10.0, 10.0], 1.0)]);
        let run = frame(vec![
            object("worker", 1, [1.0, 0.0, 10.0, 10.0], 0.4),
            object("worker", 2, [0.0, 0.0, 10.0, 10.0], 0.9),
            object("excavator", 3, [0.0, 0.0, 10.0, 10.0], 0.99),
        ]);
        assert_eq!(
            greedy_matches(&gt, &run, |_| true),
            vec![None, Some(0), None]
        );
        let ids = truth_ids(&gt, &run);
        assert_eq!(ids, BTreeMap::from([(2, 7)]));
        let moved = in_truth_ids(&gt, &run);
        let tracks: Vec<u32> = moved.objects.iter().map(|o| o.track_id).collect();
        assert_eq!(tracks, vec![UNMATCHED | 1, 7, UNMATCHED | 3]);
    }

    #[test]
    fn boxes_below_half_overlap_do_not_match() {
        let gt = frame(vec![object("worker", 1, [0.0, 0.0, 10.0, 10.0], 1.0)]);
        let run = frame(vec![object("worker", 1, [6.0, 0.0, 10.0, 10.0], 0.9)]);
        assert_eq!(greedy_matches(&gt, &run, |_| true), vec![None]);
    }

    #[test]
    fn class_boxes_number_truths_from_one_and_keep_detection_order() {
        let mut crowd = object("worker", 2, [5.0, 5.0, 2.0, 3.0], 1.0);
        crowd.ignore = true;
        let gt = frame(vec![object("worker", 1, [0.0, 0.0, 4.0, 4.0], 1.0), crowd]);
        let run = frame(vec![object("worker", 1, [0.0, 0.0, 4.0, 4.0], 0.3)]);
        let (g, d) = class_boxes(&gt, &run, "worker");
        assert_eq!(g.iter().map(|b| b.id).collect::<Vec<_>>(), vec![1, 2]);
        assert!(g[1].crowd && g[1].area == 6.0);
        assert_eq!((d[0].index, d[0].score), (0, 0.3));
        assert!(class_boxes(&gt, &run, "excavator").0.is_empty());
    }

    #[test]
    fn levels_name_the_wire_values() {
        assert_eq!(level_name(3).as_deref(), Some("hazardous"));
        assert_eq!(level_name(0), None);
    }
}
