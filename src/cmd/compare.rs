//! `sitecap compare`: two model versions over the same sessions and annotations.

use super::metrics_layers::{
    boxed, categories, frame_scores, greedy_matches, in_truth_ids, level_name,
};
use super::signing::{self, SignArgs};
use annotate::{Annotations, FrameAnnotations};
use anyhow::{bail, Context, Result};
use metrics::compare::{CompareParams, MetricDelta, Sessions};
use metrics::report::{self, CompareMeta, RegressionRow};
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::ExitCode;

/// Compare two sets of runs (A and B: two model versions over the same sessions) against the
/// same annotations.
///
/// Every metric side by side (COCO AP, AP50, AP75, VOC 11-point mAP, proximity MADE and MAPE,
/// verdict accuracy, missed-hazard and false-alarm rates) with its delta B − A and a paired
/// bootstrap 95% confidence interval over sessions and frames (seeded; the seed is
/// recorded). Writes DIR/compare_summary.parquet, DIR/regressions.parquet (objects A found and
/// B missed and the reverse, new and fixed false positives, verdicts that changed),
/// DIR/compare.json and a manifest of every input and output (signed with --sign-key). The
/// terminal summary says which version is better on what, and whether it is significant.
#[derive(clap::Args)]
pub struct Args {
    /// Runs of version A (one per session).
    #[arg(long = "a", value_name = "RUN", required = true, num_args = 1..)]
    a: Vec<PathBuf>,
    /// Runs of version B, over the same sessions.
    #[arg(long = "b", value_name = "RUN", required = true, num_args = 1..)]
    b: Vec<PathBuf>,
    /// The annotation layers of those sessions (one per session).
    #[arg(long, value_name = "GT", required = true, num_args = 1..)]
    gt: Vec<PathBuf>,
    /// Output directory (must not exist yet, or be empty).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 1000)]
    resamples: usize,
    /// Seed of the bootstrap's draws (recorded in the outputs).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print the comparison as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    sign: SignArgs,
}

/// One side's layers by session id.
struct Side {
    name: &'static str,
    runs: BTreeMap<String, (PathBuf, Annotations)>,
    model_version: String,
}

fn read_side(name: &'static str, paths: &[PathBuf]) -> Result<Side> {
    let mut runs: BTreeMap<String, (PathBuf, Annotations)> = BTreeMap::new();
    let mut versions = BTreeSet::new();
    for p in paths {
        let r = Annotations::read(p).with_context(|| format!("reading {}", p.display()))?;
        if r.session_id.is_empty() || r.run_id.is_empty() {
            bail!(
                "{} (side {name}) is not a run file of a session",
                p.display()
            );
        }
        if let Some((other, _)) = runs.get(&r.session_id) {
            bail!(
                "side {name} has two runs of session {}: {} and {}; give one run per session",
                r.session_id,
                other.display(),
                p.display()
            );
        }
        versions.insert(r.model_version.clone());
        runs.insert(r.session_id.clone(), (p.clone(), r));
    }
    if versions.len() > 1 {
        bail!(
            "side {name} mixes model versions {}; each side must be one version",
            versions.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    Ok(Side {
        name,
        runs,
        model_version: versions.into_iter().next().unwrap_or_default(),
    })
}

fn read_truth(paths: &[PathBuf]) -> Result<BTreeMap<String, (PathBuf, Annotations)>> {
    let mut out: BTreeMap<String, (PathBuf, Annotations)> = BTreeMap::new();
    for p in paths {
        let g = Annotations::read(p).with_context(|| format!("reading {}", p.display()))?;
        if let Some((other, _)) = out.get(&g.session_id) {
            bail!(
                "two annotation layers of session {}: {} and {}; A and B must be scored against the same annotations, so give one",
                g.session_id,
                other.display(),
                p.display()
            );
        }
        out.insert(g.session_id.clone(), (p.clone(), g));
    }
    Ok(out)
}

/// The two sides must cover the same sessions, each with its annotations.
fn check_coverage(a: &Side, b: &Side, gt: &BTreeMap<String, (PathBuf, Annotations)>) -> Result<()> {
    let only = |x: &Side, y: &Side| -> Vec<String> {
        x.runs
            .iter()
            .filter(|(s, _)| !y.runs.contains_key(*s))
            .map(|(s, (p, _))| format!("{s} ({})", p.display()))
            .collect()
    };
    let (only_a, only_b) = (only(a, b), only(b, a));
    if !only_a.is_empty() || !only_b.is_empty() {
        bail!(
            "A and B must cover the same sessions: only in A: [{}]; only in B: [{}]",
            only_a.join(", "),
            only_b.join(", ")
        );
    }
    if let Some((s, (p, _))) = a.runs.iter().find(|(s, _)| !gt.contains_key(*s)) {
        bail!(
            "no --gt annotation layer is of session {s} (run {}); give the annotations of every session",
            p.display()
        );
    }
    Ok(())
}

/// The frames both runs and the truth have, per session, in order.
type Frames = Vec<Vec<(String, u64)>>;

fn common_frames(a: &Side, b: &Side, gt: &BTreeMap<String, (PathBuf, Annotations)>) -> Frames {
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

pub fn run(args: Args) -> Result<ExitCode> {
    signing::check_out_dir(&args.out)?;
    let key = args.sign.key()?;
    let (a, b) = (read_side("A", &args.a)?, read_side("B", &args.b)?);
    let gt = read_truth(&args.gt)?;
    check_coverage(&a, &b, &gt)?;
    let frames = common_frames(&a, &b, &gt);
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
        resamples: args.resamples,
        seed: args.seed,
        categories: cat_of.iter().map(|(n, i)| (*i, n.clone())).collect(),
    };
    let deltas = metrics::compare::compare(&scores(&a), &scores(&b), &params)?;
    let regressions = regressions(&a, &b, &gt, &frames);
    let meta = CompareMeta {
        resamples: args.resamples,
        seed: args.seed,
        a_model_version: a.model_version.clone(),
        b_model_version: b.model_version.clone(),
    };
    let n_frames: usize = frames.iter().map(Vec::len).sum();
    let summary = serde_json::json!({
        "a": {"model_version": a.model_version, "runs": a.runs.values().map(|(p, r)| serde_json::json!({"path": p, "run_id": r.run_id})).collect::<Vec<_>>()},
        "b": {"model_version": b.model_version, "runs": b.runs.values().map(|(p, r)| serde_json::json!({"path": p, "run_id": r.run_id})).collect::<Vec<_>>()},
        "sessions": a.runs.len(), "frames": n_frames, "resamples": args.resamples, "seed": args.seed,
        "metrics": deltas,
        "regressions": counts(&regressions),
    });
    let out = args.out.clone();
    signing::write_dir(&out, "compare", key.as_ref(), inputs(&a, &b, &gt)?, |dir| {
        report::write_compare(&dir.join(report::COMPARE_FILE), &meta, &deltas)?;
        report::write_regressions(&dir.join(report::REGRESSIONS_FILE), &regressions)?;
        let text = serde_json::to_string_pretty(&summary)?;
        std::fs::write(dir.join("compare.json"), text + "\n")
            .with_context(|| format!("writing into {}", dir.display()))?;
        Ok(())
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&a, &b, &deltas, &regressions, n_frames);
    }
    println!("{}", out.display());
    Ok(ExitCode::SUCCESS)
}

fn inputs(
    a: &Side,
    b: &Side,
    gt: &BTreeMap<String, (PathBuf, Annotations)>,
) -> Result<Vec<audit::InputEntry>> {
    let mut v = Vec::new();
    for side in [a, b] {
        for (p, r) in side.runs.values() {
            let note = format!("side {}: {}", side.name, super::verify::run_note(r));
            v.push(audit::InputEntry::of("run", p, &note)?);
        }
    }
    for (s, (p, _)) in gt {
        v.push(audit::InputEntry::of(
            "gt",
            p,
            &format!("annotations of session {s}"),
        )?);
    }
    Ok(v)
}

fn counts(rows: &[RegressionRow]) -> BTreeMap<String, usize> {
    let mut c = BTreeMap::new();
    for r in rows {
        *c.entry(r.kind.clone()).or_insert(0) += 1;
    }
    c
}

fn fmt(v: Option<f64>) -> String {
    v.map_or("—".into(), |x| format!("{x:.4}"))
}

fn print_summary(a: &Side, b: &Side, deltas: &[MetricDelta], regs: &[RegressionRow], n: usize) {
    println!(
        "A = {} vs B = {} over {} sessions, {n} frames (delta = B - A, paired bootstrap 95% CI)",
        a.model_version,
        b.model_version,
        a.runs.len()
    );
    for m in deltas {
        let ci = match (m.ci_low, m.ci_high) {
            (Some(l), Some(h)) => format!("[{l:+.4}, {h:+.4}]"),
            _ => "—".into(),
        };
        println!(
            "  {:<28} A {:>8}  B {:>8}  delta {:>9}  {ci:<22} {}",
            format!("{}/{}", m.family, m.metric),
            fmt(m.a),
            fmt(m.b),
            m.delta.map_or("—".into(), |d| format!("{d:+.4}")),
            match (m.significant, m.better.as_str()) {
                (true, "a") => format!("A better ({}), significant", a.model_version),
                (true, _) => format!("B better ({}), significant", b.model_version),
                _ if m.a.is_none() => "not measured".into(),
                _ => "no significant difference".into(),
            }
        );
    }
    let better = |who: &str| -> Vec<String> {
        deltas
            .iter()
            .filter(|m| m.better == who)
            .map(|m| m.metric.clone())
            .collect()
    };
    let (ba, bb) = (better("a"), better("b"));
    println!(
        "B ({}) is significantly better on: {}; A ({}) on: {}",
        b.model_version,
        if bb.is_empty() {
            "nothing".into()
        } else {
            bb.join(", ")
        },
        a.model_version,
        if ba.is_empty() {
            "nothing".into()
        } else {
            ba.join(", ")
        }
    );
    let c = counts(regs);
    println!(
        "per-frame differences: {}",
        if c.is_empty() {
            "none".to_string()
        } else {
            c.iter()
                .map(|(k, v)| format!("{v} {k}"))
                .collect::<Vec<_>>()
                .join(", ")
        }
    );
}

/// The truth objects a frame's detections found, and the detections that found none.
fn matches(gt: &FrameAnnotations, run: &FrameAnnotations) -> (BTreeSet<usize>, Vec<usize>) {
    let m = greedy_matches(gt, run, |_| true);
    let found = m.iter().flatten().copied().collect();
    let unmatched = (0..m.len()).filter(|&i| m[i].is_none()).collect();
    (found, unmatched)
}

/// Frame by frame, where B differs from A.
fn regressions(
    a: &Side,
    b: &Side,
    gt: &BTreeMap<String, (PathBuf, Annotations)>,
    frames: &Frames,
) -> Vec<RegressionRow> {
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
            object_changes(&base, g, fa, fb, &mut rows);
            verdict_changes(&base, g, fa, fb, &mut rows);
        }
    }
    rows
}

fn object_changes(
    base: &RegressionRow,
    g: &FrameAnnotations,
    fa: &FrameAnnotations,
    fb: &FrameAnnotations,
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

fn verdict_changes(
    base: &RegressionRow,
    g: &FrameAnnotations,
    fa: &FrameAnnotations,
    fb: &FrameAnnotations,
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
