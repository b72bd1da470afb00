//! `sitecap metrics --run RUN.mcap... --gt GT.mcap...`: metrics of run layers against the
//! annotation layers of the same sessions, joined on (camera, frame timestamp), into
//! Parquet tables per run (detection COCO and VOC 11-point, localization ALE), every row
//! carrying the run id, session id and model versions.

use annotate::Annotations;
use anyhow::{bail, Context, Result};
use metrics::detection::coco::{CocoParams, CocoState, STAT_NAMES};
use metrics::detection::voc::{Interpolation, VocParams, VocState};
use metrics::detection::{DetBox, GtBox};
use metrics::localization::AleState;
use metrics::proximity::ProximityState;
use metrics::report::{self, Provenance, SummaryRow};
use metrics::verdict::{Level, Phase, VerdictState};
use metrics::AreaConvention;
use schemas::proto::DetectedObject;
use serde_json::{json, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Reads one layer, naming the file when it cannot.
fn read(path: &Path) -> Result<Annotations> {
    Annotations::read(path).with_context(|| format!("reading {}", path.display()))
}

pub fn run(
    runs: &[PathBuf],
    gts: &[PathBuf],
    out: Option<&Path>,
    as_json: bool,
    sign: &super::signing::SignArgs,
) -> Result<()> {
    if let Some(dir) = out {
        super::signing::check_out_dir(dir)?;
    }
    let key = sign.key()?;
    let gt_layers: Vec<(PathBuf, Annotations)> = gts
        .iter()
        .map(|p| Ok((p.clone(), read(p)?)))
        .collect::<Result<_>>()?;
    let mut results = Vec::new();
    let mut tables = Vec::new();
    let mut inputs = Vec::new();
    for run_path in runs {
        let run = read(run_path)?;
        if run.session_id.is_empty() {
            bail!(
                "{} is not a run layer of a session (its `sitecap` metadata names no session_id)",
                run_path.display()
            );
        }
        let Some((gt_path, gt)) = gt_layers
            .iter()
            .find(|(_, g)| g.session_id == run.session_id)
        else {
            let have: Vec<String> = gt_layers
                .iter()
                .map(|(p, g)| {
                    format!(
                        "{} (session {})",
                        p.display(),
                        if g.session_id.is_empty() {
                            "none"
                        } else {
                            &g.session_id
                        }
                    )
                })
                .collect();
            bail!("run {} is of session {}, but no --gt annotation layer is: {}; give the annotations of that session", run_path.display(), run.session_id, have.join(", "));
        };
        let run_id = if run.run_id.is_empty() {
            run_path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        } else {
            run.run_id.clone()
        };
        let prov = Provenance {
            run_id,
            session_id: run.session_id.clone(),
            model_version: run.model_version.clone(),
        };
        let mut r = evaluate(&run, gt)?;
        r.prediction = super::prediction::evaluate(&run, gt)?;
        if let Some(last) = r.prediction.as_ref().and_then(|s| s.last()) {
            for (metric, value) in [
                ("ADE_m", Some(last.ade_m)),
                ("FDE_m", Some(last.fde_m)),
                ("APE_m", last.ape_m),
                ("FPE_m", last.fpe_m),
            ] {
                r.rows.push(SummaryRow {
                    family: "trajectory".into(),
                    metric: metric.into(),
                    category_id: None,
                    category_name: None,
                    value,
                });
            }
        }
        let pose = super::pose_layers::evaluate(&run, gt)?;
        if let Some(p) = &pose {
            for (metric, value) in [("MPJPE_mm", p.mpjpe.mean), ("P-MPJPE_mm", p.p_mpjpe.mean)] {
                r.rows.push(SummaryRow {
                    family: "pose".into(),
                    metric: metric.into(),
                    category_id: None,
                    category_name: None,
                    value,
                });
            }
        }
        if out.is_some() {
            let note = super::verify::run_note(&run);
            inputs.push(audit::InputEntry::of("run", run_path, &note)?);
            let note = format!("annotations of session {}", prov.session_id);
            inputs.push(audit::InputEntry::of("gt", gt_path, &note)?);
        }
        results.push(json!({
            "run": run_path.display().to_string(), "gt": gt_path.display().to_string(),
            "run_id": prov.run_id, "session_id": prov.session_id, "model_version": prov.model_version,
            "frames_joined": r.joined, "frames_only_in_run": r.only_run, "frames_only_in_gt": r.only_gt,
            "coco": r.coco_json, "voc11_map": r.voc_map, "ale_m": r.ale,
            "proximity": r.proximity, "verdicts": r.verdicts,
            "pairs_joined": r.pairs.joined, "pairs_only_in_run": r.pairs.only_run, "pairs_only_in_gt": r.pairs.only_gt,
            "prediction": prediction_json(r.prediction.as_deref()),
            "pose": pose.as_ref().map(|p| json!({"frames": p.frames, "MPJPE_mm": p.mpjpe.mean,
                "P-MPJPE_mm": p.p_mpjpe.mean,
                "per_action": p.per_action.iter().map(|(a, v)| (a.clone(), json!({"MPJPE_mm": v[0], "P-MPJPE_mm": v[1]}))).collect::<serde_json::Map<_, _>>()})),
        }));
        tables.push((prov, r));
    }
    if let Some(dir) = out {
        super::signing::write_dir(dir, "metrics", key.as_ref(), inputs, |tmp| {
            tables
                .iter()
                .try_for_each(|(prov, r)| write_tables(tmp, prov, r))
        })?;
    }
    if as_json {
        println!("{}", serde_json::to_string_pretty(&Value::Array(results))?);
    } else {
        for r in &results {
            println!(
                "run {} (session {}): {} frames joined, {} only in the run, {} only in the annotations",
                r["run_id"].as_str().unwrap_or(""),
                r["session_id"].as_str().unwrap_or(""),
                r["frames_joined"],
                r["frames_only_in_run"],
                r["frames_only_in_gt"]
            );
            println!(
                "  COCO AP {:.4}  AP50 {:.4}  AP75 {:.4}   VOC 11-point mAP {}   ALE {} m",
                r["coco"]["AP"].as_f64().unwrap_or(-1.0),
                r["coco"]["AP50"].as_f64().unwrap_or(-1.0),
                r["coco"]["AP75"].as_f64().unwrap_or(-1.0),
                r["voc11_map"],
                r["ale_m"]
            );
        }
    }
    Ok(())
}

/// The prediction errors at the full horizon, and per step; null without predictions.
fn prediction_json(steps: Option<&[report::TrajectoryStep]>) -> Value {
    match steps {
        Some(s) if !s.is_empty() => {
            let last = &s[s.len() - 1];
            json!({"horizon_s": last.horizon_s, "ADE_m": last.ade_m, "FDE_m": last.fde_m,
                   "APE_m": last.ape_m, "FPE_m": last.fpe_m, "agents": last.agents,
                   "pairs": last.pairs, "per_step": s})
        }
        _ => Value::Null,
    }
}

/// The Parquet tables of one run, in `dir/<run-id>/`.
fn write_tables(dir: &Path, prov: &Provenance, r: &Evaluated) -> Result<()> {
    let d = dir.join(&prov.run_id);
    std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    let into = || format!("writing into {}", d.display());
    report::write_summary(&d.join(report::SUMMARY_FILE), prov, &r.rows).with_context(into)?;
    report::write_detections(&d.join(report::DETECTIONS_FILE), prov, &r.coco).with_context(into)?;
    report::write_pairs(&d.join(report::PAIRS_FILE), prov, &r.pair_rows).with_context(into)?;
    let name = |c: i64| r.categories.get(&c).cloned().unwrap_or_default();
    report::write_curves(&d.join(report::CURVES_FILE), prov, &name, &r.curves)
        .with_context(into)?;
    if let Some(steps) = r.prediction.as_ref().filter(|s| !s.is_empty()) {
        report::write_trajectory_steps(&d.join(report::TRAJECTORY_FILE), prov, steps)
            .with_context(into)?;
    }
    Ok(())
}

struct Evaluated {
    rows: Vec<SummaryRow>,
    /// Prediction errors per step (runs with a predict stage).
    prediction: Option<Vec<report::TrajectoryStep>>,
    categories: BTreeMap<i64, String>,
    curves: BTreeMap<i64, Vec<(f64, f64)>>,
    coco: CocoState,
    coco_json: Value,
    voc_map: Value,
    ale: Value,
    proximity: Value,
    verdicts: Value,
    pairs: PairCounts,
    pair_rows: Vec<report::PairRow>,
    joined: usize,
    only_run: usize,
    only_gt: usize,
}

pub fn boxed(o: &DetectedObject) -> Option<[f64; 4]> {
    o.r#box.as_ref().map(|b| [b.x, b.y, b.width, b.height])
}

fn evaluate(run: &Annotations, gt: &Annotations) -> Result<Evaluated> {
    // Categories: every class either side names, in name order, ids from 1.
    let cat_of = categories([run, gt].into_iter());
    let categories: BTreeMap<i64, String> =
        cat_of.iter().map(|(n, i)| (*i, n.to_string())).collect();
    let mut coco = CocoState::new(
        CocoParams {
            convention: AreaConvention::Continuous,
            ..Default::default()
        },
        categories.clone(),
    )?;
    let mut voc = VocState::new(VocParams {
        iou: 0.5,
        convention: AreaConvention::Continuous,
    })?;
    for id in categories.keys() {
        voc.declare(*id);
    }
    let mut ale = AleState::default();
    let mut prox = ProximityState::default();
    let mut verdicts = VerdictState::default();
    let mut pairs = PairCounts::default();
    let mut pair_rows = Vec::new();
    let keys: BTreeSet<&(String, u64)> = run.frames.keys().chain(gt.frames.keys()).collect();
    let (mut joined, mut only_run, mut only_gt) = (0, 0, 0);
    for (image, key) in keys.iter().enumerate() {
        let (r, g) = (run.frames.get(*key), gt.frames.get(*key));
        match (r, g) {
            (Some(_), Some(_)) => joined += 1,
            (Some(_), None) => only_run += 1,
            (None, Some(_)) => only_gt += 1,
            (None, None) => {}
        }
        // Frames on one side only are counted above and not scored: a frame the run skipped
        // is not a frame of misses, nor an unannotated frame one of false alarms.
        let (Some(r), Some(g)) = (r, g) else { continue };
        let r = &in_truth_ids(g, r);
        for (name, &cat) in &cat_of {
            let (gts, dets) = class_boxes(g, r, name);
            coco.add_image(image as i64, cat, &gts, dets.clone())?;
            voc.add_image(image as i64, cat, &gts, dets)?;
            localize(&mut ale, name, g, r)?;
        }
        proximities(&mut prox, &mut pairs, g, r)?;
        pair_rows.extend(pair_table(key, g, r));
        judge(&mut verdicts, key.1, g, r)?;
    }
    let s = coco.summarize();
    let v = voc.summarize(Interpolation::ElevenPoint);
    let mut rows = report::coco_rows(&s);
    rows.extend(report::voc_rows("voc11", &v, &|c| {
        categories.get(&c).cloned().unwrap_or_default()
    }));
    if let Some(a) = ale.overall() {
        rows.push(SummaryRow {
            family: "localization".into(),
            metric: "ALE_m".into(),
            category_id: None,
            category_name: None,
            value: Some(a),
        });
    }
    for (class, value) in ale.classes() {
        rows.push(SummaryRow {
            family: "localization".into(),
            metric: "ALE_m".into(),
            category_id: cat_of.get(class).copied(),
            category_name: Some(class.to_string()),
            value,
        });
    }
    let row = |family: &str, metric: &str, class: Option<&str>, value: Option<f64>| SummaryRow {
        family: family.into(),
        metric: metric.into(),
        category_id: None,
        category_name: class.map(str::to_string),
        value,
    };
    let mut prox_json = serde_json::Map::new();
    for (class, stats) in prox
        .groups()
        .map(|(c, s)| (Some(c), s))
        .chain(std::iter::once((None, prox.overall())))
    {
        if let Some(st) = stats {
            rows.push(row("proximity", "MADE_m", class, Some(st.made)));
            rows.push(row("proximity", "MAPE_pct", class, Some(st.mape)));
            rows.push(row("proximity", "accuracy_pct", class, Some(st.accuracy)));
            prox_json.insert(class.unwrap_or("overall").to_string(), json!(st));
        }
    }
    let vs = verdicts.summarize();
    if vs.frames > 0 {
        rows.push(row(
            "verdict",
            "missed_hazard_rate",
            None,
            vs.missed_hazard_rate,
        ));
        rows.push(row(
            "verdict",
            "false_alarm_rate",
            None,
            vs.false_alarm_rate,
        ));
        rows.push(row(
            "verdict",
            "mean_lead_time_s",
            None,
            vs.mean_lead_time_s,
        ));
        let levels = ["safe", "cautious", "hazardous"];
        for (t, truth) in levels.iter().enumerate() {
            for (p, pred) in levels.iter().enumerate() {
                rows.push(row(
                    "verdict",
                    &format!("confusion_{truth}_as_{pred}"),
                    None,
                    Some(vs.confusion[t][p] as f64),
                ));
            }
        }
    }
    let coco_json: serde_json::Map<String, Value> = STAT_NAMES
        .iter()
        .zip(s.stats)
        .map(|(n, v)| (n.to_string(), json!(v)))
        .collect();
    Ok(Evaluated {
        rows,
        prediction: None,
        curves: voc.curves(),
        categories,
        coco,
        coco_json: Value::Object(coco_json),
        voc_map: json!(v.map),
        ale: json!(ale.overall()),
        proximity: Value::Object(prox_json),
        verdicts: if vs.frames > 0 {
            json!(vs)
        } else {
            Value::Null
        },
        pairs,
        pair_rows,
        joined,
        only_run,
        only_gt,
    })
}

/// ALE: each ground truth of `class` with a world position, and the detection of the same
/// class that overlaps it best (IoU >= 0.5, highest score first, each used once).
fn localize(
    ale: &mut AleState,
    class: &str,
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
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

/// A frame's ground truths and detections of one class, as the detection metrics take them.
fn class_boxes(
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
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

/// What `compare` needs of one frame of a run against its truth: the boxes per class,
/// the matched pairs' distances and verdicts (the run already in the truth's track ids).
pub fn frame_scores(
    key: &(String, u64),
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
    cat_of: &BTreeMap<String, i64>,
) -> metrics::compare::FrameScores {
    let run = in_truth_ids(gt, run);
    let boxes = cat_of
        .iter()
        .map(|(name, &cat)| {
            let (g, d) = class_boxes(gt, &run, name);
            (cat, g, d)
        })
        .collect();
    let pair = |w: u32, m: u32| (w, m);
    let est: BTreeMap<(u32, u32), f64> = run
        .proximities
        .iter()
        .map(|p| (pair(p.worker_track_id, p.machine_track_id), p.distance_m))
        .collect();
    let distances = gt
        .proximities
        .iter()
        .filter(|g| g.distance_m > 0.0)
        .filter_map(|g| {
            Some((
                g.distance_m,
                *est.get(&pair(g.worker_track_id, g.machine_track_id))?,
            ))
        })
        .collect();
    let verdicts = matched_verdicts(gt, &run)
        .map(|(g, truth, pred, phase)| {
            (
                format!("{}/{}-{}", key.0, g.worker_track_id, g.machine_track_id),
                key.1 as i64,
                truth,
                pred,
                phase,
            )
        })
        .collect();
    metrics::compare::FrameScores {
        boxes,
        distances,
        verdicts,
    }
}

/// Class name -> category id (from 1, in name order) over every class two layers name.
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

/// Marks a run track id that no ground-truth object of the frame took: it can never equal a
/// truth id, so its pairs count as the run's alone.
const UNMATCHED: u32 = 0x8000_0000;

/// The run's frame with its track ids replaced by the ids of the ground-truth objects they
/// found (same class, IoU >= 0.5, highest score first, each truth taken once), so that pairs
/// and verdicts join on the truth's ids. Runs tracked from the annotations already share them.
pub fn in_truth_ids(
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
) -> annotate::FrameAnnotations {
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
pub fn truth_ids(
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
) -> BTreeMap<u32, u32> {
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
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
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

/// Worker–machine pairs of joined frames: on both sides, or on one only (counted, not scored).
#[derive(Debug, Default, Clone, Copy)]
struct PairCounts {
    joined: u64,
    only_run: u64,
    only_gt: u64,
}

/// MADE / MAPE of the run's worker–machine distances against the truth, pairs matched by
/// their (worker, machine) track ids, the run's already put in the truth's ids.
fn proximities(
    prox: &mut ProximityState,
    counts: &mut PairCounts,
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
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

fn level(v: i32) -> Option<Level> {
    match v {
        1 => Some(Level::Safe),
        2 => Some(Level::Cautious),
        3 => Some(Level::Hazardous),
        _ => None,
    }
}

/// Each true verdict with the run's for the same pair: (truth's, truth, predicted, phase).
fn matched_verdicts<'a>(
    gt: &'a annotate::FrameAnnotations,
    run: &'a annotate::FrameAnnotations,
) -> impl Iterator<Item = (&'a schemas::proto::Verdict, Level, Level, Phase)> + 'a {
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

/// Verdict confusion: each true verdict against the run's for the same pair and frame.
fn judge(
    st: &mut VerdictState,
    ts: u64,
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
) -> Result<()> {
    for (g, truth, pred, phase) in matched_verdicts(gt, run) {
        st.add(
            &format!("{}-{}", g.worker_track_id, g.machine_track_id),
            ts as i64,
            truth,
            pred,
            phase,
        )?;
    }
    Ok(())
}

pub fn level_name(v: i32) -> Option<String> {
    level(v).map(|l| format!("{l:?}").to_lowercase())
}

/// Every pair of a joined frame, with the truth's and the run's distance and level.
fn pair_table(
    key: &(String, u64),
    gt: &annotate::FrameAnnotations,
    run: &annotate::FrameAnnotations,
) -> Vec<report::PairRow> {
    let mut rows: BTreeMap<(u32, u32), report::PairRow> = BTreeMap::new();
    let index = i64::from(gt.frame_index.max(run.frame_index));
    let blank = |w: u32, m: u32, class: &str| report::PairRow {
        camera: key.0.clone(),
        timestamp_ns: key.1 as i64,
        frame_index: index,
        worker_track_id: i64::from(w),
        machine_track_id: i64::from(m),
        machine_class: class.to_string(),
        ..Default::default()
    };
    for p in &gt.proximities {
        rows.entry((p.worker_track_id, p.machine_track_id))
            .or_insert_with(|| blank(p.worker_track_id, p.machine_track_id, &p.machine_class))
            .gt_distance_m = Some(p.distance_m);
    }
    for p in &run.proximities {
        rows.entry((p.worker_track_id, p.machine_track_id))
            .or_insert_with(|| blank(p.worker_track_id, p.machine_track_id, &p.machine_class))
            .run_distance_m = Some(p.distance_m);
    }
    for v in &gt.verdicts {
        rows.entry((v.worker_track_id, v.machine_track_id))
            .or_insert_with(|| blank(v.worker_track_id, v.machine_track_id, &v.machine_class))
            .gt_level = level_name(v.level);
    }
    for v in &run.verdicts {
        rows.entry((v.worker_track_id, v.machine_track_id))
            .or_insert_with(|| blank(v.worker_track_id, v.machine_track_id, &v.machine_class))
            .run_level = level_name(v.level);
    }
    rows.into_values().collect()
}
