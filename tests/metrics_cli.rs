//! End-to-end tests of `sitecap metrics`: coco / traj / pose on the crate's reference
//! fixtures (numbers computed by pycocotools, the Padilla VOC code, Social GAN's and
//! VideoPose3D's definitions), Parquet reports read back with pyarrow, and bad input.

mod common;

use common::{fails, ok, python, run, s, stderr};
use std::path::{Path, PathBuf};

fn fx(rel: &str) -> PathBuf {
    common::root().join("metrics/fixtures").join(rel)
}

fn expected(rel: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(fx(rel)).expect("fixture")).expect("json")
}

fn close(got: &serde_json::Value, want: &serde_json::Value, what: &str) {
    let (g, w) = (got.as_f64().expect(what), want.as_f64().expect(what));
    assert!((g - w).abs() <= 1e-9, "{what}: {g} vs reference {w}");
}

const NAMES: [&str; 12] = [
    "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl",
];

#[test]
fn coco_json_equals_pycocotools() {
    for case in ["adversarial", "random2"] {
        let (gt, dt) = (
            fx(&format!("coco/{case}/gt.json")),
            fx(&format!("coco/{case}/dt.json")),
        );
        let out = ok(&["metrics", "coco", "--gt", s(&gt), "--dt", s(&dt), "--json"]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("json output");
        let want = expected(&format!("coco/{case}/expected.json"));
        for (i, n) in NAMES.iter().enumerate() {
            close(&v[n], &want["stats"][i], &format!("{case} {n}"));
        }
        let single = ok(&[
            "metrics",
            "coco",
            "--gt",
            s(&gt),
            "--dt",
            s(&dt),
            "--iou",
            "0.6",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_str(&single).expect("json output");
        for (i, n) in NAMES.iter().enumerate() {
            close(
                &v[n],
                &want["iou_0.6"]["stats"][i],
                &format!("{case} @0.6 {n}"),
            );
        }
    }
}

#[test]
fn coco_text_prints_the_summary_lines() {
    let (gt, dt) = (fx("coco/random1/gt.json"), fx("coco/random1/dt.json"));
    let out = ok(&["metrics", "coco", "--gt", s(&gt), "--dt", s(&dt)]);
    let want = expected("coco/random1/expected.json")["stats"][0]
        .as_f64()
        .expect("AP");
    let line = format!(
        "Average Precision  (AP) @[ IoU=0.50:0.95 | area=   all | maxDets=100 ] = {want:.3}"
    );
    assert!(out.contains(&line), "{out}");
    assert!(out.contains("average IoU of matched detections"), "{out}");
}

#[test]
fn voc_interpolations_equal_the_classic_definitions() {
    let want = expected("voc/padilla_sample/expected.json");
    let (gt, dt) = (
        fx("voc/padilla_sample/gt.json"),
        fx("voc/padilla_sample/dt.json"),
    );
    for (interp, key) in [("voc11", "map_eleven_point"), ("voc-all", "map_all_point")] {
        let out = ok(&[
            "metrics",
            "coco",
            "--gt",
            s(&gt),
            "--dt",
            s(&dt),
            "--interp",
            interp,
            "--iou",
            "0.3",
            "--plus-one",
            "--json",
        ]);
        let v: serde_json::Value = serde_json::from_str(&out).expect("json output");
        close(&v["mAP"], &want[key], interp);
        assert_eq!(v["per_class"][0]["tp"], want["classes"]["1"]["tp"]);
    }
}

#[test]
fn traj_json_equals_social_gan() {
    let want = expected("traj/expected.json");
    let gt = fx("traj/gt.csv");
    let out = ok(&[
        "metrics",
        "traj",
        "--gt",
        s(&gt),
        "--pred",
        s(&fx("traj/pred_k5.csv")),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    for k in [
        "min_ade_scene",
        "min_fde_scene",
        "min_ade_agent",
        "min_fde_agent",
        "ade",
    ] {
        close(&v[k], &want["k5"][k], k);
    }
    let out = ok(&[
        "metrics",
        "traj",
        "--gt",
        s(&gt),
        "--pred",
        s(&fx("traj/pred_k1.csv")),
        "--pair",
        "s1:s1_0:s1_1",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    close(&v["ade"], &want["k1"]["ade"], "ADE");
    close(&v["fde"], &want["k1"]["fde"], "FDE");
    close(
        &v["pairs"][0]["ape"],
        &want["pair_s1_0_s1_1_k1"]["ape"],
        "APE",
    );
    assert_eq!(v["per_step"].as_array().map(Vec::len), Some(8));
}

#[test]
fn pose_json_equals_videopose3d_in_mm() {
    let want = &expected("pose/expected.json")["f32"];
    let out = ok(&[
        "metrics",
        "pose",
        "--gt",
        s(&fx("pose/gt.npy")),
        "--pred",
        s(&fx("pose/pred_f32.npy")),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let mm = |x: &serde_json::Value| serde_json::json!(x.as_f64().expect("number") * 1000.0);
    for (k, w) in [
        ("mpjpe", "mpjpe"),
        ("p_mpjpe", "p_mpjpe"),
        ("n_mpjpe", "n_mpjpe"),
        ("mpjve", "mean_velocity_error"),
    ] {
        let g = v[k]["mean"].as_f64().expect("mean");
        let r = mm(&want[w]).as_f64().expect("ref");
        assert!((g - r).abs() <= 1e-6, "{k}: {g} mm vs {r} mm");
    }
    assert_eq!(v["mpjpe"]["per_joint"].as_array().map(Vec::len), Some(17));
}

#[test]
fn coco_out_writes_parquet_tables_pyarrow_reads() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (gt, dt) = (
        fx("coco/adversarial/gt.json"),
        fx("coco/adversarial/dt.json"),
    );
    let out_dir = dir.path().join("report");
    ok(&[
        "metrics",
        "coco",
        "--gt",
        s(&gt),
        "--dt",
        s(&dt),
        "--out",
        s(&out_dir),
    ]);
    let mut names: Vec<String> = std::fs::read_dir(&out_dir)
        .expect("report dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["detection_detections.parquet", "detection_summary.parquet"],
        "no temporary files left"
    );
    let Some(py) = python() else { return };
    let ap = expected("coco/adversarial/expected.json")["stats"][0]
        .as_f64()
        .expect("AP");
    // The documented columns (docs/reports.md), their types, and the AP row's value.
    let script = r#"
import sys, pyarrow.parquet as pq
d, ap = sys.argv[1], float(sys.argv[2])
prov = [("run_id", "string"), ("session_id", "string"), ("model_version", "string")]
summary = prov + [("family", "string"), ("metric", "string"), ("category_id", "int64"),
                  ("category_name", "string"), ("value", "double")]
dets = prov + [("image_id", "int64"), ("category_id", "int64"), ("detection_index", "int64"),
               ("rank", "int64"), ("score", "double"), ("x", "double"), ("y", "double"),
               ("width", "double"), ("height", "double"), ("area", "double"), ("tp", "bool"),
               ("ignored", "bool"), ("gt_id", "int64"), ("iou", "double"), ("tp_thresholds", "int64")]
for name, cols in (("detection_summary.parquet", summary), ("detection_detections.parquet", dets)):
    t = pq.read_table(f"{d}/{name}")
    got = [(f.name, str(f.type)) for f in t.schema]
    assert got == cols, (name, got)
    assert t.num_rows > 0
    assert set(t.column("run_id").to_pylist()) == {""}, name
s = pq.read_table(f"{d}/detection_summary.parquet").to_pylist()
row = [r for r in s if r["metric"] == "AP" and r["category_id"] is None][0]
assert abs(row["value"] - ap) < 1e-12, (row, ap)
t = pq.read_table(f"{d}/detection_detections.parquet").to_pylist()
assert all(r["gt_id"] is not None for r in t if r["tp"]), "a true positive names its ground truth"
print("ok", len(t))
"#;
    let o = std::process::Command::new(py)
        .args(["-c", script, s(&out_dir), &ap.to_string()])
        .output()
        .expect("python runs");
    assert!(
        o.status.success(),
        "pyarrow check failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

#[test]
fn bad_input_fails_with_exit_1_naming_file_and_record() {
    let dir = tempfile::tempdir().expect("tempdir");
    let gt = fx("coco/random1/gt.json");
    let img = expected("coco/random1/expected.json");
    drop(img);
    let g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&gt).expect("gt")).expect("json");
    let image = g["images"][0]["id"].as_i64().expect("image id");
    let det = |bbox: &str, score: &str, cat: i64| {
        format!(r#"{{"image_id":{image},"category_id":{cat},"bbox":{bbox},"score":{score}}}"#)
    };
    let good = det("[0,0,5,5]", "0.5", 1);
    let cases = [
        (
            format!(
                r#"[{good},{{"id":903,"image_id":{image},"category_id":1,"bbox":[0,0,-2,5],"score":0.5}}]"#
            ),
            "annotation 1 (id 903): bbox width is negative",
        ),
        (
            format!("[{good},{good},{}]", det("[NaN,0,5,5]", "0.5", 1)),
            "annotation 2: bbox x is not finite",
        ),
        (
            format!("[{}]", det("[0,0,5,Infinity]", "0.5", 1)),
            "annotation 0: bbox height is not finite",
        ),
        (
            format!("[{}]", det("[0,0,5,5]", "0.5", 77)),
            "annotation 0: unknown category_id 77",
        ),
        (format!("[{good}"), "malformed JSON"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let dt = write(dir.path(), &format!("dt{i}.json"), text);
        fails(
            &["metrics", "coco", "--gt", s(&gt), "--dt", s(&dt)],
            &[&format!("dt{i}.json: "), needle],
        );
    }
    let tg = write(dir.path(), "gt.csv", "frame,agent,x,y\n1,a,0,0\n");
    let tp = write(dir.path(), "pred.csv", "frame,agent,x,y\n1,a,nan,0\n");
    fails(
        &["metrics", "traj", "--gt", s(&tg), "--pred", s(&tp)],
        &["pred.csv: line 2", "not finite"],
    );
    let np = write(dir.path(), "p.npy", "junk");
    fails(
        &[
            "metrics",
            "pose",
            "--gt",
            s(&fx("pose/gt.npy")),
            "--pred",
            s(&np),
        ],
        &["p.npy", "NUMPY"],
    );
    let o = run(&[
        "metrics",
        "coco",
        "--gt",
        s(&gt),
        "--dt",
        s(&gt),
        "--interp",
        "bogus",
    ]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "clap rejects an unknown --interp: {}",
        stderr(&o)
    );
}
