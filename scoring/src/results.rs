//! Typed results of a scored run: the numbers `sitecap metrics --run --gt` prints (with the
//! same JSON keys, through serde) and the rows of its Parquet tables.

use crate::relation::RelationScores;
use crate::session::SessionState;
use metrics::detection::coco::{CocoState, STAT_NAMES};
use metrics::detection::voc::Interpolation;
use metrics::keypoints::KeypointSummary;
use metrics::pose::PoseSummary;
use metrics::proximity::ProximityStats;
use metrics::report::{self, PairRow, RelationRow, SummaryRow, TrajectoryStep};
use metrics::verdict::VerdictSummary;
use serde::Serialize;
use std::collections::BTreeMap;

/// The prediction errors at the full horizon, and per step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PredictionScores {
    pub horizon_s: f64,
    #[serde(rename = "ADE_m")]
    pub ade_m: f64,
    #[serde(rename = "FDE_m")]
    pub fde_m: f64,
    #[serde(rename = "APE_m")]
    pub ape_m: Option<f64>,
    #[serde(rename = "FPE_m")]
    pub fpe_m: Option<f64>,
    pub agents: u64,
    pub pairs: u64,
    pub per_step: Vec<TrajectoryStep>,
}

/// MPJPE and P-MPJPE of one action.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ActionScores {
    #[serde(rename = "MPJPE_mm")]
    pub mpjpe_mm: Option<f64>,
    #[serde(rename = "P-MPJPE_mm")]
    pub p_mpjpe_mm: Option<f64>,
}

/// The pose errors of a run's 3D poses.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PoseScores {
    pub frames: u64,
    #[serde(rename = "MPJPE_mm")]
    pub mpjpe_mm: Option<f64>,
    #[serde(rename = "P-MPJPE_mm")]
    pub p_mpjpe_mm: Option<f64>,
    pub per_action: BTreeMap<String, ActionScores>,
}

/// PCK and the pixel error of one keypoint.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KeypointScores {
    #[serde(rename = "PCK")]
    pub pck: Option<f64>,
    pub pixel_error_px: Option<f64>,
    pub scored: u64,
}

/// The 2D errors of a run's keypoints (the keypoint stage): PCK at `alpha` torsos and the
/// mean pixel error, over every scored keypoint and per keypoint; people scored and missed.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KeypointsScores {
    pub alpha: f64,
    #[serde(rename = "PCK")]
    pub pck: Option<f64>,
    pub pixel_error_px: Option<f64>,
    pub people: u64,
    pub missed: u64,
    pub per_keypoint: BTreeMap<String, KeypointScores>,
}

/// What the Parquet tables of a run hold beyond the printed numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    pub summary: Vec<SummaryRow>,
    pub coco: CocoState,
    pub categories: BTreeMap<i64, String>,
    pub curves: BTreeMap<i64, Vec<(f64, f64)>>,
    pub pairs: Vec<PairRow>,
    pub trajectory: Option<Vec<TrajectoryStep>>,
    pub relation: Option<Vec<RelationRow>>,
}

/// Every number of one scored run (or of several pooled). Serialized (through
/// `serde_json::to_value`, whose maps sort their keys) it is the run's `--json` record
/// without its `run` and `gt` paths.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunScores {
    pub run_id: String,
    pub session_id: String,
    pub model_version: String,
    pub frames_joined: u64,
    pub frames_only_in_run: u64,
    pub frames_only_in_gt: u64,
    /// The twelve COCO numbers by pycocotools' names (-1 where undefined).
    pub coco: BTreeMap<String, f64>,
    pub voc11_map: Option<f64>,
    /// ALE (seed eq. 2.3): SF times the pixel distance of the true and the estimated box
    /// centre, in metres, over every matched object.
    pub ale_m: Option<f64>,
    /// ALE per class.
    pub ale_per_class_m: BTreeMap<String, f64>,
    /// Matched objects ALE could not scale (no homography on either side for their frame).
    pub ale_unscaled: u64,
    /// The ground-frame distance of the true and the estimated world position; only where
    /// the run's positions are in the truth's frame (not rectified from a reference object).
    pub position_error_m: Option<f64>,
    /// MADE, MAPE and accuracy per machine class, and `overall`.
    pub proximity: BTreeMap<String, ProximityStats>,
    pub verdicts: Option<VerdictSummary>,
    pub pairs_joined: u64,
    pub pairs_only_in_run: u64,
    pub pairs_only_in_gt: u64,
    pub prediction: Option<PredictionScores>,
    pub pose: Option<PoseScores>,
    /// Only for runs with a keypoint stage.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<KeypointsScores>,
    /// Only for runs that relate workers with machines.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relation: Option<RelationScores>,
    #[serde(skip)]
    pub tables: Tables,
}

/// A run's `--json` record: its files and its numbers.
#[derive(Serialize)]
pub struct RunRecord {
    pub run: String,
    pub gt: String,
    #[serde(flatten)]
    pub scores: RunScores,
}

fn row(family: &str, metric: &str, class: Option<&str>, value: Option<f64>) -> SummaryRow {
    SummaryRow {
        family: family.into(),
        metric: metric.into(),
        category_id: None,
        category_name: class.map(str::to_string),
        value,
    }
}

/// The localization rows: ALE (eq. 2.3) and the position error, each overall then per
/// class, a measure only where some object has it (no row for what is undefined).
fn localization_rows(st: &SessionState, cat_of: &BTreeMap<&str, i64>, rows: &mut Vec<SummaryRow>) {
    let loc = &st.localization;
    for (metric, state) in [("ALE_m", &loc.ale), ("position_error_m", &loc.position)] {
        if let Some(a) = state.overall() {
            rows.push(row("localization", metric, None, Some(a)));
        }
        for (class, value) in state.classes() {
            rows.push(SummaryRow {
                category_id: cat_of.get(class).copied(),
                ..row("localization", metric, Some(class), value)
            });
        }
    }
}

fn proximity_rows(
    st: &SessionState,
    rows: &mut Vec<SummaryRow>,
) -> BTreeMap<String, ProximityStats> {
    let mut out = BTreeMap::new();
    let groups = st.proximity.groups().map(|(c, s)| (Some(c), s));
    for (class, stats) in groups.chain(std::iter::once((None, st.proximity.overall()))) {
        if let Some(s) = stats {
            rows.push(row("proximity", "MADE_m", class, Some(s.made)));
            rows.push(row("proximity", "MAPE_pct", class, Some(s.mape)));
            rows.push(row("proximity", "accuracy_pct", class, Some(s.accuracy)));
            out.insert(class.unwrap_or("overall").to_string(), s);
        }
    }
    out
}

fn verdict_rows(vs: &VerdictSummary, rows: &mut Vec<SummaryRow>) {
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
            let metric = format!("confusion_{truth}_as_{pred}");
            rows.push(row(
                "verdict",
                &metric,
                None,
                Some(vs.confusion[t][p] as f64),
            ));
        }
    }
}

fn prediction_scores(
    steps: Option<&[TrajectoryStep]>,
    rows: &mut Vec<SummaryRow>,
) -> Option<PredictionScores> {
    let last = steps?.last()?;
    for (metric, value) in [
        ("ADE_m", Some(last.ade_m)),
        ("FDE_m", Some(last.fde_m)),
        ("APE_m", last.ape_m),
        ("FPE_m", last.fpe_m),
    ] {
        rows.push(row("trajectory", metric, None, value));
    }
    Some(PredictionScores {
        horizon_s: last.horizon_s,
        ade_m: last.ade_m,
        fde_m: last.fde_m,
        ape_m: last.ape_m,
        fpe_m: last.fpe_m,
        agents: last.agents,
        pairs: last.pairs,
        per_step: steps?.to_vec(),
    })
}

fn pose_scores(p: &PoseSummary, rows: &mut Vec<SummaryRow>) -> PoseScores {
    rows.push(row("pose", "MPJPE_mm", None, p.mpjpe.mean));
    rows.push(row("pose", "P-MPJPE_mm", None, p.p_mpjpe.mean));
    let per_action = p
        .per_action
        .iter()
        .map(|(a, v)| {
            (
                a.clone(),
                ActionScores {
                    mpjpe_mm: v[0],
                    p_mpjpe_mm: v[1],
                },
            )
        })
        .collect();
    PoseScores {
        frames: p.frames,
        mpjpe_mm: p.mpjpe.mean,
        p_mpjpe_mm: p.p_mpjpe.mean,
        per_action,
    }
}

/// The keypoint rows: PCK and the pixel error over every keypoint, then per keypoint (its
/// name in the class column), and the people scored and missed.
fn keypoint_scores(k: &KeypointSummary, rows: &mut Vec<SummaryRow>) -> KeypointsScores {
    let pck = format!("PCK@{}_torso", k.alpha);
    rows.push(row("keypoints", &pck, None, k.pck));
    rows.push(row("keypoints", "pixel_error_px", None, k.pixel_error_px));
    rows.push(row("keypoints", "people", None, Some(k.people as f64)));
    rows.push(row("keypoints", "missed", None, Some(k.missed as f64)));
    let mut per_keypoint = BTreeMap::new();
    for (name, p, e, n) in &k.per_keypoint {
        rows.push(row("keypoints", &pck, Some(name.as_str()), *p));
        rows.push(row("keypoints", "pixel_error_px", Some(name.as_str()), *e));
        let scores = KeypointScores {
            pck: *p,
            pixel_error_px: *e,
            scored: *n,
        };
        per_keypoint.insert(name.clone(), scores);
    }
    KeypointsScores {
        alpha: k.alpha,
        pck: k.pck,
        pixel_error_px: k.pixel_error_px,
        people: k.people,
        missed: k.missed,
        per_keypoint,
    }
}

impl SessionState {
    /// Every number and table row of the state: COCO and VOC 11-point detection, ALE and the
    /// position error, proximity, verdicts, then prediction and pose when the run has them, and relations.
    pub fn evaluate(&self) -> RunScores {
        let cat_of: BTreeMap<&str, i64> = self
            .categories
            .iter()
            .map(|(i, n)| (n.as_str(), *i))
            .collect();
        let name = |c: i64| self.categories.get(&c).cloned().unwrap_or_default();
        let s = self.coco.summarize();
        let v = self.voc.summarize(Interpolation::ElevenPoint);
        let mut rows = report::coco_rows(&s);
        rows.extend(report::voc_rows("voc11", &v, &name));
        localization_rows(self, &cat_of, &mut rows);
        let proximity = proximity_rows(self, &mut rows);
        let vs = self.verdicts.summarize();
        let verdicts = (vs.frames > 0).then_some(vs);
        if let Some(vs) = &verdicts {
            verdict_rows(vs, &mut rows);
        }
        let steps = self.prediction.as_ref().map(|p| p.steps());
        let prediction = prediction_scores(steps.as_deref(), &mut rows);
        let pose = self
            .pose
            .as_ref()
            .map(|p| pose_scores(&p.summarize(), &mut rows));
        let keypoints = self
            .keypoints
            .as_ref()
            .map(|k| keypoint_scores(&k.summarize(), &mut rows));
        RunScores {
            run_id: self.run_id.clone(),
            session_id: self.session_id.clone(),
            model_version: self.model_version.clone(),
            frames_joined: self.frames.joined,
            frames_only_in_run: self.frames.only_run,
            frames_only_in_gt: self.frames.only_gt,
            coco: STAT_NAMES
                .iter()
                .zip(s.stats)
                .map(|(n, v)| (n.to_string(), v))
                .collect(),
            voc11_map: v.map,
            ale_m: self.localization.ale.overall(),
            ale_per_class_m: self
                .localization
                .ale
                .classes()
                .filter_map(|(c, v)| Some((c.to_string(), v?)))
                .collect(),
            ale_unscaled: self.localization.unscaled,
            position_error_m: self.localization.position.overall(),
            proximity,
            verdicts,
            pairs_joined: self.pairs.joined,
            pairs_only_in_run: self.pairs.only_run,
            pairs_only_in_gt: self.pairs.only_gt,
            prediction,
            pose,
            keypoints,
            relation: self.relation.as_ref().map(|r| r.summarize()),
            tables: Tables {
                summary: rows,
                coco: self.coco.clone(),
                categories: self.categories.clone(),
                curves: self.voc.curves(),
                pairs: self.pair_rows.clone(),
                trajectory: steps.filter(|s| !s.is_empty()),
                relation: self.relation.as_ref().map(|r| r.rows()),
            },
        }
    }
}

/// A JSON number's text (`null` when absent), as the terminal summary prints it.
fn json_number(v: Option<f64>) -> String {
    serde_json::Value::from(v).to_string()
}

impl RunScores {
    /// The two lines of the terminal summary of the run.
    pub fn headline(&self) -> String {
        let stat = |n: &str| self.coco.get(n).copied().unwrap_or(-1.0);
        format!(
            "run {} (session {}): {} frames joined, {} only in the run, {} only in the annotations\n  COCO AP {:.4}  AP50 {:.4}  AP75 {:.4}   VOC 11-point mAP {}   ALE {} m{}\n",
            self.run_id, self.session_id, self.frames_joined, self.frames_only_in_run, self.frames_only_in_gt,
            stat("AP"), stat("AP50"), stat("AP75"), json_number(self.voc11_map), json_number(self.ale_m),
            self.position_error_m.map(|p| format!("   position error {p} m")).unwrap_or_default()
        )
    }
}
