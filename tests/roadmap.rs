//! End-to-end tests of the hazard roadmap's later stages in `sitecap replay`: true tracks
//! from an annotation layer (`--tracks-from`), the ONNX trajectory model and the pose lifter
//! with the ISO/TS 15066 force check (`--keypoints-from`), and the models' bad cases: wrong
//! shapes refused at load, NaN an error naming model, stage and frame, no run file left.

mod common;
use common::*;
use std::path::Path;

fn no_run_left(dir: &Path) {
    assert!(
        listing(dir)
            .iter()
            .all(|n| !n.ends_with(".mcap") || n.starts_with('.')),
        "no run file left: {:?}",
        listing(dir)
    );
}

/// A pipeline file in `dir`: `examples/pipeline-v2.toml` plus `extra` tables.
fn pipeline(dir: &Path, name: &str, extra: &str) -> std::path::PathBuf {
    let base = std::fs::read_to_string(root().join("examples/pipeline-v2.toml")).expect("v2");
    let p = dir.join(name);
    std::fs::write(&p, format!("{base}\n{extra}\n")).expect("write pipeline");
    p
}

#[test]
fn true_tracks_score_the_later_stages_alone_and_verify_finds_the_layer() {
    require_models(&["detector/v2"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let p = pipeline(tmp.path(), "predict.toml", "[predict]\nenabled = true\n");
    let text = std::fs::read_to_string(&p)
        .expect("read")
        .replace("source = \"reference\"", "source = \"auto\"");
    std::fs::write(&p, text).expect("write");
    let out = tmp.path().join("runs");
    let run = ok(&replay_args(
        s(&session),
        s(&p),
        s(&out),
        &["--tracks-from", s(&gt)],
    ));
    let run = run.lines().last().expect("run path").to_string();
    let m = ok(&["metrics", "--run", &run, "--gt", s(&gt), "--json"]);
    let m: serde_json::Value = serde_json::from_str(&m).expect("json");
    let r = &m[0];
    // True tracks: every box, position and distance is the truth's.
    assert_eq!(r["voc11_map"], 1.0, "{r}");
    assert_eq!(r["ale_m"], 0.0);
    assert_eq!(
        r["position_error_m"], 0.0,
        "true tracks are in the site's frame"
    );
    assert_eq!(r["proximity"]["overall"]["made"], 0.0);
    let frames = r["verdicts"]["frames"].as_u64().expect("verdict rows");
    assert!(frames > 100, "{frames}");
    // Constant velocity over true tracks: errors grow with the horizon, and are small for
    // workers who mostly stand.
    let steps = r["prediction"]["per_step"].as_array().expect("steps");
    assert_eq!(steps.len(), 8);
    let fde = |i: usize| steps[i]["fde_m"].as_f64().expect("fde");
    assert!(fde(0) < fde(7) && fde(7) < 2.0, "{steps:?}");
    // The provenance names the layer by file name and hash; verify finds it beside the session.
    let info = inspect(Path::new(&run));
    assert_eq!(info["layer"], "run");
    let v = ok(&["verify", &run]);
    assert!(v.contains("reproduced bit for bit"), "{v}");
    // A layer of another session is refused, naming both.
    let (other, other_gt) = simulate("lab", 1, &tmp.path().join("other"));
    let _ = other;
    let bad = tmp.path().join("bad");
    fails(
        &replay_args(
            s(&session),
            s(&p),
            s(&bad),
            &["--tracks-from", s(&other_gt)],
        ),
        &["belongs to session", "not to the replayed session"],
    );
    no_run_left(&bad);
    // More than one session with --tracks-from is refused.
    fails(
        &[
            "replay",
            "--session",
            s(&session),
            s(&session),
            "--pipeline",
            s(&p),
            "--out",
            s(&bad),
            "--tracks-from",
            s(&gt),
        ],
        &["one session at a time"],
    );
}

#[test]
fn broken_models_are_refused_at_load_or_named_with_the_frame() {
    require_models(&["detector/v2"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let reg = test_registry(tmp.path());
    let (session, gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let out = tmp.path().join("runs");
    let with_models = |p: &Path, extra: &[&str]| {
        let mut a: Vec<String> = replay_args(s(&session), s(p), s(&out), extra)
            .iter()
            .map(|x| x.to_string())
            .collect();
        a.extend(["--models".to_string(), s(&reg).to_string()]);
        a
    };
    let run = |args: Vec<String>, needles: &[&str]| {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        fails(&refs, needles);
    };
    // A predictor observing 6 positions where its contract says 8: refused before any frame.
    let short = pipeline(
        tmp.path(),
        "short.toml",
        "[predict]\nenabled = true\nmethod = \"onnx\"\nmodel = \"trajectory@short\"\n",
    );
    run(
        with_models(&short, &[]),
        &[
            "trajectory@short",
            "stage predict",
            "[-1, 6, 2]",
            "[-1, 8, 2]",
        ],
    );
    // NaN futures: an error naming the model, the stage and the frame.
    let nan = pipeline(
        tmp.path(),
        "nan.toml",
        "[predict]\nenabled = true\nmethod = \"onnx\"\nmodel = \"trajectory@nan\"\n",
    );
    run(
        with_models(&nan, &["--tracks-from", s(&gt)]),
        &["model trajectory@nan, stage predict, frame", "NaN"],
    );
    // A horizon past the model's end is refused.
    let far = pipeline(
        tmp.path(),
        "far.toml",
        "[predict]\nenabled = true\nmethod = \"onnx\"\nmodel = \"trajectory@nan\"\nhorizon_s = 6.6\n",
    );
    run(with_models(&far, &[]), &["horizon_s 6.6", "5.60 s"]);
    // NaN joints from the lifter.
    let pose = pipeline(
        tmp.path(),
        "pose.toml",
        "[pose]\nenabled = true\nmodel = \"pose@nan\"\n",
    );
    run(
        with_models(
            &pose,
            &["--tracks-from", s(&gt), "--keypoints-from", s(&gt)],
        ),
        &["model pose@nan, stage pose, frame", "NaN"],
    );
    // The pose stage needs its keypoints; keypoints need the pose stage.
    run(with_models(&pose, &[]), &["--keypoints-from GT.mcap"]);
    let plain = pipeline(tmp.path(), "plain.toml", "");
    run(
        with_models(&plain, &["--keypoints-from", s(&gt)]),
        &["no [pose] stage"],
    );
    // A detector used as a lifter: its card is not a lifter's contract.
    let wrong = pipeline(
        tmp.path(),
        "wrong.toml",
        "[pose]\nenabled = true\nmodel = \"detector@v1\"\n",
    );
    run(
        with_models(&wrong, &["--keypoints-from", s(&gt)]),
        &["detector@v1", "stage pose", "[-1, frames, 17, 2]"],
    );
    no_run_left(&out);
}

#[test]
fn the_full_pipeline_decides_phase_three_on_the_cobot() {
    require_models(&["detector/v2", "relation/v2", "trajectory/v1", "pose/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("cobot", 1, &tmp.path().join("sim"));
    let full = root().join("examples/pipeline-full.toml");
    let truth = ["--tracks-from", s(&gt), "--keypoints-from", s(&gt)];
    let a = ok(&replay_args(
        s(&session),
        s(&full),
        s(&tmp.path().join("a")),
        &truth,
    ));
    let a = a.lines().last().expect("run").to_string();
    // Reproducible at another thread count.
    let b = std::process::Command::new(env!("CARGO_BIN_EXE_sitecap"))
        .env("RAYON_NUM_THREADS", "1")
        .args(replay_args(
            s(&session),
            s(&full),
            s(&tmp.path().join("b")),
            &truth,
        ))
        .output()
        .expect("runs");
    assert!(b.status.success(), "{}", String::from_utf8_lossy(&b.stderr));
    let b = String::from_utf8_lossy(&b.stdout)
        .lines()
        .last()
        .expect("run")
        .to_string();
    assert_eq!(sha256(Path::new(&a)), sha256(Path::new(&b)));
    let m = ok(&["metrics", "--run", &a, "--gt", s(&gt), "--json"]);
    let m: serde_json::Value = serde_json::from_str(&m).expect("json");
    let r = &m[0];
    // The lifter's poses are scored against the truth's, per action.
    let mpjpe = r["pose"]["MPJPE_mm"].as_f64().expect("MPJPE");
    assert!(mpjpe > 0.0 && mpjpe < 150.0, "{}", r["pose"]);
    assert!(r["pose"]["per_action"]["bend"].is_object(), "{}", r["pose"]);
    // Some verdicts were decided by phase 3, with a body region and a force; the poses and
    // both annotation layers are in the run.
    let Some(py) = python() else {
        assert!(!strict(), "the Python reader is part of the set-up");
        eprintln!("skipping the read-back: no Python environment");
        return;
    };
    let o = python_script(&py, "read_run.py", &[&a]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let regions = run["phase3_regions"].as_object().expect("regions");
    assert!(
        !regions.is_empty(),
        "no phase-3 verdict with a body region: {run}"
    );
    assert!(run["poses"].as_u64().expect("poses") > 100, "{run}");
    let prov = &run["provenance"];
    assert!(prov["tracks_from"]
        .as_str()
        .expect("tracks")
        .contains(".gt.mcap sha256 "));
    assert!(prov["pose"]
        .as_str()
        .expect("pose")
        .starts_with("pose@v1 sha256 "));
}

/// pose@v3 (pose@v1 fine-tuned also on mast and UAV cameras) against pose@v1 on a UAV
/// session neither saw (approach-uav 101), from the true tracks and keypoints, so the
/// lifter is the only difference: the view v1 was never trained on.
#[test]
fn pose_v3_lifts_the_uav_view_better_than_v1() {
    require_models(&[
        "detector/v2",
        "relation/v2",
        "trajectory/v1",
        "pose/v1",
        "pose/v3",
    ]);
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("approach-uav", 101, &tmp.path().join("sim"));
    let truth = ["--tracks-from", s(&gt), "--keypoints-from", s(&gt)];
    let mpjpe = |pipeline: &str| {
        let p = root().join("examples").join(pipeline);
        let out = tmp.path().join(pipeline);
        let run = ok(&replay_args(s(&session), s(&p), s(&out), &truth));
        let run = run.lines().last().expect("run").to_string();
        let m = ok(&["metrics", "--run", &run, "--gt", s(&gt), "--json"]);
        let m: serde_json::Value = serde_json::from_str(&m).expect("json");
        m[0]["pose"]["MPJPE_mm"].as_f64().expect("MPJPE")
    };
    let v1 = mpjpe("pipeline-full.toml");
    let v3 = mpjpe("pipeline-full-pose3.toml");
    assert!(
        v3 < 0.75 * v1 && v3 < 85.0,
        "pose@v3 {v3:.1} mm, pose@v1 {v1:.1} mm"
    );
}
