//! End-to-end tests of `sitecap replay` with the committed reference detector (skipping,
//! with the reason, where models/detector/v1 is absent): run files are reproducible bit for
//! bit, score well against the simulator's truth, and bad pipelines fail cleanly.

mod common;
use common::*;
use std::path::{Path, PathBuf};

#[test]
fn replay_is_reproducible_and_scores_against_the_truth() {
    require_models(&["detector/v1"]);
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
    // Again with one frame thread, and with two while a second session runs beside it.
    let b = with_threads(
        1,
        &[
            "replay",
            "--session",
            &session,
            "--pipeline",
            s(&pipeline),
            "--out",
            s(&tmp.path().join("b")),
        ],
    );
    let lab = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "1",
        "--out",
        s(&tmp.path().join("lab")),
    ]);
    let lab_session = lab.lines().next().expect("session").to_string();
    let c = with_threads(
        2,
        &[
            "replay",
            "--session",
            &lab_session,
            &session,
            "--pipeline",
            s(&pipeline),
            "--out",
            s(&tmp.path().join("c")),
        ],
    );
    let (ra, rb) = (
        PathBuf::from(a.lines().last().expect("run")),
        PathBuf::from(b.lines().last().expect("run")),
    );
    let both: Vec<PathBuf> = c
        .lines()
        .last()
        .expect("runs")
        .split(' ')
        .map(PathBuf::from)
        .collect();
    assert_eq!(both.len(), 2, "one run per session: {c}");
    assert_eq!(
        ra.file_name(),
        rb.file_name(),
        "the run id names the same run"
    );
    assert_eq!(
        sha256(&ra),
        sha256(&rb),
        "byte-identical at 1 and 2 threads"
    );
    assert_eq!(
        sha256(&ra),
        sha256(&both[1]),
        "byte-identical when replayed beside another session"
    );
    assert_ne!(sha256(&both[0]), sha256(&both[1]));
    check_overlays_and_provenance(&ra);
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

/// `sitecap` with RAYON_NUM_THREADS set, insisting it succeeds.
fn with_threads(n: usize, args: &[&str]) -> String {
    let o = sitecap()
        .env("RAYON_NUM_THREADS", n.to_string())
        .args(args)
        .output()
        .expect("sitecap runs");
    assert!(o.status.success(), "sitecap {args:?}: {}", stderr(&o));
    stdout(&o)
}

/// Reads a run back with the PyPI reader (independent of sitecap's code).
fn read_run(run: &Path) -> Option<serde_json::Value> {
    let py = python()?;
    let o = python_script(&py, "read_run.py", &[s(run)]);
    assert!(o.status.success(), "read_run.py: {}", stderr(&o));
    Some(serde_json::from_str(&stdout(&o)).expect("json"))
}

/// The Foxglove overlay and scene are there for every frame and draw what the run found,
/// and the provenance names the binary's commit.
fn check_overlays_and_provenance(run: &Path) {
    let Some(r) = read_run(run) else { return };
    assert_eq!(r["counts"]["/cam/uav1/overlay"], 300);
    assert_eq!(
        r["schemas"]["/cam/uav1/overlay"],
        "foxglove.ImageAnnotations"
    );
    assert_eq!(r["counts"]["/run/uav1/scene"], 300);
    assert_eq!(r["schemas"]["/run/uav1/scene"], "foxglove.SceneUpdate");
    let drawn = r["overlay"]["boxes_and_zones"].as_u64().expect("count");
    let texts = r["overlay"]["texts"].as_u64().expect("count");
    assert!(
        texts >= 300 && drawn > texts,
        "boxes, anchors and zones: {r}"
    );
    assert!(r["scene"]["zone_rings"].as_u64() > Some(0), "zones: {r}");
    assert!(r["scene"]["cylinders"].as_u64() > Some(0), "positions: {r}");
    assert_eq!(r["provenance"]["intra_op_threads"], "1");
    let head = std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .current_dir(root())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| stdout(&o).trim().to_string());
    if let Some(head) = head {
        // The binary was built from this checkout; a test run right after a commit may use a
        // binary built before it, so only the form is certain: a full commit hash.
        let commit = r["provenance"]["git_commit"].as_str().expect("commit");
        assert_eq!(commit.len(), head.len(), "git commit recorded: {commit}");
    }
}

/// A JPEG cut after its frame header: its size reads, but it holds no image.
fn header_only_jpeg(real: &Path) -> Vec<u8> {
    let bytes = std::fs::read(real).expect("read jpeg");
    let sos = bytes
        .windows(2)
        .position(|w| w == [0xFF, 0xDA])
        .expect("a start-of-scan marker");
    let mut cut = bytes[..sos].to_vec();
    cut.extend_from_slice(&[0xFF, 0xD9]);
    cut
}

#[test]
fn fixed_cameras_use_their_calibration_and_undecodable_frames_are_recorded() {
    require_models(&["detector/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = make_frames(&tmp.path().join("frames"), 6, 320, 240, "jpg");
    std::fs::write(&frames[2], header_only_jpeg(&frames[2])).expect("write");
    let site = tmp.path().join("site.toml");
    let text = std::fs::read_to_string(site_file()).expect("site").replace(
        "# homography = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]",
        "homography = [0.05, 0.0, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0]",
    );
    std::fs::write(&site, text).expect("write site");
    let sessions = tmp.path().join("sessions");
    let ing = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--fps",
        "10",
        "--out",
        s(&sessions),
        s(&tmp.path().join("frames")),
    ]);
    let session = ing.lines().last().expect("session").to_string();
    let base = std::fs::read_to_string(root().join("examples/pipeline-v1.toml")).expect("pipeline");
    let pipeline = tmp.path().join("calibrated.toml");
    std::fs::write(
        &pipeline,
        base.replace("source = \"reference\"", "source = \"calibrated\""),
    )
    .expect("write");
    let o = run(&[
        "replay",
        "--session",
        &session,
        "--pipeline",
        s(&pipeline),
        "--out",
        s(&tmp.path().join("runs")),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("1 frames failed to decode"),
        "{}",
        stderr(&o)
    );
    let out = stdout(&o);
    let j: serde_json::Value =
        serde_json::from_str(out.lines().next().expect("json line")).expect("json");
    assert_eq!(
        (j["frames"].as_u64(), j["failed_frames"].as_u64()),
        (Some(6), Some(1))
    );
    assert!(j["stage_seconds"]["detect_s"].as_f64() > Some(0.0));
    let runf = PathBuf::from(out.lines().last().expect("run"));
    let Some(r) = read_run(&runf) else { return };
    assert_eq!(r["rectification"]["CALIBRATED"], 5, "{r}");
    assert_eq!(r["rectification"]["FAILED"], 1, "{r}");
    assert_eq!(r["failures"][0]["frame"], 2, "{r}");
    assert_eq!(r["failures"][0]["stage"], "decode");
    assert_eq!(
        r["counts"]["/cam/cctv1/overlay"], 6,
        "the failed frame is overlaid too"
    );
    assert_eq!(r["counts"]["/run/cctv1/objects"], 6);
}

#[test]
fn predictions_are_recorded_frame_by_frame_and_scored_against_the_truth() {
    require_models(&["detector/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("busy-site", 4, &tmp.path().join("sim"));
    let run = replay_with(&session, "predict", &tmp.path().join("runs"));
    if let Some(r) = read_run(&run) {
        assert_eq!(r["counts"]["/run/uav1/trajectories"], 300);
        let t = &r["trajectories"];
        assert!(
            t["ok"].as_u64() > Some(100),
            "predictions once tracks have history: {t}"
        );
        assert!(
            t["not enough history"].as_u64() > Some(0),
            "young tracks are reported, not predicted: {t}"
        );
    }
    let out = tmp.path().join("metrics");
    let m: serde_json::Value =
        serde_json::from_str(&metrics_into(&run, &gt, &out, &["--json"])).expect("json");
    let p = &m[0]["prediction"];
    assert!(
        (p["horizon_s"].as_f64().expect("horizon") - 5.28).abs() < 1e-9,
        "{p}"
    );
    assert_eq!(p["per_step"].as_array().map(Vec::len), Some(8));
    let (ade, fde) = (
        p["ADE_m"].as_f64().expect("ADE"),
        p["FDE_m"].as_f64().expect("FDE"),
    );
    assert!(ade > 0.0 && ade < fde && fde < 20.0, "{p}");
    assert!(p["APE_m"].as_f64().is_some_and(|v| v >= 0.0), "{p}");
    let run_dir = std::fs::read_dir(&out)
        .expect("metrics dir")
        .filter_map(|e| e.ok())
        .find(|e| e.path().is_dir())
        .expect("a run's tables");
    assert!(run_dir.path().join("trajectory_steps.parquet").is_file());
}

#[test]
fn the_relation_stage_tells_co_working_from_hazard() {
    require_models(&["detector/v1", "detector/v2", "relation/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("busy-site", 6, &tmp.path().join("sim"));
    let phase1 = replay_with(&session, "v2", &tmp.path().join("a"));
    let roadmap = replay_with(&session, "roadmap", &tmp.path().join("b"));
    let verdicts = |run: &Path| -> serde_json::Value {
        let m: serde_json::Value =
            serde_json::from_str(&ok(&["metrics", "--run", s(run), "--gt", s(&gt), "--json"]))
                .expect("json");
        m[0]["verdicts"].clone()
    };
    let (v1, v2) = (verdicts(&phase1), verdicts(&roadmap));
    let missed = |v: &serde_json::Value| v["missed_hazard_rate"].as_f64().expect("rate");
    assert_eq!(
        missed(&v1),
        1.0,
        "proximity alone never says hazardous: {v1}"
    );
    assert!(
        missed(&v2) < 0.8,
        "the relation stage finds hazards proximity alone misses: {v2}"
    );
    assert!(v2["per_phase"]["relation"][2][2].as_u64() > Some(0), "{v2}");
    let r = inspect(&roadmap);
    let topics: Vec<&str> = r["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .filter_map(|t| t["topic"].as_str())
        .collect();
    assert!(topics.contains(&"/run/uav1/relations"), "{topics:?}");
    // A relation model whose card breaks the stage's contract is refused, naming both.
    let registry = tmp.path().join("registry");
    for (from, to) in [
        ("detector/v2", "detector/v2"),
        ("relation/v1", "relation/v1"),
    ] {
        let dir = registry.join(to);
        std::fs::create_dir_all(&dir).expect("mkdir");
        for f in ["model.onnx", "card.toml"] {
            std::fs::copy(root().join("models").join(from).join(f), dir.join(f)).expect("copy");
        }
    }
    let card = registry.join("relation/v1/card.toml");
    let text = std::fs::read_to_string(&card).expect("card");
    std::fs::write(&card, text.replace("shape = [-1, 20]", "shape = [-1, 21]")).expect("write");
    fails(
        &[
            "replay",
            "--session",
            s(&session),
            "--pipeline",
            s(&root().join("examples/pipeline-roadmap.toml")),
            "--out",
            s(&tmp.path().join("c")),
            "--models",
            s(&registry),
        ],
        &["relation@v1", "card.toml", "[-1, 21]"],
    );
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
        base.replace("threads = 1", "threads = 1\nspeed = 4"),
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
        &["unknown.toml", "speed"],
    );
    // A stage without its model is refused by name.
    let stage = write("stage.toml", format!("{base}\n[pose]\nenabled = true\n"));
    fails(
        &[
            "replay",
            "--session",
            &session,
            "--pipeline",
            s(&stage),
            "--out",
            s(&out),
        ],
        &["stage.toml", "pose"],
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
    let bad_predict = write(
        "predict.toml",
        format!("{base}\n[predict]\nenabled = true\nmethod = \"lstm\"\n"),
    );
    fails(
        &[
            "replay",
            "--session",
            &session,
            "--pipeline",
            s(&bad_predict),
            "--out",
            s(&out),
        ],
        &["predict.toml", "[predict] method \"lstm\" is not available"],
    );
    assert!(
        listing(&out)
            .iter()
            .all(|n| !n.ends_with(".mcap") || n.starts_with('.')),
        "no run file left: {:?}",
        listing(&out)
    );
}

/// The messages of a file other than the run's provenance: (topic, time, bytes), in order.
fn frame_messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
    use schemas::reader::{scan_topics, Flow, Item};
    let mut out = Vec::new();
    let file = std::fs::File::open(path).expect("open");
    scan_topics(file, |_, item| {
        if let Item::Message {
            topic,
            header,
            data,
        } = item
        {
            if topic != schemas::topics::RUN_INFO {
                out.push((topic.to_string(), header.log_time, data.to_vec()));
            }
        }
        Ok::<_, ()>(Flow::Continue)
    })
    .expect("scan")
    .expect("a whole file");
    out
}

/// Every frame of `session` pushed into the I/O-free engine one at a time, as a live
/// monitor would: the records it gives back, encoded.
fn engine_records(session: &Path, pipeline: &str) -> Vec<(String, u64, Vec<u8>)> {
    use prost::Message;
    use replay::models::{LocatedModels, Models};
    use replay::{Engine, FrameInput, Image, Site};
    use schemas::reader::{scan_topics, Flow, Item};
    let p = replay::pipeline::LoadedPipeline::load(
        &root().join(format!("examples/pipeline-{pipeline}.toml")),
    )
    .expect("pipeline");
    let registry = replay::registry::Registry::new(root().join("models"));
    let located = LocatedModels::locate(&p, &registry).expect("models");
    let models = Models::load(&p, &located, true).expect("loaded");
    let mut engine = Engine::new(&p, models, Default::default());
    let mut out = Vec::new();
    let file = std::fs::File::open(session).expect("open");
    scan_topics(file, |_, item| {
        let Item::Message {
            topic,
            header,
            data,
        } = item
        else {
            return Ok::<_, ()>(Flow::Continue);
        };
        if topic == schemas::topics::SESSION_INFO {
            let info = schemas::proto::SessionInfo::decode(data).expect("session info");
            engine.set_site(Site::from_info(&info));
        } else if let (Some(cam), true) =
            (schemas::topics::camera_of(topic), topic.ends_with("/image"))
        {
            let frame = FrameInput::new(cam, header.log_time, Image::Encoded(data.to_vec()));
            let records = replay::record::records(&engine.push_frame(frame).expect("frame"));
            for r in records {
                out.push((r.topic, r.log_time, r.message.encode().expect("encodes")));
            }
        }
        Ok(Flow::Continue)
    })
    .expect("scan")
    .expect("a whole file");
    out
}

#[test]
fn the_engine_frame_by_frame_gives_the_run_files_messages_byte_for_byte() {
    require_models(&["detector/v1", "detector/v2", "relation/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    for (scenario, pipeline) in [("busy-site", "v1"), ("cobot", "roadmap")] {
        let (session, _) = simulate(scenario, 3, &tmp.path().join(scenario));
        let run = replay_with(
            &session,
            pipeline,
            &tmp.path().join(format!("{scenario}-run")),
        );
        let written = frame_messages(&run);
        let pushed = engine_records(&session, pipeline);
        assert!(!written.is_empty());
        assert_eq!(written.len(), pushed.len(), "{scenario} {pipeline}");
        for (w, p) in written.iter().zip(&pushed) {
            assert!(w == p, "{scenario} {pipeline}: {} at {} differs", w.0, w.1);
        }
    }
}
