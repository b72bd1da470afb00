//! The report's input tables as typed rows, one reader per Parquet file of a metrics or
//! compare directory (column names and types as `metrics::report` and `sitecap compare`
//! write them).

use crate::error::ReportError;
use crate::read::Table;
use std::path::Path;

type Result<T> = std::result::Result<T, ReportError>;

pub const SUMMARY_FILE: &str = "detection_summary.parquet";
pub const PAIRS_FILE: &str = "pairs_per_frame.parquet";
pub const PR_FILE: &str = "pr_curves.parquet";
pub const TRAJECTORY_FILE: &str = "trajectory_steps.parquet";
pub const COMPARE_FILE: &str = "compare_summary.parquet";
pub const REGRESSIONS_FILE: &str = "regressions.parquet";

/// One number of `detection_summary.parquet`.
#[derive(Clone, Debug, PartialEq)]
pub struct SummaryRow {
    pub run_id: String,
    pub session_id: String,
    pub model_version: String,
    pub family: String,
    pub metric: String,
    pub category_id: Option<i64>,
    pub category_name: Option<String>,
    pub value: Option<f64>,
}

pub fn read_summary(path: &Path) -> Result<Vec<SummaryRow>> {
    let t = Table::open(path)?;
    let run = t.req_strings("run_id")?;
    let session = t.req_strings("session_id")?;
    let model = t.req_strings("model_version")?;
    let family = t.req_strings("family")?;
    let metric = t.req_strings("metric")?;
    let cat_id = t.ints("category_id")?;
    let cat_name = t.strings("category_name")?;
    let value = t.floats("value")?;
    Ok((0..run.len())
        .map(|i| SummaryRow {
            run_id: run[i].clone(),
            session_id: session[i].clone(),
            model_version: model[i].clone(),
            family: family[i].clone(),
            metric: metric[i].clone(),
            category_id: cat_id[i],
            category_name: cat_name[i].clone(),
            value: value[i],
        })
        .collect())
}

/// One worker–machine pair in one frame of `pairs_per_frame.parquet`.
#[derive(Clone, Debug, PartialEq)]
pub struct PairRow {
    pub camera: String,
    pub timestamp_ns: i64,
    pub worker_track_id: i64,
    pub machine_track_id: i64,
    pub machine_class: String,
    pub gt_distance_m: Option<f64>,
    pub run_distance_m: Option<f64>,
}

pub fn read_pairs(path: &Path) -> Result<Vec<PairRow>> {
    let t = Table::open(path)?;
    let camera = t.req_strings("camera")?;
    let ts = t.req_ints("timestamp_ns")?;
    let worker = t.req_ints("worker_track_id")?;
    let machine = t.req_ints("machine_track_id")?;
    let class = t.req_strings("machine_class")?;
    let gt = t.floats("gt_distance_m")?;
    let run = t.floats("run_distance_m")?;
    Ok((0..camera.len())
        .map(|i| PairRow {
            camera: camera[i].clone(),
            timestamp_ns: ts[i],
            worker_track_id: worker[i],
            machine_track_id: machine[i],
            machine_class: class[i].clone(),
            gt_distance_m: gt[i],
            run_distance_m: run[i],
        })
        .collect())
}

/// One point of a class's precision–recall curve (`pr_curves.parquet`).
#[derive(Clone, Debug, PartialEq)]
pub struct PrPoint {
    pub category_name: String,
    pub recall: f64,
    pub precision: f64,
}

pub fn read_pr(path: &Path) -> Result<Vec<PrPoint>> {
    let t = Table::open(path)?;
    let name = t.req_strings("category_name")?;
    let recall = t.req_floats("recall")?;
    let precision = t.req_floats("precision")?;
    Ok((0..name.len())
        .map(|i| PrPoint {
            category_name: name[i].clone(),
            recall: recall[i],
            precision: precision[i],
        })
        .collect())
}

/// Trajectory prediction error at one horizon (`trajectory_steps.parquet`).
#[derive(Clone, Debug, PartialEq)]
pub struct TrajStep {
    pub horizon_s: f64,
    pub ade_m: f64,
    pub fde_m: Option<f64>,
}

pub fn read_trajectory(path: &Path) -> Result<Vec<TrajStep>> {
    let t = Table::open(path)?;
    let h = t.req_floats("horizon_s")?;
    let ade = t.req_floats("ade_m")?;
    let fde = t.floats("fde_m")?;
    let mut steps: Vec<TrajStep> = (0..h.len())
        .map(|i| TrajStep {
            horizon_s: h[i],
            ade_m: ade[i],
            fde_m: fde[i],
        })
        .collect();
    steps.sort_by(|a, b| a.horizon_s.total_cmp(&b.horizon_s));
    Ok(steps)
}

/// One metric of `compare_summary.parquet`: A against B with a bootstrap interval.
#[derive(Clone, Debug, PartialEq)]
pub struct CompareRow {
    pub family: String,
    pub metric: String,
    pub a_value: Option<f64>,
    pub b_value: Option<f64>,
    pub delta: Option<f64>,
    pub ci_low: Option<f64>,
    pub ci_high: Option<f64>,
    pub significant: Option<bool>,
    pub better: String,
    pub higher_is_better: Option<bool>,
    pub resamples: Option<i64>,
    pub seed: Option<i64>,
    pub a_model_version: String,
    pub b_model_version: String,
}

pub fn read_compare(path: &Path) -> Result<Vec<CompareRow>> {
    let t = Table::open(path)?;
    let family = t.req_strings("family")?;
    let metric = t.req_strings("metric")?;
    let a = t.floats("a_value")?;
    let b = t.floats("b_value")?;
    let delta = t.floats("delta")?;
    let lo = t.floats("ci_low")?;
    let hi = t.floats("ci_high")?;
    let sig = t.bools("significant")?;
    let better = t.strings("better")?;
    let hib = t.bools("higher_is_better")?;
    let resamples = t.ints("resamples")?;
    let seed = t.ints("seed")?;
    let a_model = t.strings("a_model_version")?;
    let b_model = t.strings("b_model_version")?;
    Ok((0..family.len())
        .map(|i| CompareRow {
            family: family[i].clone(),
            metric: metric[i].clone(),
            a_value: a[i],
            b_value: b[i],
            delta: delta[i],
            ci_low: lo[i],
            ci_high: hi[i],
            significant: sig[i],
            better: better[i].clone().unwrap_or_default(),
            higher_is_better: hib[i],
            resamples: resamples[i],
            seed: seed[i],
            a_model_version: a_model[i].clone().unwrap_or_default(),
            b_model_version: b_model[i].clone().unwrap_or_default(),
        })
        .collect())
}

/// One frame-level difference between A and B (`regressions.parquet`).
#[derive(Clone, Debug, PartialEq)]
pub struct Regression {
    pub session_id: String,
    pub camera: String,
    pub timestamp_ns: Option<i64>,
    pub frame_index: Option<i64>,
    pub kind: String,
    pub class_name: Option<String>,
    pub gt_track_id: Option<i64>,
    pub a_level: Option<String>,
    pub b_level: Option<String>,
    pub bbox: [Option<f64>; 4],
    pub score: Option<f64>,
}

pub fn read_regressions(path: &Path) -> Result<Vec<Regression>> {
    let t = Table::open(path)?;
    let session = t.strings("session_id")?;
    let camera = t.strings("camera")?;
    let ts = t.ints("timestamp_ns")?;
    let frame = t.ints("frame_index")?;
    let kind = t.req_strings("kind")?;
    let class = t.strings("class_name")?;
    let gt = t.ints("gt_track_id")?;
    let a_level = t.strings("a_level")?;
    let b_level = t.strings("b_level")?;
    let [x, y, w, h] = ["x", "y", "width", "height"].map(|c| t.floats(c));
    let (x, y, w, h) = (x?, y?, w?, h?);
    let score = t.floats("score")?;
    Ok((0..kind.len())
        .map(|i| Regression {
            session_id: session[i].clone().unwrap_or_default(),
            camera: camera[i].clone().unwrap_or_default(),
            timestamp_ns: ts[i],
            frame_index: frame[i],
            kind: kind[i].clone(),
            class_name: class[i].clone(),
            gt_track_id: gt[i],
            a_level: a_level[i].clone(),
            b_level: b_level[i].clone(),
            bbox: [x[i], y[i], w[i], h[i]],
            score: score[i],
        })
        .collect())
}
