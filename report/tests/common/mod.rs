//! Fixture directories for the report's tests: small metrics and compare directories with
//! the tables `sitecap metrics` and `sitecap compare` write, built with arrow.

// Each test binary uses its own part of the fixture.
#![allow(dead_code)]

use arrow::array::{ArrayRef, BooleanArray, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow::datatypes::{Field, Schema};
use parquet::arrow::ArrowWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub type Cols = Vec<(&'static str, ArrayRef)>;

pub fn strs<S: AsRef<str>>(v: &[S]) -> ArrayRef {
    Arc::new(StringArray::from(
        v.iter().map(|s| s.as_ref().to_string()).collect::<Vec<_>>(),
    ))
}

pub fn opt_strs(v: &[Option<&str>]) -> ArrayRef {
    Arc::new(StringArray::from(v.to_vec()))
}

pub fn ints(v: &[i64]) -> ArrayRef {
    Arc::new(Int64Array::from(v.to_vec()))
}

pub fn opt_ints(v: &[Option<i64>]) -> ArrayRef {
    Arc::new(Int64Array::from(v.to_vec()))
}

pub fn floats(v: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

pub fn opt_floats(v: &[Option<f64>]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

pub fn bools(v: &[bool]) -> ArrayRef {
    Arc::new(BooleanArray::from(v.to_vec()))
}

pub fn write_parquet(path: &Path, cols: Cols) {
    let fields: Vec<Field> = cols
        .iter()
        .map(|(n, a)| Field::new(*n, a.data_type().clone(), true))
        .collect();
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), cols.into_iter().map(|c| c.1).collect())
        .expect("fixture batch");
    std::fs::create_dir_all(path.parent().expect("parent")).expect("fixture dir");
    let file = std::fs::File::create(path).expect("fixture file");
    let mut w = ArrowWriter::try_new(file, schema, None).expect("writer");
    w.write(&batch).expect("write");
    w.close().expect("close");
}

/// The per-class names of the fixture; the last checks escaping.
pub const CLASSES: [&str; 3] = ["excavator", "worker", "<script>alert(1)</script>"];

pub struct RunSpec {
    pub dir: &'static str,
    pub run_id: &'static str,
    pub session: &'static str,
    pub model: &'static str,
}

// Named to sort after run B: runs are ordered by model version, not directory name.
pub const RUN_A: RunSpec = RunSpec {
    dir: "z-run-a",
    run_id: "aaaa0000111122223333",
    session: "sess-1",
    model: "det-v1",
};

pub const RUN_B: RunSpec = RunSpec {
    dir: "run-b",
    run_id: "bbbb0000111122223333",
    session: "sess-1",
    model: "det-v2",
};

/// One summary row: (family, metric, category (id, name), value).
pub type Row = (
    &'static str,
    String,
    Option<(i64, &'static str)>,
    Option<f64>,
);

fn row(
    family: &'static str,
    metric: &str,
    cat: Option<(i64, &'static str)>,
    v: Option<f64>,
) -> Row {
    (family, metric.to_string(), cat, v)
}

/// Summary rows: COCO and VOC headline and per-class AP, proximity, and (if `verdicts`)
/// the verdict rates and confusion matrix.
pub fn summary_rows(shift: f64, voc_null_last: bool, verdicts: bool) -> Vec<Row> {
    let mut rows = vec![
        row("coco", "AP", None, Some(0.41 + shift)),
        row("coco", "AP50", None, Some(0.72 + shift)),
        row("coco", "AP75", None, None),
        row("voc11", "mAP", None, Some(0.6 + shift)),
    ];
    for (i, name) in CLASSES.iter().enumerate() {
        let cat = Some((i as i64 + 1, *name));
        rows.push(row("coco", "AP", cat, Some(0.3 + 0.1 * i as f64 + shift)));
        rows.push(row("coco", "AP_first_iou", cat, Some(0.5)));
        let voc = if voc_null_last && i == CLASSES.len() - 1 {
            None
        } else {
            Some(0.5 + 0.1 * i as f64 + shift)
        };
        rows.push(row("voc11", "AP", cat, voc));
    }
    for class in [None, Some("excavator")] {
        for (m, v) in [("MADE_m", 0.31), ("MAPE_pct", 4.2), ("accuracy_pct", 95.8)] {
            rows.push((
                "proximity",
                m.to_string(),
                class.map(|n| (-1, n)),
                Some(v + shift),
            ));
        }
    }
    // ALE for every run; the position error only for run A (run B rectified from a
    // reference object, whose frame is not the truth's).
    for class in [None, Some((2, "worker"))] {
        rows.push(row("localization", "ALE_m", class, Some(0.16 + shift)));
        if verdicts {
            rows.push(row("localization", "position_error_m", class, Some(0.27)));
        }
    }
    if verdicts {
        rows.push(row("verdict", "missed_hazard_rate", None, Some(0.125)));
        rows.push(row("verdict", "false_alarm_rate", None, Some(0.05)));
        rows.push(row("verdict", "mean_lead_time_s", None, Some(1.5)));
        let counts = [[80.0, 5.0, 1.0], [4.0, 20.0, 2.0], [1.0, 2.0, 7.0]];
        let levels = ["safe", "cautious", "hazardous"];
        for (t, truth) in levels.iter().enumerate() {
            for (p, pred) in levels.iter().enumerate() {
                let m = format!("confusion_{truth}_as_{pred}");
                rows.push(row("verdict", &m, None, Some(counts[t][p])));
            }
        }
    }
    rows
}

/// Writes `detection_summary.parquet` of a run. Proximity rows carry a class name but no
/// category id (as `sitecap metrics` writes them): a category id of -1 marks that here.
pub fn write_summary(dir: &Path, run: &RunSpec, rows: &[Row]) {
    let n = rows.len();
    let cat_id: Vec<Option<i64>> = rows
        .iter()
        .map(|r| r.2.map(|c| c.0).filter(|id| *id >= 0))
        .collect();
    let cat_name: Vec<Option<&str>> = rows.iter().map(|r| r.2.map(|c| c.1)).collect();
    write_parquet(
        &dir.join(run.dir).join("detection_summary.parquet"),
        vec![
            ("run_id", strs(&vec![run.run_id; n])),
            ("session_id", strs(&vec![run.session; n])),
            ("model_version", strs(&vec![run.model; n])),
            (
                "family",
                strs(&rows.iter().map(|r| r.0).collect::<Vec<_>>()),
            ),
            (
                "metric",
                strs(&rows.iter().map(|r| r.1.clone()).collect::<Vec<_>>()),
            ),
            ("category_id", opt_ints(&cat_id)),
            ("category_name", opt_strs(&cat_name)),
            (
                "value",
                opt_floats(&rows.iter().map(|r| r.3).collect::<Vec<_>>()),
            ),
        ],
    );
}

/// `pairs_per_frame.parquet` with one pair per entry of `frames` (that many frames each,
/// 10 Hz). The first pair misses a run distance in frame 2, which splits its run line.
pub fn write_pairs(dir: &Path, run: &RunSpec, frames: &[usize]) {
    let mut cols: [Vec<i64>; 4] = Default::default();
    let (mut gt, mut est, mut cam, mut class) = (vec![], vec![], vec![], vec![]);
    for (p, &n) in frames.iter().enumerate() {
        for f in 0..n {
            cols[0].push(1_000_000_000 + f as i64 * 100_000_000);
            cols[1].push(f as i64);
            cols[2].push(10 + p as i64);
            cols[3].push(100 + p as i64);
            let d = 8.0 - 0.3 * f as f64 + p as f64;
            gt.push(Some(d));
            est.push(if p == 0 && f == 2 {
                None
            } else {
                Some(d + 0.2)
            });
            cam.push("cam0");
            class.push("excavator");
        }
    }
    let n = gt.len();
    let levels: Vec<Option<&str>> = gt
        .iter()
        .map(|d| {
            Some(if d.unwrap_or(0.0) < 5.0 {
                "hazardous"
            } else {
                "safe"
            })
        })
        .collect();
    let [ts, frame, worker, machine] = cols;
    write_parquet(
        &dir.join(run.dir).join("pairs_per_frame.parquet"),
        vec![
            ("run_id", strs(&vec![run.run_id; n])),
            ("session_id", strs(&vec![run.session; n])),
            ("model_version", strs(&vec![run.model; n])),
            ("camera", strs(&cam)),
            ("timestamp_ns", ints(&ts)),
            ("frame_index", ints(&frame)),
            ("worker_track_id", ints(&worker)),
            ("machine_track_id", ints(&machine)),
            ("machine_class", strs(&class)),
            ("gt_distance_m", opt_floats(&gt)),
            ("run_distance_m", opt_floats(&est)),
            ("gt_level", opt_strs(&levels)),
            ("run_level", opt_strs(&levels)),
        ],
    );
}

/// `pr_curves.parquet`: five points for every fixture class.
pub fn write_pr(dir: &Path, run: &RunSpec) {
    let (mut id, mut name, mut rec, mut prec) = (vec![], vec![], vec![], vec![]);
    for (i, c) in CLASSES.iter().enumerate() {
        for k in 0..5 {
            id.push(i as i64 + 1);
            name.push(*c);
            rec.push(k as f64 * 0.2);
            prec.push(1.0 - k as f64 * 0.1 * (i + 1) as f64 / 2.0);
        }
    }
    let n = id.len();
    write_parquet(
        &dir.join(run.dir).join("pr_curves.parquet"),
        vec![
            ("run_id", strs(&vec![run.run_id; n])),
            ("session_id", strs(&vec![run.session; n])),
            ("model_version", strs(&vec![run.model; n])),
            ("category_id", ints(&id)),
            ("category_name", strs(&name)),
            ("recall", floats(&rec)),
            ("precision", floats(&prec)),
        ],
    );
}

pub fn write_trajectory(dir: &Path, run: &RunSpec) {
    write_parquet(
        &dir.join(run.dir).join("trajectory_steps.parquet"),
        vec![
            ("horizon_s", floats(&[0.4, 0.8, 1.2, 1.6])),
            ("ade_m", floats(&[0.1, 0.25, 0.4, 0.6])),
            (
                "fde_m",
                opt_floats(&[Some(0.15), Some(0.4), None, Some(1.1)]),
            ),
        ],
    );
}

pub fn write_manifest(dir: &Path, kind: &str) {
    let m = serde_json::json!({
        "format": "sitecap-manifest/1",
        "kind": kind,
        "sitecap_version": "0.1.0",
        "git_commit": "deadbeefcafe",
        "binary_sha256": "ab".repeat(32),
        "command": "sitecap metrics --run a.mcap --gt a.gt.mcap --out m",
        "outputs": [{"path": "run-a/detection_summary.parquet", "sha256": "cd".repeat(32), "bytes": 1234}],
        "inputs": [
            {"role": "session", "path": "sess-1.mcap", "sha256": "01".repeat(32), "bytes": 99},
            {"role": "gt", "path": "sess-1.gt.mcap", "sha256": "02".repeat(32), "bytes": 98, "note": "labels <v2> & more"},
            {"role": "model", "path": "models/det.onnx", "sha256": "03".repeat(32), "bytes": 97},
            {"role": "pipeline", "path": "pipeline.toml", "sha256": "04".repeat(32), "bytes": 96}
        ],
        "public_key": null
    });
    std::fs::create_dir_all(dir).expect("dir");
    std::fs::write(dir.join("manifest.json"), m.to_string()).expect("manifest");
}

/// Compare rows: (family, metric, a, b, delta, lo, hi, significant, better, higher).
pub fn write_compare(dir: &Path) {
    type C = (
        &'static str,
        &'static str,
        f64,
        f64,
        bool,
        &'static str,
        bool,
    );
    let rows: [C; 4] = [
        ("coco", "AP", 0.41, 0.46, true, "b", true),
        ("coco", "AP50", 0.72, 0.71, false, "neither", true),
        ("proximity", "MADE_m", 0.31, 0.45, true, "a", false),
        (
            "verdict",
            "missed_hazard_rate",
            0.125,
            0.1,
            false,
            "neither",
            false,
        ),
    ];
    let n = rows.len();
    let delta: Vec<f64> = rows.iter().map(|r| r.3 - r.2).collect();
    write_parquet(
        &dir.join("compare_summary.parquet"),
        vec![
            (
                "family",
                strs(&rows.iter().map(|r| r.0).collect::<Vec<_>>()),
            ),
            (
                "metric",
                strs(&rows.iter().map(|r| r.1).collect::<Vec<_>>()),
            ),
            (
                "a_value",
                floats(&rows.iter().map(|r| r.2).collect::<Vec<_>>()),
            ),
            (
                "b_value",
                floats(&rows.iter().map(|r| r.3).collect::<Vec<_>>()),
            ),
            ("delta", floats(&delta)),
            (
                "ci_low",
                floats(&delta.iter().map(|d| d - 0.03).collect::<Vec<_>>()),
            ),
            (
                "ci_high",
                floats(&delta.iter().map(|d| d + 0.03).collect::<Vec<_>>()),
            ),
            (
                "significant",
                bools(&rows.iter().map(|r| r.4).collect::<Vec<_>>()),
            ),
            (
                "better",
                strs(&rows.iter().map(|r| r.5).collect::<Vec<_>>()),
            ),
            (
                "higher_is_better",
                bools(&rows.iter().map(|r| r.6).collect::<Vec<_>>()),
            ),
            ("resamples", ints(&vec![1000; n])),
            ("seed", ints(&vec![7; n])),
            ("a_model_version", strs(&vec!["det-v1"; n])),
            ("b_model_version", strs(&vec!["det-v2"; n])),
        ],
    );
}

/// 60 regressions, cycling through the five kinds.
pub fn write_regressions(dir: &Path) {
    let kinds = [
        "missed_by_b",
        "found_by_b",
        "new_false_positive_b",
        "fixed_false_positive_b",
        "verdict_changed",
    ];
    let n = 60;
    let kind: Vec<&str> = (0..n).map(|i| kinds[i % 5]).collect();
    let verdict = |i: usize, s: &'static str| (i % 5 == 4).then_some(s);
    write_parquet(
        &dir.join("regressions.parquet"),
        vec![
            ("session_id", strs(&vec!["sess-1"; n])),
            ("camera", strs(&vec!["cam0"; n])),
            (
                "timestamp_ns",
                ints(&(0..n as i64).map(|i| i * 100_000_000).collect::<Vec<_>>()),
            ),
            ("frame_index", ints(&(0..n as i64).collect::<Vec<_>>())),
            ("kind", strs(&kind)),
            ("class_name", strs(&vec!["worker"; n])),
            (
                "gt_track_id",
                opt_ints(
                    &(0..n as i64)
                        .map(|i| (i % 2 == 0).then_some(i))
                        .collect::<Vec<_>>(),
                ),
            ),
            (
                "a_level",
                opt_strs(&(0..n).map(|i| verdict(i, "safe")).collect::<Vec<_>>()),
            ),
            (
                "b_level",
                opt_strs(&(0..n).map(|i| verdict(i, "hazardous")).collect::<Vec<_>>()),
            ),
            ("x", opt_floats(&vec![Some(10.0); n])),
            ("y", opt_floats(&vec![Some(20.0); n])),
            ("width", opt_floats(&vec![Some(30.5); n])),
            ("height", opt_floats(&vec![Some(40.25); n])),
            (
                "score",
                opt_floats(
                    &(0..n)
                        .map(|i| (i % 3 != 0).then_some(0.9))
                        .collect::<Vec<_>>(),
                ),
            ),
        ],
    );
}

/// The full fixture: a metrics directory with two runs and a manifest, and a compare
/// directory. Run A has everything (pairs: 7 pairs, so the plot keeps 6); run B has no
/// verdict rows, no PR curves and no trajectory steps, and a null-free VOC table.
pub struct Fixture {
    pub root: tempfile::TempDir,
    pub metrics: PathBuf,
    pub compare: PathBuf,
}

pub fn full() -> Fixture {
    let root = tempfile::tempdir().expect("tempdir");
    let metrics = root.path().join("metrics");
    let compare = root.path().join("compare");
    write_summary(&metrics, &RUN_A, &summary_rows(0.0, true, true));
    write_summary(&metrics, &RUN_B, &summary_rows(0.05, false, false));
    write_pairs(&metrics, &RUN_A, &[12, 11, 10, 9, 8, 7, 3]);
    write_pairs(&metrics, &RUN_B, &[5, 4]);
    write_pr(&metrics, &RUN_A);
    write_trajectory(&metrics, &RUN_A);
    write_manifest(&metrics, "metrics");
    write_compare(&compare);
    write_regressions(&compare);
    write_manifest(&compare, "compare");
    Fixture {
        root,
        metrics,
        compare,
    }
}

/// A metrics directory with one run and only its summary: no manifest, no optional tables.
pub fn minimal() -> Fixture {
    let root = tempfile::tempdir().expect("tempdir");
    let metrics = root.path().join("metrics");
    write_summary(&metrics, &RUN_A, &summary_rows(0.0, false, false));
    Fixture {
        compare: root.path().join("no-compare"),
        root,
        metrics,
    }
}

/// The HTML of one `<section id="...">`, up to its end.
pub fn section<'a>(html: &'a str, id: &str) -> &'a str {
    let open = format!("<section id=\"{id}\">");
    let start = html
        .find(&open)
        .unwrap_or_else(|| panic!("no section {id}"));
    let len = html[start..].find("</section>").expect("section end");
    &html[start..start + len]
}

/// The `<svg>` elements of some HTML.
pub fn svgs(html: &str) -> Vec<&str> {
    html.match_indices("<svg")
        .map(|(i, _)| {
            let end = html[i..].find("</svg>").expect("svg end");
            &html[i..i + end]
        })
        .collect()
}
