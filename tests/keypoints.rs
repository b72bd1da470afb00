//! End-to-end tests of the keypoint stage (`[keypoints] model`) feeding the COCO-17 lifter
//! (`pose@v2`, `[pose] keypoints = "model"`) on a simulated cobot session with no
//! annotation layer at all, and its bad cases: a card whose keypoint count disagrees with
//! the model, a lifter that takes another keypoint order, NaN keypoints. The keypoint
//! models are the tiny ones of tests/data/models/make.py (one fixed person per frame).

mod common;
use common::*;
use prost::Message;
use schemas::proto;
use std::path::{Path, PathBuf};

/// `examples/pipeline-keypoints.toml` with the keypoint model and lifter replaced.
fn pipeline(dir: &Path, name: &str, keypoints: &str, lifter: &str, source: &str) -> PathBuf {
    let base = std::fs::read_to_string(root().join("examples/pipeline-keypoints.toml"))
        .expect("the example");
    let text = base
        .replace("\"keypoints@v1\"", &format!("\"{keypoints}\""))
        .replace("model = \"pose@v2\"", &format!("model = \"{lifter}\""))
        .replace(
            "keypoints = \"model\"",
            &format!("keypoints = \"{source}\""),
        )
        // The test models' one person covers the whole frame: any overlap matches it.
        .replace("match_iou = 0.3", "match_iou = 0.0");
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write pipeline");
    p
}

/// The decoded messages of a run's topics ending in `suffix`.
fn topic<M: Message + Default>(run: &Path, suffix: &str) -> Vec<M> {
    let bytes = std::fs::read(run).expect("run");
    mcap::MessageStream::new(&bytes)
        .expect("mcap")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic.ends_with(suffix))
        .map(|m| M::decode(&*m.data).expect("decodes"))
        .collect()
}

fn verdict_reasons(run: &Path) -> Vec<(u32, i32, String)> {
    topic::<proto::FrameVerdicts>(run, "/verdicts")
        .into_iter()
        .flat_map(|f| f.verdicts)
        .map(|v| (v.phase, v.level, v.reason))
        .collect()
}

#[test]
fn a_keypoint_model_feeds_phase_three_with_no_annotation_layer() {
    require_models(&[
        "detector/v3",
        "keypoints/v1",
        "pose/v2",
        "relation/v2",
        "trajectory/v1",
    ]);
    let tmp = tempfile::tempdir().expect("tmp");
    let reg = test_registry(tmp.path());
    let (session, gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let p = pipeline(
        tmp.path(),
        "k.toml",
        "keypoints@constant",
        "pose@v2",
        "model",
    );
    let a = replay_registry(&session, &p, &reg, &tmp.path().join("a"), "2");
    let b = replay_registry(&session, &p, &reg, &tmp.path().join("b"), "1");
    assert_eq!(sha256(&a), sha256(&b), "byte-identical at any thread count");
    let frames: Vec<proto::FrameKeypoints> = topic(&a, "/keypoints");
    assert_eq!(frames.len(), 300, "one record per frame");
    assert_eq!(frames[0].model, "keypoints@constant");
    assert_eq!(frames[0].order, "coco17");
    let workers: Vec<&proto::WorkerKeypoints> = frames.iter().flat_map(|f| &f.workers).collect();
    let usable: Vec<_> = workers.iter().filter(|w| w.reason.is_empty()).collect();
    assert!(!usable.is_empty(), "some worker has the model's person");
    assert!(usable
        .iter()
        .all(|w| w.keypoints.len() == 17 && w.visible == 17 && w.r#box.is_some()));
    // The one person goes to one worker a frame; the others say why they have none.
    assert!(workers.iter().any(|w| w
        .reason
        .starts_with("no person of the keypoint model overlaps")));
    let poses: Vec<proto::FramePoses> = topic(&a, "/poses");
    assert!(poses.iter().any(|f| f
        .poses
        .iter()
        .any(|p| p.joints_3d.len() == 17 && p.keypoints_2d.is_empty())));
    let phase3: Vec<_> = verdict_reasons(&a)
        .into_iter()
        .filter(|(phase, _, r)| *phase == 3 && r.contains("a strike on the"))
        .collect();
    assert!(
        !phase3.is_empty(),
        "phase-3 verdicts decided with a body region"
    );
    scored_in_metrics_and_report(&session, &reg, &gt, tmp.path());
}

/// The shipped pipeline as it is (detector@v3, keypoints@v1, pose@v2) on DETECTED tracks, no
/// `--tracks-from`: detector@v3 also trained on close views, so the cobot's tracked workers
/// match the keypoint model's people, which are then scored (2D PCK and pixel error per limb
/// keypoint, the 3D error of the poses lifted from them) in `metrics --json`, its Parquet
/// summary and the report, and phase 3 decides on them.
fn scored_in_metrics_and_report(session: &Path, reg: &Path, gt: &Path, dir: &Path) {
    let out = dir.join("detected");
    let p = root().join("examples/pipeline-keypoints.toml");
    let extra = ["--models", s(reg)];
    let replayed = ok(&replay_args(s(session), s(&p), s(&out), &extra));
    let run = PathBuf::from(replayed.lines().last().expect("run path").trim());
    let frames: Vec<proto::FrameKeypoints> = topic(&run, "/keypoints");
    assert_eq!(frames[0].model, "keypoints@v1");
    let no_person = "no person of the keypoint model overlaps";
    let phase3: Vec<_> = verdict_reasons(&run)
        .into_iter()
        .filter(|(phase, _, _)| *phase == 3)
        .collect();
    assert!(
        phase3.iter().any(|(_, _, r)| !r.contains(no_person)),
        "phase-3 verdicts decided on the matched workers' keypoints: {:?}",
        &phase3[..phase3.len().min(5)]
    );
    let m = dir.join("metrics");
    let out = metrics_into(&run, gt, &m, &["--json"]);
    let json: serde_json::Value = serde_json::from_str(&out).expect("metrics --json");
    let k = &json[0]["keypoints"];
    assert!(k["people"].as_u64().expect("people") > 0, "{k}");
    assert_eq!(
        k["per_keypoint"].as_object().expect("per keypoint").len(),
        12
    );
    assert!(
        k["pixel_error_px"].as_f64().expect("pixel error") > 0.0,
        "{k}"
    );
    let pck = k["PCK"].as_f64().expect("PCK");
    assert!((0.0..=1.0).contains(&pck), "{k}");
    assert!(
        json[0]["pose"]["MPJPE_mm"].as_f64().is_some(),
        "3D error of the poses lifted from the model's keypoints: {}",
        json[0]["pose"]
    );
    let html = dir.join("report").join("report.html");
    ok(&["report", "--metrics", s(&m), "--out", s(&html)]);
    let page = std::fs::read_to_string(&html).expect("report");
    let pose = &page[page.find("<section id=\"pose\">").expect("pose section")..];
    assert!(
        pose.contains("PCK (%)") && pose.contains("left_wrist"),
        "{pose}"
    );
    assert!(pose.contains("MPJPE (mm)"), "{pose}");
}

#[test]
fn workers_without_visible_keypoints_stay_cautious_with_the_reason() {
    require_models(&["detector/v3", "pose/v2", "relation/v2", "trajectory/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let reg = test_registry(tmp.path());
    let (session, _gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let p = pipeline(tmp.path(), "h.toml", "keypoints@hidden", "pose@v2", "model");
    let run = replay_registry(&session, &p, &reg, &tmp.path().join("runs"), "2");
    let frames: Vec<proto::FrameKeypoints> = topic(&run, "/keypoints");
    let why = "only 0 of 17 keypoints visible";
    assert!(frames
        .iter()
        .flat_map(|f| &f.workers)
        .any(|w| w.reason.starts_with(why) && w.keypoints.len() == 17));
    let verdicts = verdict_reasons(&run);
    let unknown: Vec<_> = verdicts
        .iter()
        .filter(|(_, _, r)| r.contains(&format!("no usable 2D keypoints: {why}")))
        .collect();
    assert!(!unknown.is_empty(), "the reason reaches the force check");
    assert!(unknown
        .iter()
        .all(|(_, level, _)| *level == proto::HazardLevel::Cautious as i32));
    assert!(verdicts
        .iter()
        .all(|(_, _, r)| !r.contains("a strike on the")));
}

#[test]
fn bad_keypoint_models_and_orders_are_refused() {
    require_models(&["detector/v3", "pose/v1", "pose/v2"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let reg = test_registry(tmp.path());
    let (session, gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let out = tmp.path().join("runs");
    let refused = |p: &Path, extra: &[&str], needles: &[&str]| {
        let mut args = replay_args(s(&session), s(p), s(&out), &["--models", s(&reg)]);
        args.extend_from_slice(extra);
        fails(&args, needles);
    };
    // A card whose keypoint count disagrees with the model's output.
    let p = pipeline(
        tmp.path(),
        "c.toml",
        "keypoints@count16",
        "pose@v2",
        "model",
    );
    refused(
        &p,
        &[],
        &[
            "keypoints@count16",
            "[keypoints] count 16",
            "53 rows",
            "[1, 56, 84]",
        ],
    );
    // A lifter that takes another keypoint order than the keypoint model gives.
    let p = pipeline(
        tmp.path(),
        "o.toml",
        "keypoints@constant",
        "pose@v1",
        "model",
    );
    refused(
        &p,
        &[],
        &[
            "pose@v1 expects h36m17",
            "keypoint model keypoints@constant, which gives coco17",
        ],
    );
    let p = pipeline(
        tmp.path(),
        "a.toml",
        "keypoints@constant",
        "pose@v2",
        "annotations",
    );
    refused(
        &p,
        &["--keypoints-from", s(&gt)],
        &["pose@v2 expects coco17", "an annotation layer", "h36m17"],
    );
    // NaN keypoints: an error naming model, stage and frame.
    let p = pipeline(tmp.path(), "n.toml", "keypoints@nan", "pose@v2", "model");
    refused(
        &p,
        &[],
        &["model keypoints@nan, stage keypoints, frame 0", "NaN"],
    );
    // Keypoints from the model and from a layer at once.
    let p = pipeline(
        tmp.path(),
        "k.toml",
        "keypoints@constant",
        "pose@v2",
        "model",
    );
    refused(
        &p,
        &["--keypoints-from", s(&gt)],
        &["takes its keypoints from its keypoint model"],
    );
    assert!(
        listing(&out)
            .iter()
            .all(|n| !n.ends_with(".mcap") || n.starts_with('.')),
        "no run file left"
    );
}
