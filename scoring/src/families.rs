//! Per-frame scoring of the families that need more than boxes: localization (ALE),
//! worker–machine proximity, verdicts, and the per-frame pair table. Every function takes a
//! joined frame whose run side is already in the truth's track ids ([`crate::join::in_truth_ids`]).

use crate::join::{level_name, matched_verdicts};
use annotate::FrameAnnotations;
use metrics::localization::AleState;
use metrics::proximity::ProximityState;
use metrics::report::PairRow;
use metrics::verdict::VerdictState;
use metrics::Result;
use schemas::proto::DetectedObject;
use std::collections::{BTreeMap, BTreeSet};

/// ALE: each ground truth of `class` with a world position, and the detection of the same
/// class that overlaps it best (IoU >= 0.5, highest score first, each used once).
pub fn localize(
    ale: &mut AleState,
    class: &str,
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
) -> Result<()> {
    let mut dets: Vec<&DetectedObject> = run
        .objects
        .iter()
        .filter(|o| o.class_name == class && o.has_world_position)
        .collect();
    dets.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut used = vec![false; dets.len()];
    for g in gt
        .objects
        .iter()
        .filter(|o| o.class_name == class && o.has_world_position && !o.ignore)
    {
        let (Some(gb), Some(gw)) = (g.r#box.as_ref(), g.world_position.as_ref()) else {
            continue;
        };
        let best = dets
            .iter()
            .enumerate()
            .filter(|(i, d)| {
                !used[*i] && d.r#box.as_ref().is_some_and(|b| metrics::iou(b, gb) >= 0.5)
            })
            .map(|(i, _)| i)
            .next();
        if let Some(i) = best {
            used[i] = true;
            if let Some(dw) = dets[i].world_position.as_ref() {
                ale.add(class, [gw.x, gw.y], [dw.x, dw.y], 1.0)?;
            }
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
