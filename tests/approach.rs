//! The approach scenarios (issue #18, item 3): every hazard in them starts after an approach
//! from outside the zone, so the predict stage can warn before it. Through true tracks
//! (`--tracks-from`) the roadmap warns of every episode, on average more than 2 s ahead.

mod common;
use common::*;

#[test]
fn approaches_start_outside_the_zones_and_are_warned_of_ahead() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("approach-uav", 1, &tmp.path().join("sim"));
    let pipeline = root().join("examples/pipeline-roadmap.toml");
    let out = tmp.path().join("runs");
    let run = ok(&replay_args(
        s(&session),
        s(&pipeline),
        s(&out),
        &["--tracks-from", s(&gt)],
    ));
    let run = run.lines().last().expect("run path").to_string();
    let m = ok(&["metrics", "--run", &run, "--gt", s(&gt), "--json"]);
    let m: serde_json::Value = serde_json::from_str(&m).expect("json");
    let v = &m[0]["verdicts"];
    let episodes = v["episodes"].as_u64().expect("episodes");
    assert!(episodes >= 4, "hazard episodes {episodes}: {v}");
    assert_eq!(v["unwarned_episodes"], 0, "{v}");
    let lead = v["mean_lead_time_s"].as_f64().expect("lead time");
    // Measured: 3.5 s (docs/decisions.md).
    assert!(lead >= 2.0, "mean lead time {lead} s: {v}");
}
