//! Machines placed at their footprint centre (`[localize] ground_point =
//! "footprint-centre"`, examples/pipeline-v3.toml; issue #18): on the held-out patterns
//! field test it removes the near-edge error of the box's bottom centre, and a bad class
//! size is refused by name.

mod common;
use common::*;

fn made(run: &std::path::Path, gt: &std::path::Path) -> f64 {
    let m = ok(&["metrics", "--run", s(run), "--gt", s(gt), "--json"]);
    let m: serde_json::Value = serde_json::from_str(&m).expect("json");
    m[0]["proximity"]["overall"]["made"]
        .as_f64()
        .unwrap_or_else(|| panic!("no proximity MADE: {m}"))
}

#[test]
fn footprint_centres_remove_the_near_edge_error_on_held_out_patterns() {
    let tmp = tempfile::tempdir().expect("tmp");
    // Seed 2: never used in training detector v2.
    let (session, gt) = simulate("patterns", 2, &tmp.path().join("sim"));
    let v2 = replay_with(&session, "v2", &tmp.path().join("runs"));
    let v3 = replay_with(&session, "v3", &tmp.path().join("runs"));
    let (before, after) = (made(&v2, &gt), made(&v3, &gt));
    // Measured: 1.26 m (bottom centres) and 0.20 m (footprint centres), docs/decisions.md.
    assert!(before > 1.0, "reference-v2 MADE {before} m");
    assert!(after < 0.3, "reference-v3 MADE {after} m (v2: {before} m)");
}

#[test]
fn a_class_size_that_is_not_positive_is_refused() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, _) = simulate("lab", 1, &tmp.path().join("sim"));
    let base = std::fs::read_to_string(root().join("examples/pipeline-v3.toml")).expect("v3");
    let bad = tmp.path().join("bad.toml");
    std::fs::write(
        &bad,
        base.replace("robot = [1.0, 0.8, 0.9]", "robot = [1.0, 0.0, 0.9]"),
    )
    .expect("write");
    let out = tmp.path().join("runs");
    fails(
        &replay_args(s(&session), s(&bad), s(&out), &[]),
        &["bad.toml", "localize.size_m", "robot"],
    );
    assert!(!out.exists() || listing(&out).iter().all(|n| !n.ends_with(".mcap")));
}
