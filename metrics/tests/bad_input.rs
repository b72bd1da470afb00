//! Bad input is an error that names the file and the record; never a panic.

mod common;

use common::fixture;
use metrics::detection::dataset;
use metrics::pose::npy;
use metrics::trajectory::{self, csv};
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const GT: &str = r#"{"images":[{"id":1},{"id":2}],"categories":[{"id":1,"name":"worker"}],
 "annotations":[{"id":10,"image_id":1,"category_id":1,"bbox":[0,0,10,10],"area":100,"iscrowd":0}]}"#;

fn dt_error(dt: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let g = dataset::load_gt(&write(dir.path(), "gt.json", GT)).unwrap();
    let p = write(dir.path(), "dt.json", dt);
    dataset::load_dt(&p, &g).unwrap_err().to_string()
}

fn gt_error(gt: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    dataset::load_gt(&write(dir.path(), "gt.json", gt))
        .unwrap_err()
        .to_string()
}

fn assert_has(msg: &str, needles: &[&str]) {
    for n in needles {
        assert!(msg.contains(n), "{msg:?} should mention {n:?}");
    }
}

#[test]
fn detection_records_are_named() {
    let ok = r#"{"image_id":1,"category_id":1,"bbox":[0,0,10,10],"score":0.5}"#;
    let e = dt_error(&format!(
        r#"[{ok},{{"id":903,"image_id":1,"category_id":1,"bbox":[0,0,-3,10],"score":0.5}}]"#
    ));
    assert_has(
        &e,
        &["dt.json: annotation 1 (id 903): bbox width is negative"],
    );
    let e = dt_error(&format!(
        r#"[{ok},{ok},{{"image_id":1,"category_id":1,"bbox":[NaN,0,3,10],"score":0.5}}]"#
    ));
    assert_has(&e, &["dt.json: annotation 2: bbox x is not finite"]);
    let e = dt_error(r#"[{"image_id":1,"category_id":1,"bbox":[0,0,3,Infinity],"score":0.5}]"#);
    assert_has(
        &e,
        &["dt.json: annotation 0: bbox height is not finite (inf)"],
    );
    let e = dt_error(r#"[{"image_id":1,"category_id":1,"bbox":[0,0,3,3],"score":NaN}]"#);
    assert_has(&e, &["annotation 0", "score is not finite"]);
    let e = dt_error(r#"[{"image_id":1,"category_id":7,"bbox":[0,0,3,3],"score":0.1}]"#);
    assert_has(&e, &["dt.json: annotation 0", "unknown category_id 7"]);
    let e = dt_error(r#"[{"image_id":99,"category_id":1,"bbox":[0,0,3,3],"score":0.1}]"#);
    assert_has(&e, &["dt.json: annotation 0", "unknown image_id 99"]);
    let e = dt_error(r#"[{"image_id":1,"category_id":1,"bbox":[0,0,3],"score":0.1}]"#);
    assert_has(&e, &["annotation 0", "bbox has 3 numbers"]);
    let e = dt_error(r#"[{"image_id":1,"category_id":1,"bbox":[0,0,3,3],"score":0.1"#);
    assert_has(&e, &["dt.json", "malformed JSON", "line 1"]);
    let e = dt_error(r#"{"not":"a list"}"#);
    assert_has(&e, &["dt.json", "malformed JSON"]);
}

#[test]
fn ground_truth_records_are_named() {
    let e = gt_error(&GT.replace(r#""bbox":[0,0,10,10]"#, r#""bbox":[0,0,10,-1]"#));
    assert_has(
        &e,
        &["gt.json: annotation 0 (id 10): bbox height is negative"],
    );
    let e = gt_error(&GT.replace(r#""category_id":1,"bbox""#, r#""category_id":5,"bbox""#));
    assert_has(
        &e,
        &["gt.json: annotation 0 (id 10): unknown category_id 5"],
    );
    let e = gt_error(&GT.replace(r#""area":100"#, r#""area":NaN"#));
    assert_has(&e, &["gt.json: annotation 0 (id 10): area is not finite"]);
    let e = gt_error(&GT.replace(r#"{"id":2}"#, r#"{"id":1}"#));
    assert_has(&e, &["gt.json: image 1: duplicate image id 1"]);
    let e = gt_error("{\"images\": [");
    assert_has(&e, &["gt.json", "malformed JSON"]);
    let e = dataset::load_gt(Path::new("/nonexistent/gt.json"))
        .unwrap_err()
        .to_string();
    assert_has(&e, &["/nonexistent/gt.json"]);
}

#[test]
fn trajectory_lines_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let g = write(dir.path(), "gt.csv", "frame,agent,x,y\n1,a,0,0\n2,a,1,1\n");
    let bad = write(
        dir.path(),
        "pred.csv",
        "frame,agent,x,y\n1,a,0,0\n2,a,inf,1\n",
    );
    assert_has(
        &csv::read(&bad).unwrap_err().to_string(),
        &["pred.csv: line 3", "x is not finite"],
    );
    let extra = write(
        dir.path(),
        "extra.csv",
        "frame,agent,x,y\n1,a,0,0\n2,a,1,1\n3,a,1,1\n",
    );
    let e = trajectory::from_rows(
        &csv::read(&g).unwrap(),
        &csv::read(&extra).unwrap(),
        &g,
        &extra,
    )
    .unwrap_err();
    assert_has(
        &e.to_string(),
        &["extra.csv: line 4: agent a frame 3 has no ground truth"],
    );
    let short = write(dir.path(), "short.csv", "frame,agent,x,y\n1,a,0,0\n");
    let e = trajectory::from_rows(
        &csv::read(&g).unwrap(),
        &csv::read(&short).unwrap(),
        &g,
        &short,
    )
    .unwrap_err();
    assert_has(
        &e.to_string(),
        &["short.csv", "agent a", "has no prediction"],
    );
    let nohdr = write(dir.path(), "h.csv", "time,who,x,y\n1,a,0,0\n");
    assert_has(
        &csv::read(&nohdr).unwrap_err().to_string(),
        &["h.csv: line 1", "frame"],
    );
}

#[test]
fn npy_problems_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "x.npy", "definitely not numpy");
    assert_has(&npy::read(&p).unwrap_err().to_string(), &["x.npy", "NUMPY"]);
    let good = std::fs::read(fixture("pose/gt.npy")).unwrap();
    let cut = dir.path().join("cut.npy");
    std::fs::write(&cut, &good[..good.len() - 5]).unwrap();
    assert_has(
        &npy::read(&cut).unwrap_err().to_string(),
        &["cut.npy", "data bytes"],
    );
}
