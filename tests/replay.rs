//! End-to-end tests of `sitecap replay` with the committed reference detector (skipping,
//! with the reason, where models/detector/v1 is absent): run files are reproducible bit for
//! bit, score well against the simulator's truth, and bad pipelines fail cleanly.

mod common;
use common::*;
use std::path::{Path, PathBuf};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

fn model_present() -> bool {
    let card = root().join("models/detector/v1/card.toml");
    if !card.is_file() {
        eprintln!("skipping: {} is absent", card.display());
    }
    card.is_file()
}

#[test]
fn replay_is_reproducible_and_scores_against_the_truth() {
    if !model_present() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let sim = ok(&[
        "simulate",
        "--scenario",
        "busy-site",
        "--seed",
        "205",
        "--out",
        s(&tmp.path().join("sim")),
    ]);
    let lines: Vec<&str> = sim.lines().collect();
    let (session, gt) = (lines[0].to_string(), lines[1].to_string());
    let pipeline = root().join("examples/pipeline-v1.toml");
    let a = ok(&[
        "replay",
        "--session",
        &session,
        "--pipeline",
        s(&pipeline),
        "--out",
        s(&tmp.path().join("a")),
    ]);
    let b = ok(&[
        "replay",
        "--session",
        &session,
        "--pipeline",
        s(&pipeline),
        "--out",
        s(&tmp.path().join("b")),
    ]);
    let (ra, rb) = (
        PathBuf::from(a.lines().last().expect("run")),
        PathBuf::from(b.lines().last().expect("run")),
    );
    assert_eq!(
        ra.file_name(),
        rb.file_name(),
        "the run id names the same run"
    );
    assert_eq!(sha256(&ra), sha256(&rb), "byte-identical run files");
    let r = inspect(&ra);
    assert_eq!(r["layer"], "run");
    assert_eq!(r["session_id"], sha256(Path::new(&session)).as_str());
    for t in ["objects", "rectification", "proximities", "verdicts"] {
        let topic = format!("/run/uav1/{t}");
        let n = r["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .find(|x| x["topic"] == topic.as_str())
            .map(|x| x["message_count"].clone());
        assert_eq!(n, Some(300.into()), "{topic}: one message per frame");
    }
    let m: serde_json::Value =
        serde_json::from_str(&ok(&["metrics", "--run", s(&ra), "--gt", &gt, "--json"]))
            .expect("json");
    let ap50 = m[0]["coco"]["AP50"].as_f64().expect("AP50");
    assert!(
        ap50 > 0.9,
        "the reference detector finds the simulated objects: AP50 {ap50}"
    );
    assert_eq!(m[0]["frames_joined"], 300);
}

#[test]
fn bad_pipelines_fail_cleanly() {
    let tmp = tempfile::tempdir().expect("tmp");
    let sim = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "1",
        "--out",
        s(&tmp.path().join("sim")),
    ]);
    let session = sim.lines().next().expect("session").to_string();
    let out = tmp.path().join("runs");
    let base = std::fs::read_to_string(root().join("examples/pipeline-v1.toml")).expect("pipeline");
    let write = |name: &str, text: String| {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).expect("write");
        p
    };
    let missing = write("missing.toml", base.replace("detector@v1", "detector@v9"));
    fails(
        &[
            "replay",
            "--session",
            &session,
            "--pipeline",
            s(&missing),
            "--out",
            s(&out),
        ],
        &["detector@v9", "available"],
    );
    let unknown = write(
        "unknown.toml",
        base.replace("threads = 1", "threads = 1\nbatch = 4"),
    );
    fails(
        &[
            "replay",
            "--session",
            &session,
            "--pipeline",
            s(&unknown),
            "--out",
            s(&out),
        ],
        &["unknown.toml", "batch"],
    );
    fails(
        &[
            "replay",
            "--session",
            "/no/such.mcap",
            "--pipeline",
            s(&root().join("examples/pipeline-v1.toml")),
            "--out",
            s(&out),
        ],
        &["/no/such.mcap"],
    );
    assert!(
        listing(&out)
            .iter()
            .all(|n| !n.ends_with(".mcap") || n.starts_with('.')),
        "no run file left: {:?}",
        listing(&out)
    );
}
