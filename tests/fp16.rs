//! A float16 detector end to end: `tests/data/fp16/detector-v1-fp16.onnx` is the shipped
//! detector@v1 converted to float16 by `tests/data/fp16/make_fp16.py` (every tensor, the
//! input and output included). It imports with a card that says so, replays byte-identically
//! at 1 and 2 frame threads, and detects what the float32 model detects on the same frames.

mod common;
use common::*;
use prost::Message;
use std::path::Path;

const CLASSES: &str = "worker\nexcavator\nwheel loader\ntruck\nrobot\nfooting\n";

/// Every detection of a run: (frame time, class, score, box).
fn detections(run: &Path) -> Vec<(u64, String, f64, [f64; 4])> {
    let bytes = std::fs::read(run).expect("run");
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        if !m.channel.topic.ends_with("/objects") {
            continue;
        }
        let f = schemas::proto::FrameObjects::decode(&m.data[..]).expect("objects");
        for o in f.objects {
            let b = o.r#box.expect("box");
            out.push((
                m.log_time,
                o.class_name,
                o.score,
                [b.x, b.y, b.width, b.height],
            ));
        }
    }
    out
}

#[test]
fn an_fp16_export_imports_and_replays_deterministically() {
    let half = root().join("tests/data/fp16/detector-v1-fp16.onnx");
    assert!(half.is_file(), "{} is missing", half.display());
    let tmp = tempfile::tempdir().expect("tmp");
    let t = tmp.path();
    let reg = t.join("reg");
    copy_tree(&root().join("models/detector"), &reg.join("detector"));
    let classes = t.join("classes.txt");
    std::fs::write(&classes, CLASSES).expect("w");
    ok(&[
        "models",
        "import",
        s(&half),
        "--name",
        "detector-fp16",
        "--version",
        "v1",
        "--classes",
        s(&classes),
        "--registry",
        s(&reg),
    ]);
    let shown = ok(&[
        "models",
        "show",
        "detector-fp16@v1",
        "--registry",
        s(&reg),
        "--json",
    ]);
    let card: serde_json::Value = serde_json::from_str(&shown).expect("json");
    assert_eq!(card["precision"], "fp16", "{shown}");
    assert_eq!(card["input"]["dtype"], "float16", "{shown}");
    assert_eq!(card["output"]["dtype"], "float16", "{shown}");
    assert_eq!(card["output"]["layout"], "yolov8", "{shown}");

    let (session, _) = simulate("busy-site", 7, &t.join("sim"));
    let base = std::fs::read_to_string(root().join("examples/pipeline-v1.toml")).expect("v1");
    let p = t.join("fp16.toml");
    std::fs::write(
        &p,
        base.replace("model = \"detector@v1\"", "model = \"detector-fp16@v1\""),
    )
    .expect("w");
    let one = replay_registry(&session, &p, &reg, &t.join("r1"), "1");
    let two = replay_registry(&session, &p, &reg, &t.join("r2"), "2");
    assert_eq!(
        sha256(&one),
        sha256(&two),
        "thread count changes the fp16 run"
    );

    // The same frames through the float32 original: the same objects, to half precision.
    let full = replay_registry(
        &session,
        &root().join("examples/pipeline-v1.toml"),
        &reg,
        &t.join("r32"),
        "2",
    );
    let (h, f) = (detections(&one), detections(&full));
    assert!(f.len() > 100, "the float32 run has {} detections", f.len());
    let close = h
        .iter()
        .filter(|(time, class, score, b)| {
            f.iter().any(|(ft, fc, fs, fb)| {
                ft == time
                    && fc == class
                    && (fs - score).abs() < 0.01
                    && fb.iter().zip(b).all(|(x, y)| (x - y).abs() < 1.0)
            })
        })
        .count();
    println!(
        "fp16: {} detections, {close} within 1 px and 0.01 of the fp32 run's {}",
        h.len(),
        f.len()
    );
    // Scores near the threshold may fall either side of it in half precision.
    assert!(
        close * 100 >= f.len() * 97 && h.len().abs_diff(f.len()) * 100 <= f.len() * 3,
        "fp16: {} detections, {close} within 1 px and 0.01 of the fp32 run's {}",
        h.len(),
        f.len()
    );
}
