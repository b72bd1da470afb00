//! A/B comparison of two model versions over the same sessions and annotations: the sides
//! checked against each other, each frame's scores as the paired bootstrap takes them
//! ([`frame_scores`]), and the per-frame regressions (objects one side found and the other
//! missed, new and fixed false positives, verdicts that changed).

use crate::error::{Error, Result};
use crate::join::{
    boxed, categories, class_boxes, greedy_matches, in_truth_ids, level_name, matched_verdicts,
};
use annotate::{Annotations, FrameAnnotations};
use metrics::compare::{CompareParams, FrameScores, MetricDelta, Sessions};
use metrics::report::RegressionRow;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};

/// Layers by session id, each with the name of its file.
pub type Layers = BTreeMap<String, (String, Annotations)>;

/// One side's runs by session id: one model version, one run per session.
pub struct Side {
    pub name: String,
    pub runs: Layers,
    pub model_version: String,
}

impl Side {
    /// Checks and keys one side's runs (`(file name, layer)`): run layers of sessions, one
    /// per session, of one model version.
    pub fn new(name: &str, layers: Vec<(String, Annotations)>) -> Result<Side> {
        let mut runs = Layers::new();
        let mut versions = BTreeSet::new();
        for (file, r) in layers {
            if r.session_id.is_empty() || r.run_id.is_empty() {
                return Err(Error::Input(format!(
                    "{file} (side {name}) is not a run file of a session"
                )));
            }
            if let Some((other, _)) = runs.get(&r.session_id) {
                return Err(Error::Input(format!(
                    "side {name} has two runs of session {}: {other} and {file}; give one run per session",
                    r.session_id
                )));
            }
            versions.insert(r.model_version.clone());
            runs.insert(r.session_id.clone(), (file, r));
        }
        if versions.len() > 1 {
            let all = versions.into_iter().collect::<Vec<_>>().join(", ");
            return Err(Error::Input(format!(
                "side {name} mixes model versions {all}; each side must be one version"
            )));
        }
        let model_version = versions.into_iter().next().unwrap_or_default();
        Ok(Side {
            name: name.into(),
            runs,
            model_version,
        })
    }
}

/// Keys the annotation layers by session, refusing two of one session.
pub fn truths(layers: Vec<(String, Annotations)>) -> Result<Layers> {
    let mut out = Layers::new();
    for (file, g) in layers {
        if let Some((other, _)) = out.get(&g.session_id) {
            return Err(Error::Input(format!(
                "two annotation layers of session {}: {other} and {file}; A and B must be scored against the same annotations, so give one",
                g.session_id
            )));
        }
        out.insert(g.session_id.clone(), (file, g));
    }
    Ok(out)
}

/// The two sides must cover the same sessions, each with its annotations.
fn check_coverage(a: &Side, b: &Side, gt: &Layers) -> Result<()> {
    let only = |x: &Side, y: &Side| -> Vec<String> {
        x.runs
            .iter()
            .filter(|(s, _)| !y.runs.contains_key(*s))
            .map(|(s, (p, _))| format!("{s} ({p})"))
            .collect()
    };
    let (only_a, only_b) = (only(a, b), only(b, a));
    if !only_a.is_empty() || !only_b.is_empty() {
        return Err(Error::Input(format!(
            "A and B must cover the same sessions: only in A: [{}]; only in B: [{}]",
            only_a.join(", "),
            only_b.join(", ")
        )));
    }
    if let Some((s, (p, _))) = a.runs.iter().find(|(s, _)| !gt.contains_key(*s)) {
        return Err(Error::Input(format!(
            "no --gt annotation layer is of session {s} (run {p}); give the annotations of every session"
        )));
    }
    Ok(())
}

/// The frames both runs and the truth have, per session, in order.
type Frames = Vec<Vec<(String, u64)>>;

fn common_frames(a: &Side, b: &Side, gt: &Layers) -> Frames {
    a.runs
        .iter()
        .map(|(s, (_, ra))| {
            let (rb, g) = (&b.runs[s].1, &gt[s].1);
            g.frames
                .keys()
                .filter(|k| ra.frames.contains_key(*k) && rb.frames.contains_key(*k))
                .cloned()
                .collect()
        })
        .collect()
}

/// What the bootstrap needs of one frame of a run against its truth: the boxes per class,
/// the matched pairs' distances and verdicts (the run put in the truth's track ids).
pub fn frame_scores(
    key: &(String, u64),
    gt: &FrameAnnotations,
    run: &FrameAnnotations,
    cat_of: &BTreeMap<String, i64>,
) -> FrameScores {
    let run = in_truth_ids(gt, run);
    let boxes = cat_of
        .iter()
        .map(|(name, &cat)| {
            let (g, d) = class_boxes(gt, &run, name);
            (cat, g, d)
        })
        .collect();
    let est: BTreeMap<(u32, u32), f64> = run
        .proximities
        .iter()
        .map(|p| ((p.worker_track_id, p.machine_track_id), p.distance_m))
        .collect();
    let distances = gt
        .proximities
        .iter()
        .filter(|g| g.distance_m > 0.0)
        .filter_map(|g| {
            Some((
                g.distance_m,
                *est.get(&(g.worker_track_id, g.machine_track_id))?,
            ))
        })
        .collect();
    let verdicts = matched_verdicts(gt, &run)
        .map(|(g, truth, pred, phase)| {
            let pair = format!("{}/{}-{}", key.0, g.worker_track_id, g.machine_track_id);
            (pair, key.1 as i64, truth, pred, phase)
        })
        .collect();
    FrameScores {
        boxes,
        distances,
        verdicts,
    }
}

/// The comparison of two sides: every metric's delta, and the per-frame differences.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    pub deltas: Vec<MetricDelta>,
    pub regressions: Vec<RegressionRow>,
    pub sessions: usize,
    pub frames: usize,
    pub resamples: usize,
    pub seed: u64,
}

/// The bootstrap's settings: resamples and the seed of their draws.
#[derive(Clone, Copy, Debug)]
pub struct Bootstrap {
    pub resamples: usize,
    pub seed: u64,
}

/// Compares side A with side B over the frames both have with their truth.
pub fn compare(a: &Side, b: &Side, gt: &Layers, boot: Bootstrap) -> Result<Comparison> {
    check_coverage(a, b, gt)?;
    let frames = common_frames(a, b, gt);
    let cat_of = categories(
        a.runs
            .values()
            .chain(b.runs.values())
            .chain(gt.values())
            .map(|(_, l)| l),
    );
    let scores = |side: &Side| -> Sessions {
        side.runs
            .iter()
            .zip(&frames)
            .map(|((s, (_, r)), keys)| {
                keys.iter()
                    .map(|k| frame_scores(k, &gt[s].1.frames[k], &r.frames[k], &cat_of))
                    .collect()
            })
            .collect()
    };
    let params = CompareParams {
        resamples: boot.resamples,
        seed: boot.seed,
        categories: cat_of.iter().map(|(n, i)| (*i, n.clone())).collect(),
    };
    let deltas = metrics::compare::compare(&scores(a), &scores(b), &params)?;
    Ok(Comparison {
        deltas,
        regressions: regressions(a, b, gt, &frames),
        sessions: a.runs.len(),
        frames: frames.iter().map(Vec::len).sum(),
        resamples: boot.resamples,
        seed: boot.seed,
    })
}

/// One side in `compare.json`.
#[derive(Serialize)]
pub struct SideSummary {
    pub model_version: String,
    pub runs: Vec<RunRef>,
}

/// A run of a side: its file and its id.
#[derive(Serialize)]
pub struct RunRef {
    pub path: String,
    pub run_id: String,
}

/// `compare.json` (and `--json`): the sides, the deltas and the regression counts.
#[derive(Serialize)]
pub struct CompareSummary<'a> {
    pub a: SideSummary,
    pub b: SideSummary,
    pub sessions: usize,
    pub frames: usize,
    pub resamples: usize,
    pub seed: u64,
    pub metrics: &'a [MetricDelta],
    pub regressions: BTreeMap<String, usize>,
}

fn side_summary(s: &Side) -> SideSummary {
    let runs = s
        .runs
        .values()
        .map(|(p, r)| RunRef {
            path: p.clone(),
            run_id: r.run_id.clone(),
        })
        .collect();
    SideSummary {
        model_version: s.model_version.clone(),
        runs,
    }
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("—".into(), |x| format!("{x:.4}"))
}

impl Comparison {
    /// The number of regression rows of each kind.
    pub fn counts(&self) -> BTreeMap<String, usize> {
        let mut c = BTreeMap::new();
        for r in &self.regressions {
            *c.entry(r.kind.clone()).or_insert(0) += 1;
        }
        c
    }

    pub fn summary<'a>(&'a self, a: &Side, b: &Side) -> CompareSummary<'a> {
        CompareSummary {
            a: side_summary(a),
            b: side_summary(b),
            sessions: self.sessions,
            frames: self.frames,
            resamples: self.resamples,
            seed: self.seed,
            metrics: &self.deltas,
            regressions: self.counts(),
        }
    }

    fn verdict(m: &MetricDelta, a: &Side, b: &Side) -> String {
        match (m.significant, m.better.as_str()) {
            (true, "a") => format!("A better ({}), significant", a.model_version),
            (true, _) => format!("B better ({}), significant", b.model_version),
            _ if m.a.is_none() => "not measured".into(),
            _ => "no significant difference".into(),
        }
    }

    /// The terminal summary: each metric side by side, who is better on what, and the
    /// per-frame differences.
    pub fn text(&self, a: &Side, b: &Side) -> String {
        let mut out = format!(
            "A = {} vs B = {} over {} sessions, {} frames (delta = B - A, paired bootstrap 95% CI)\n",
            a.model_version, b.model_version, self.sessions, self.frames
        );
        for m in &self.deltas {
            let ci = match (m.ci_low, m.ci_high) {
                (Some(l), Some(h)) => format!("[{l:+.4}, {h:+.4}]"),
                _ => "—".into(),
            };
            out += &format!(
                "  {:<28} A {:>8}  B {:>8}  delta {:>9}  {ci:<22} {}\n",
                format!("{}/{}", m.family, m.metric),
                fmt(m.a),
                fmt(m.b),
                m.delta.map_or("—".into(), |d| format!("{d:+.4}")),
                Self::verdict(m, a, b)
            );
        }
        let better = |who: &str| -> String {
            let v: Vec<String> = self
                .deltas
                .iter()
                .filter(|m| m.better == who)
                .map(|m| m.metric.clone())
                .collect();
            if v.is_empty() {
                "nothing".into()
            } else {
                v.join(", ")
            }
        };
        out += &format!(
            "B ({}) is significantly better on: {}; A ({}) on: {}\n",
            b.model_version,
            better("b"),
            a.model_version,
            better("a")
        );
        let c = self.counts();
        let diffs = if c.is_empty() {
            "none".to_string()
        } else {
            c.iter()
                .map(|(k, v)| format!("{v} {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        out + &format!("per-frame differences: {diffs}\n")
    }
}

/// The truth objects a frame's detections found, and the detections that found none.
fn matches(gt: &FrameAnnotations, run: &FrameAnnotations) -> (BTreeSet<usize>, Vec<usize>) {
    let m = greedy_matches(gt, run, |_| true);
    let found = m.iter().flatten().copied().collect();
    let unmatched = (0..m.len()).filter(|&i| m[i].is_none()).collect();
    (found, unmatched)
}

/// Frame by frame, where B differs from A.
fn regressions(a: &Side, b: &Side, gt: &Layers, frames: &Frames) -> Vec<RegressionRow> {
    let mut rows = Vec::new();
    for ((s, (_, ra)), keys) in a.runs.iter().zip(frames) {
        let rb = &b.runs[s].1;
        for k in keys {
            let (g, fa, fb) = (&gt[s].1.frames[k], &ra.frames[k], &rb.frames[k]);
            let base = RegressionRow {
                session_id: s.clone(),
                camera: k.0.clone(),
                timestamp_ns: k.1 as i64,
                frame_index: i64::from(g.frame_index),
                ..Default::default()
            };
            object_changes(&base, g, [fa, fb], &mut rows);
            verdict_changes(&base, g, [fa, fb], &mut rows);
        }
    }
    rows
}

/// Objects one side found and the other missed, and false positives new or fixed in B.
pub fn object_changes(
    base: &RegressionRow,
    g: &FrameAnnotations,
    [fa, fb]: [&FrameAnnotations; 2],
    rows: &mut Vec<RegressionRow>,
) {
    let ((found_a, fp_a), (found_b, fp_b)) = (matches(g, fa), matches(g, fb));
    for (kind, found, other) in [
        ("missed_by_b", &found_a, &found_b),
        ("found_by_b", &found_b, &found_a),
    ] {
        for &k in found.difference(other) {
            let o = &g.objects[k];
            rows.push(RegressionRow {
                kind: kind.into(),
                class_name: o.class_name.clone(),
                gt_track_id: Some(i64::from(o.track_id)),
                bbox: boxed(o),
                ..base.clone()
            });
        }
    }
    // A false positive is "new" when the other side has none of the same class there.
    let overlaps = |d: &schemas::proto::DetectedObject, run: &FrameAnnotations, fps: &[usize]| {
        fps.iter().any(|&j| {
            let o = &run.objects[j];
            o.class_name == d.class_name
                && matches!((o.r#box.as_ref(), d.r#box.as_ref()), (Some(x), Some(y)) if metrics::iou(x, y) >= 0.5)
        })
    };
    for (kind, run, fps, other_run, other_fps) in [
        ("new_false_positive_b", fb, &fp_b, fa, &fp_a),
        ("fixed_false_positive_b", fa, &fp_a, fb, &fp_b),
    ] {
        for &i in fps.iter() {
            let d = &run.objects[i];
            if !overlaps(d, other_run, other_fps) {
                rows.push(RegressionRow {
                    kind: kind.into(),
                    class_name: d.class_name.clone(),
                    bbox: boxed(d),
                    score: Some(d.score),
                    ..base.clone()
                });
            }
        }
    }
}

/// Pairs whose verdict level differs between A and B (both in the truth's track ids).
pub fn verdict_changes(
    base: &RegressionRow,
    g: &FrameAnnotations,
    [fa, fb]: [&FrameAnnotations; 2],
    rows: &mut Vec<RegressionRow>,
) {
    let (ma, mb) = (in_truth_ids(g, fa), in_truth_ids(g, fb));
    let levels = |f: &FrameAnnotations| -> BTreeMap<(u32, u32), (i32, String)> {
        f.verdicts
            .iter()
            .map(|v| {
                (
                    (v.worker_track_id, v.machine_track_id),
                    (v.level, v.machine_class.clone()),
                )
            })
            .collect()
    };
    let (la, lb, lg) = (levels(&ma), levels(&mb), levels(g));
    for (pair, (level_a, class)) in &la {
        let Some((level_b, _)) = lb.get(pair) else {
            continue;
        };
        if level_a != level_b {
            rows.push(RegressionRow {
                kind: "verdict_changed".into(),
                class_name: class.clone(),
                gt_track_id: Some(i64::from(pair.0)),
                machine_track_id: Some(i64::from(pair.1)),
                gt_level: lg.get(pair).and_then(|(l, _)| level_name(*l)),
                a_level: level_name(*level_a),
                b_level: level_name(*level_b),
                ..base.clone()
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::join::tests::object;

    fn layer(
        session: &str,
        run: &str,
        version: &str,
        objects: Vec<schemas::proto::DetectedObject>,
    ) -> Annotations {
        let mut a = Annotations {
            session_id: session.into(),
            run_id: run.into(),
            model_version: version.into(),
            ..Default::default()
        };
        a.frame("cam", 0, 0).objects = objects;
        a
    }

    #[test]
    fn a_side_is_one_version_with_one_run_per_session() {
        let r = |s: &str, v: &str| (format!("{s}.mcap"), layer(s, "r", v, vec![]));
        assert!(Side::new("A", vec![r("s1", "v1"), r("s2", "v1")]).is_ok());
        let e = Side::new("A", vec![r("s1", "v1"), r("s2", "v2")])
            .err()
            .unwrap();
        assert!(e.to_string().contains("mixes model versions v1, v2"), "{e}");
        let e = Side::new("B", vec![r("s1", "v1"), r("s1", "v1")])
            .err()
            .unwrap();
        assert!(e.to_string().contains("two runs of session s1"), "{e}");
        assert!(truths(vec![r("s1", ""), r("s1", "")]).is_err());
    }

    #[test]
    fn regressions_name_what_b_missed_and_its_new_false_positives() {
        let truth = object("worker", 5, [0.0, 0.0, 10.0, 10.0], 1.0);
        let found = object("worker", 1, [0.0, 0.0, 10.0, 10.0], 0.9);
        let stray = object("excavator", 2, [50.0, 50.0, 10.0, 10.0], 0.7);
        let a = Side::new("A", vec![("a".into(), layer("s", "ra", "v1", vec![found]))]).unwrap();
        let b = Side::new("B", vec![("b".into(), layer("s", "rb", "v2", vec![stray]))]).unwrap();
        let gt = truths(vec![("gt".into(), layer("s", "", "", vec![truth]))]).unwrap();
        let c = compare(
            &a,
            &b,
            &gt,
            Bootstrap {
                resamples: 10,
                seed: 1,
            },
        )
        .unwrap();
        assert_eq!((c.sessions, c.frames), (1, 1));
        let kinds: Vec<&str> = c.regressions.iter().map(|r| r.kind.as_str()).collect();
        assert_eq!(kinds, vec!["missed_by_b", "new_false_positive_b"]);
        assert_eq!(c.counts()["missed_by_b"], 1);
        assert!(c
            .text(&a, &b)
            .contains("per-frame differences: 1 missed_by_b, 1 new_false_positive_b"));
        let d = c.deltas.iter().find(|m| m.metric == "AP50").unwrap();
        // pycocotools' precision is tp / (tp + fp + eps): a perfect AP is just under 1.
        assert!(
            d.a.is_some_and(|a| a > 0.999_999) && d.b == Some(0.0),
            "{d:?}"
        );
    }
}
