//! Parquet reports (docs/reports.md): one summary table and one per-detection table for a
//! detection evaluation. Every row carries `run_id`, `session_id` and `model_version`
//! (empty strings for a standalone evaluation). Files are written to a temporary file in
//! the target folder and renamed, so a reader never sees half a report.

use crate::detection::coco::{CocoState, Summary, AREA_NAMES, STAT_NAMES};
use crate::detection::voc::VocSummary;
use crate::error::{Error, Result};
use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where a report's numbers come from.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Provenance {
    pub run_id: String,
    pub session_id: String,
    pub model_version: String,
}

pub const SUMMARY_FILE: &str = "detection_summary.parquet";
pub const PAIRS_FILE: &str = "pairs_per_frame.parquet";
pub const DETECTIONS_FILE: &str = "detection_detections.parquet";
pub const CURVES_FILE: &str = "pr_curves.parquet";
/// Points kept per class curve: enough to draw it, small enough for a report.
const CURVE_POINTS: usize = 200;

/// One summary row: a metric, overall (no category) or of one category.
#[derive(Clone, Debug, PartialEq)]
pub struct SummaryRow {
    pub family: String,
    pub metric: String,
    pub category_id: Option<i64>,
    pub category_name: Option<String>,
    pub value: Option<f64>,
}

fn defined(v: f64) -> Option<f64> {
    (v > -1.0).then_some(v)
}

/// Summary rows of a COCO evaluation: the twelve stats, per-class AP, the average IoU.
pub fn coco_rows(s: &Summary) -> Vec<SummaryRow> {
    let row = |metric: &str, cat: Option<(i64, &str)>, value: Option<f64>| SummaryRow {
        family: "coco".to_string(),
        metric: metric.to_string(),
        category_id: cat.map(|c| c.0),
        category_name: cat.map(|c| c.1.to_string()),
        value,
    };
    let mut rows: Vec<SummaryRow> = STAT_NAMES
        .iter()
        .zip(s.stats)
        .map(|(n, v)| row(n, None, defined(v)))
        .collect();
    rows.push(row("avg_iou", None, s.avg_iou));
    for c in &s.per_class {
        rows.push(row("AP", Some((c.category_id, &c.name)), c.ap));
        rows.push(row(
            "AP_first_iou",
            Some((c.category_id, &c.name)),
            c.ap_first_iou,
        ));
    }
    rows
}

/// Summary rows of a VOC evaluation (`family` is `voc11` or `voc-all`).
pub fn voc_rows(family: &str, s: &VocSummary, names: &dyn Fn(i64) -> String) -> Vec<SummaryRow> {
    let mut rows = vec![
        SummaryRow {
            family: family.to_string(),
            metric: "mAP".to_string(),
            category_id: None,
            category_name: None,
            value: s.map,
        },
        SummaryRow {
            family: family.to_string(),
            metric: "avg_iou".to_string(),
            category_id: None,
            category_name: None,
            value: s.avg_iou,
        },
    ];
    for c in &s.classes {
        rows.push(SummaryRow {
            family: family.to_string(),
            metric: "AP".to_string(),
            category_id: Some(c.category_id),
            category_name: Some(names(c.category_id)),
            value: c.ap,
        });
    }
    rows
}

fn provenance_columns(p: &Provenance, n: usize) -> Vec<(&'static str, ArrayRef)> {
    let col = |v: &str| Arc::new(StringArray::from(vec![v; n])) as ArrayRef;
    vec![
        ("run_id", col(&p.run_id)),
        ("session_id", col(&p.session_id)),
        ("model_version", col(&p.model_version)),
    ]
}

fn batch(cols: Vec<(&'static str, ArrayRef, bool)>) -> std::result::Result<RecordBatch, String> {
    let fields: Vec<Field> = cols
        .iter()
        .map(|(n, a, nullable)| Field::new(*n, a.data_type().clone(), *nullable))
        .collect();
    let schema = Arc::new(Schema::new(fields));
    RecordBatch::try_new(schema, cols.into_iter().map(|c| c.1).collect()).map_err(|e| e.to_string())
}

/// Writes `batch` to `path` through a temporary file in the same folder.
fn write(path: &Path, b: &RecordBatch) -> Result<()> {
    let err = |what: String| Error::Report {
        file: path.display().to_string(),
        what,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let tmp = tempfile::NamedTempFile::new_in(dir).map_err(|e| Error::io(dir, e))?;
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .build();
    let file = tmp.reopen().map_err(|e| Error::io(path, e))?;
    let mut w =
        ArrowWriter::try_new(file, b.schema(), Some(props)).map_err(|e| err(e.to_string()))?;
    w.write(b).map_err(|e| err(e.to_string()))?;
    w.close().map_err(|e| err(e.to_string()))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// One column of a table: its name, its values, and whether it may hold nulls.
type Column = (&'static str, ArrayRef, bool);

fn strings<T>(rows: &[T], f: impl Fn(&T) -> Option<String>) -> ArrayRef {
    Arc::new(StringArray::from(rows.iter().map(f).collect::<Vec<_>>()))
}

fn floats<T>(rows: &[T], f: impl Fn(&T) -> Option<f64>) -> ArrayRef {
    Arc::new(Float64Array::from(rows.iter().map(f).collect::<Vec<_>>()))
}

fn ints<T>(rows: &[T], f: impl Fn(&T) -> Option<i64>) -> ArrayRef {
    Arc::new(Int64Array::from(rows.iter().map(f).collect::<Vec<_>>()))
}

fn bools<T>(rows: &[T], f: impl Fn(&T) -> bool) -> ArrayRef {
    Arc::new(BooleanArray::from(rows.iter().map(f).collect::<Vec<_>>()))
}

/// Writes a table of `n` rows to `path`, the run's provenance columns first when given.
fn table(path: &Path, prov: Option<&Provenance>, n: usize, cols: Vec<Column>) -> Result<()> {
    let mut all: Vec<Column> = prov
        .map(|p| provenance_columns(p, n))
        .unwrap_or_default()
        .into_iter()
        .map(|(k, a)| (k, a, false))
        .collect();
    all.extend(cols);
    let b = batch(all).map_err(|what| Error::Report {
        file: path.display().to_string(),
        what,
    })?;
    write(path, &b)
}

/// Writes the summary table.
pub fn write_summary(path: &Path, prov: &Provenance, rows: &[SummaryRow]) -> Result<()> {
    let cols = vec![
        ("family", strings(rows, |r| Some(r.family.clone())), false),
        ("metric", strings(rows, |r| Some(r.metric.clone())), false),
        ("category_id", ints(rows, |r| r.category_id), true),
        (
            "category_name",
            strings(rows, |r| r.category_name.clone()),
            true,
        ),
        ("value", floats(rows, |r| r.value), true),
    ];
    table(path, Some(prov), rows.len(), cols)
}

/// One worker–machine pair in one frame, as the truth and the run see it (either may be
/// missing: the pair was on one side only).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PairRow {
    pub camera: String,
    pub timestamp_ns: i64,
    pub frame_index: i64,
    pub worker_track_id: i64,
    pub machine_track_id: i64,
    pub machine_class: String,
    pub gt_distance_m: Option<f64>,
    pub run_distance_m: Option<f64>,
    pub gt_level: Option<String>,
    pub run_level: Option<String>,
}

/// Writes the per-frame pair table (proximity and verdict of every pair in every frame).
pub fn write_pairs(path: &Path, prov: &Provenance, rows: &[PairRow]) -> Result<()> {
    let cols = vec![
        ("camera", strings(rows, |r| Some(r.camera.clone())), false),
        ("timestamp_ns", ints(rows, |r| Some(r.timestamp_ns)), false),
        ("frame_index", ints(rows, |r| Some(r.frame_index)), false),
        (
            "worker_track_id",
            ints(rows, |r| Some(r.worker_track_id)),
            false,
        ),
        (
            "machine_track_id",
            ints(rows, |r| Some(r.machine_track_id)),
            false,
        ),
        (
            "machine_class",
            strings(rows, |r| Some(r.machine_class.clone())),
            false,
        ),
        ("gt_distance_m", floats(rows, |r| r.gt_distance_m), true),
        ("run_distance_m", floats(rows, |r| r.run_distance_m), true),
        ("gt_level", strings(rows, |r| r.gt_level.clone()), true),
        ("run_level", strings(rows, |r| r.run_level.clone()), true),
    ];
    table(path, Some(prov), rows.len(), cols)
}

/// Writes the per-detection table of a COCO evaluation: every kept detection (the 100
/// best per image and category), its outcome at the first IoU threshold over all areas,
/// and at how many thresholds it is a true positive.
pub fn write_detections(path: &Path, prov: &Provenance, st: &CocoState) -> Result<()> {
    let all = AREA_NAMES.iter().position(|&a| a == "all").unwrap_or(0);
    let t = st.params.iou_thrs.len();
    let mut image = Vec::new();
    let mut cat = Vec::new();
    let mut index = Vec::new();
    let mut rank = Vec::new();
    let mut score = Vec::new();
    let mut bb: [Vec<f64>; 4] = Default::default();
    let mut area = Vec::new();
    let mut tp = Vec::new();
    let mut ignored = Vec::new();
    let mut gt = Vec::new();
    let mut iou = Vec::new();
    let mut n_tp = Vec::new();
    for (&(c, img), e) in &st.evals {
        for (r, d) in e.dets.iter().enumerate() {
            let counted = !d.ignored[all];
            image.push(img);
            cat.push(c);
            index.push(d.det.index as i64);
            rank.push(r as i64);
            score.push(d.det.score);
            (0..4).for_each(|i| bb[i].push(d.det.bbox[i]));
            area.push(d.det.area());
            tp.push(d.matched[all] & counted & 1 != 0);
            ignored.push(d.ignored[all] & 1 != 0);
            gt.push(d.gt_id);
            iou.push(d.gt_id.map(|_| d.iou));
            n_tp.push(
                (0..t)
                    .filter(|&k| (d.matched[all] & counted) >> k & 1 != 0)
                    .count() as i64,
            );
        }
    }
    let n = image.len();
    let f64s = |v: Vec<f64>| Arc::new(Float64Array::from(v)) as ArrayRef;
    let i64s = |v: Vec<i64>| Arc::new(Int64Array::from(v)) as ArrayRef;
    let [x, y, w, h] = bb;
    let cols = vec![
        ("image_id", i64s(image), false),
        ("category_id", i64s(cat), false),
        ("detection_index", i64s(index), false),
        ("rank", i64s(rank), false),
        ("score", f64s(score), false),
        ("x", f64s(x), false),
        ("y", f64s(y), false),
        ("width", f64s(w), false),
        ("height", f64s(h), false),
        ("area", f64s(area), false),
        ("tp", Arc::new(BooleanArray::from(tp)) as ArrayRef, false),
        (
            "ignored",
            Arc::new(BooleanArray::from(ignored)) as ArrayRef,
            false,
        ),
        ("gt_id", Arc::new(Int64Array::from(gt)) as ArrayRef, true),
        ("iou", Arc::new(Float64Array::from(iou)) as ArrayRef, true),
        ("tp_thresholds", i64s(n_tp), false),
    ];
    table(path, Some(prov), n, cols)
}

/// Writes each class's precision–recall curve at IoU 0.5 (VOC matching): `category_id`,
/// `category_name`, `recall`, `precision`, in rank order, thinned evenly to at most 200
/// points a class (the last point always kept).
pub fn write_curves(
    path: &Path,
    prov: &Provenance,
    names: &dyn Fn(i64) -> String,
    curves: &BTreeMap<i64, Vec<(f64, f64)>>,
) -> Result<()> {
    let (mut cat, mut name, mut rec, mut prec) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (&c, points) in curves {
        let step = points.len().div_ceil(CURVE_POINTS).max(1);
        let last = points.len().saturating_sub(1);
        for (i, (r, p)) in points.iter().enumerate() {
            if i % step == 0 || i == last {
                cat.push(c);
                name.push(names(c));
                rec.push(*r);
                prec.push(*p);
            }
        }
    }
    let n = cat.len();
    let cols = vec![
        (
            "category_id",
            Arc::new(Int64Array::from(cat)) as ArrayRef,
            false,
        ),
        (
            "category_name",
            Arc::new(StringArray::from(name)) as ArrayRef,
            false,
        ),
        (
            "recall",
            Arc::new(Float64Array::from(rec)) as ArrayRef,
            false,
        ),
        (
            "precision",
            Arc::new(Float64Array::from(prec)) as ArrayRef,
            false,
        ),
    ];
    table(path, Some(prov), n, cols)
}

pub const TRAJECTORY_FILE: &str = "trajectory_steps.parquet";

/// Prediction errors at one step of the horizon, over every prediction that reached it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajectoryStep {
    pub horizon_s: f64,
    /// Mean displacement over the steps up to this one, metres.
    pub ade_m: f64,
    /// Mean displacement at this step, metres.
    pub fde_m: f64,
    /// Mean absolute error of the predicted worker–machine distances up to this step.
    pub ape_m: Option<f64>,
    /// Mean absolute error of the predicted distance at this step.
    pub fpe_m: Option<f64>,
    pub agents: u64,
    pub pairs: u64,
}

/// Writes the prediction errors per step (the report's error-against-horizon plot).
pub fn write_trajectory_steps(
    path: &Path,
    prov: &Provenance,
    rows: &[TrajectoryStep],
) -> Result<()> {
    let cols = vec![
        ("horizon_s", floats(rows, |r| Some(r.horizon_s)), false),
        ("ade_m", floats(rows, |r| Some(r.ade_m)), false),
        ("fde_m", floats(rows, |r| Some(r.fde_m)), false),
        ("ape_m", floats(rows, |r| r.ape_m), true),
        ("fpe_m", floats(rows, |r| r.fpe_m), true),
        ("agents", ints(rows, |r| Some(r.agents as i64)), false),
        ("pairs", ints(rows, |r| Some(r.pairs as i64)), false),
    ];
    table(path, Some(prov), rows.len(), cols)
}

pub const RELATION_FILE: &str = "relation.parquet";

/// Recall@K of one relation class (or of every class, `relation` None) over a run's frames.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RelationRow {
    pub relation: Option<String>,
    pub k: i64,
    /// Frames with ground truth of the class, the only ones that count.
    pub images: i64,
    pub recall_at_k: Option<f64>,
    pub recall_at_k_no_graph_constraint: Option<f64>,
    pub seed_eq_4_1_at_k: Option<f64>,
}

/// Writes the relation table: the overall row first, then one row per relation class.
pub fn write_relations(path: &Path, prov: &Provenance, rows: &[RelationRow]) -> Result<()> {
    let cols = vec![
        ("relation", strings(rows, |r| r.relation.clone()), true),
        ("k", ints(rows, |r| Some(r.k)), false),
        ("images", ints(rows, |r| Some(r.images)), false),
        ("recall_at_k", floats(rows, |r| r.recall_at_k), true),
        (
            "recall_at_k_no_graph_constraint",
            floats(rows, |r| r.recall_at_k_no_graph_constraint),
            true,
        ),
        (
            "seed_eq_4_1_at_k",
            floats(rows, |r| r.seed_eq_4_1_at_k),
            true,
        ),
    ];
    table(path, Some(prov), rows.len(), cols)
}

pub const COMPARE_FILE: &str = "compare_summary.parquet";
pub const REGRESSIONS_FILE: &str = "regressions.parquet";

/// What a comparison compared, on every row of its summary.
#[derive(Clone, Debug, Default)]
pub struct CompareMeta {
    pub resamples: usize,
    pub seed: u64,
    pub a_model_version: String,
    pub b_model_version: String,
}

/// Writes the comparison's summary: one row per metric with A, B, the delta and its interval.
pub fn write_compare(
    path: &Path,
    meta: &CompareMeta,
    rows: &[crate::compare::MetricDelta],
) -> Result<()> {
    let cols = vec![
        ("family", strings(rows, |r| Some(r.family.clone())), false),
        ("metric", strings(rows, |r| Some(r.metric.clone())), false),
        ("a_value", floats(rows, |r| r.a), true),
        ("b_value", floats(rows, |r| r.b), true),
        ("delta", floats(rows, |r| r.delta), true),
        ("ci_low", floats(rows, |r| r.ci_low), true),
        ("ci_high", floats(rows, |r| r.ci_high), true),
        ("significant", bools(rows, |r| r.significant), false),
        ("better", strings(rows, |r| Some(r.better.clone())), false),
        (
            "higher_is_better",
            bools(rows, |r| r.higher_is_better),
            false,
        ),
        (
            "resamples",
            ints(rows, |_| Some(meta.resamples as i64)),
            false,
        ),
        ("seed", ints(rows, |_| Some(meta.seed as i64)), false),
        (
            "a_model_version",
            strings(rows, |_| Some(meta.a_model_version.clone())),
            false,
        ),
        (
            "b_model_version",
            strings(rows, |_| Some(meta.b_model_version.clone())),
            false,
        ),
    ];
    table(path, None, rows.len(), cols)
}

/// A frame where B differs from A: an object one found and the other missed, a false
/// positive one made and the other not, or a pair's verdict that changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegressionRow {
    pub session_id: String,
    pub camera: String,
    pub timestamp_ns: i64,
    pub frame_index: i64,
    /// "missed_by_b", "found_by_b", "new_false_positive_b", "fixed_false_positive_b" or
    /// "verdict_changed".
    pub kind: String,
    pub class_name: String,
    pub gt_track_id: Option<i64>,
    /// For verdict changes: the pair's machine track (truth's ids) and the three levels.
    pub machine_track_id: Option<i64>,
    pub gt_level: Option<String>,
    pub a_level: Option<String>,
    pub b_level: Option<String>,
    /// The object's box (the truth's, or the false positive's) and the detection's score.
    pub bbox: Option<[f64; 4]>,
    pub score: Option<f64>,
}

/// Writes the per-frame regressions of a comparison.
pub fn write_regressions(path: &Path, rows: &[RegressionRow]) -> Result<()> {
    let side = |k: usize| move |r: &RegressionRow| r.bbox.map(|b| b[k]);
    let cols = vec![
        (
            "session_id",
            strings(rows, |r| Some(r.session_id.clone())),
            false,
        ),
        ("camera", strings(rows, |r| Some(r.camera.clone())), false),
        ("timestamp_ns", ints(rows, |r| Some(r.timestamp_ns)), false),
        ("frame_index", ints(rows, |r| Some(r.frame_index)), false),
        ("kind", strings(rows, |r| Some(r.kind.clone())), false),
        (
            "class_name",
            strings(rows, |r| Some(r.class_name.clone())),
            false,
        ),
        ("gt_track_id", ints(rows, |r| r.gt_track_id), true),
        ("machine_track_id", ints(rows, |r| r.machine_track_id), true),
        ("gt_level", strings(rows, |r| r.gt_level.clone()), true),
        ("a_level", strings(rows, |r| r.a_level.clone()), true),
        ("b_level", strings(rows, |r| r.b_level.clone()), true),
        ("x", floats(rows, side(0)), true),
        ("y", floats(rows, side(1)), true),
        ("width", floats(rows, side(2)), true),
        ("height", floats(rows, side(3)), true),
        ("score", floats(rows, |r| r.score), true),
    ];
    table(path, None, rows.len(), cols)
}

/// Writes both tables of a COCO evaluation into `dir`; returns their paths.
pub fn write_coco(
    dir: &Path,
    prov: &Provenance,
    st: &CocoState,
    s: &Summary,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let sp = dir.join(SUMMARY_FILE);
    write_summary(&sp, prov, &coco_rows(s))?;
    let dp = dir.join(DETECTIONS_FILE);
    write_detections(&dp, prov, st)?;
    Ok(vec![sp, dp])
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::file::reader::{FileReader, SerializedFileReader};

    #[test]
    fn summary_round_trips_through_parquet() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(SUMMARY_FILE);
        let rows = vec![SummaryRow {
            family: "coco".into(),
            metric: "AP".into(),
            category_id: Some(3),
            category_name: Some("worker".into()),
            value: Some(0.5),
        }];
        let prov = Provenance {
            run_id: "r1".into(),
            ..Default::default()
        };
        write_summary(&p, &prov, &rows).unwrap();
        let r = SerializedFileReader::new(std::fs::File::open(&p).unwrap()).unwrap();
        assert_eq!(r.metadata().file_metadata().num_rows(), 1);
        let names: Vec<String> = r
            .metadata()
            .file_metadata()
            .schema_descr()
            .columns()
            .iter()
            .map(|c| c.name().to_string())
            .collect();
        assert_eq!(names[..3], ["run_id", "session_id", "model_version"]);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary file left"
        );
    }
}
