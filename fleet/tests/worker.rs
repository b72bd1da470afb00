//! The fleet worker against `replay::engine::replay`: three simulated sessions through one
//! worker (models kept after the first job) give the run files a fresh replay of each
//! writes, byte for byte; bad jobs are answered, and the worker serves on.

use fleet::{serve, Worker};
use replay::engine::{replay, ReplayOptions};
use replay::pipeline::LoadedPipeline;
use replay::registry::Registry;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn session(seed: u64, dir: &Path) -> PathBuf {
    let scenario = root().join("tests/data/fleet-short.toml");
    let opts = simulate::SimulateOptions {
        scenario: simulate::scenario::LoadedScenario::load(&scenario.display().to_string())
            .expect("the fleet scenario"),
        seed,
        out_dir: dir.to_path_buf(),
        export_yolo: None,
        progress: false,
        existing_ok: true,
        video: simulate::SimVideo::Jpeg,
    };
    simulate::simulate(opts).expect("simulate").session
}

fn job(session: &Path, out: &Path) -> String {
    serde_json::json!({
        "session": session,
        "pipeline": root().join("examples/pipeline-v1.toml"),
        "models": root().join("models"),
        "out": out,
    })
    .to_string()
}

#[test]
fn kept_models_write_the_runs_a_fresh_replay_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let sessions: Vec<PathBuf> = (1..=3)
        .map(|s| session(s, &tmp.path().join("sim")))
        .collect();
    let served = tmp.path().join("served");
    let mut input: Vec<String> = sessions.iter().map(|s| job(s, &served)).collect();
    input.insert(1, "{\"session\": 3}".into());
    input.insert(2, job(&tmp.path().join("missing.mcap"), &served));
    let mut out = Vec::new();
    serve(
        input.join("\n").as_bytes(),
        &mut out,
        &mut Worker::new("test"),
    )
    .unwrap();
    let answers: Vec<serde_json::Value> = String::from_utf8(out)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("an answer is one JSON line"))
        .collect();
    assert_eq!(answers.len(), 5);
    assert_eq!(answers[1]["ok"], false);
    assert!(
        answers[1]["error"].as_str().unwrap().contains("not a job"),
        "{}",
        answers[1]
    );
    assert_eq!(answers[2]["ok"], false);
    assert!(
        answers[2]["error"]
            .as_str()
            .unwrap()
            .contains("missing.mcap"),
        "{}",
        answers[2]
    );
    let done: Vec<&serde_json::Value> = [0, 3, 4].iter().map(|&i| &answers[i]).collect();
    assert_eq!(
        done.iter()
            .map(|a| a["models_kept"].clone())
            .collect::<Vec<_>>(),
        [false, true, true]
    );

    let p = LoadedPipeline::load(&root().join("examples/pipeline-v1.toml")).unwrap();
    let registry = Registry::new(root().join("models"));
    let opts = ReplayOptions {
        git_commit: "test".into(),
        ..Default::default()
    };
    for (s, a) in sessions.iter().zip(done) {
        assert_eq!(a["ok"], true, "{a}");
        let fresh = replay(s, &p, &registry, &tmp.path().join("fresh"), &opts).unwrap();
        assert_eq!(a["run_id"], fresh.run_id.as_str());
        let served = std::fs::read(a["run"].as_str().unwrap()).unwrap();
        assert!(
            served == std::fs::read(&fresh.path).unwrap(),
            "run of {} differs",
            s.display()
        );
    }
}
