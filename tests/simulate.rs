//! End-to-end tests of `sitecap simulate`: reproducible files, ground truth that is
//! consistent with itself and with the stored homographies, the seed's lab test, and
//! bad scenarios refused with their file and line.

mod common;
use common::*;
use prost::Message;
use schemas::proto;
use std::path::{Path, PathBuf};

fn simulate(scenario: &str, seed: &str, out: &Path, extra: &[&str]) -> (PathBuf, PathBuf) {
    let mut args = vec![
        "simulate",
        "--scenario",
        scenario,
        "--seed",
        seed,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    let stdout = ok(&args);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 2, "session and annotation paths: {stdout}");
    (PathBuf::from(lines[0]), PathBuf::from(lines[1]))
}

/// Every message of `topic` in `file`, decoded.
fn messages<T: Message + Default>(file: &Path, topic: &str) -> Vec<(u64, T)> {
    let bytes = std::fs::read(file).expect("read");
    mcap::MessageStream::new(&bytes)
        .expect("stream")
        .map(|m| m.expect("message"))
        .filter(|m| m.channel.topic == topic)
        .map(|m| (m.log_time, T::decode(&m.data[..]).expect("decodes")))
        .collect()
}

fn map(h: &[f64], x: f64, y: f64) -> (f64, f64) {
    let w = h[6] * x + h[7] * y + h[8];
    (
        (h[0] * x + h[1] * y + h[2]) / w,
        (h[3] * x + h[4] * y + h[5]) / w,
    )
}

/// Inverse of a row-major 3x3 matrix by cofactors.
fn inverse(m: &[f64]) -> Vec<f64> {
    let det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6])
        + m[2] * (m[3] * m[7] - m[4] * m[6]);
    let c = [
        m[4] * m[8] - m[5] * m[7],
        m[2] * m[7] - m[1] * m[8],
        m[1] * m[5] - m[2] * m[4],
        m[5] * m[6] - m[3] * m[8],
        m[0] * m[8] - m[2] * m[6],
        m[2] * m[3] - m[0] * m[5],
        m[3] * m[7] - m[4] * m[6],
        m[1] * m[6] - m[0] * m[7],
        m[0] * m[4] - m[1] * m[3],
    ];
    c.iter().map(|v| v / det).collect()
}

#[test]
fn the_lab_reproduces_table_2_4_and_its_truth_is_consistent() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = simulate("lab", "1", tmp.path(), &[]);
    let r = inspect(&session);
    assert_eq!(r["layer"], "session");
    let image = r["topics"]
        .as_array()
        .expect("topics")
        .iter()
        .find(|t| t["topic"] == "/cam/uav1/image")
        .expect("images")
        .clone();
    assert_eq!(
        image["message_count"], 148,
        "the seed's lab video had 148 frames"
    );
    let g = inspect(&gt);
    assert_eq!(g["layer"], "annotations");
    assert_eq!(
        g["session_id"], r["session_id"],
        "the annotations name their session"
    );

    // Table 2.4's ground-truth column: targets 1-5 and 44-48 (entity id = target + 1).
    let table = [
        (1, 3.13),
        (2, 6.25),
        (3, 9.38),
        (4, 12.50),
        (5, 15.63),
        (44, 19.76),
        (45, 20.96),
        (46, 22.53),
        (47, 24.41),
        (48, 26.52),
    ];
    let prox: Vec<(u64, proto::FrameProximities)> = messages(&gt, "/gt/uav1/proximities");
    assert_eq!(prox.len(), 148);
    for (_, f) in &prox {
        assert_eq!(f.pairs.len(), 48, "the worker and 48 targets");
        for (target, want) in table {
            let p = f
                .pairs
                .iter()
                .find(|p| p.machine_track_id == target + 1)
                .expect("target");
            assert!(
                (p.distance_m - want).abs() <= 0.005 + 1e-9,
                "target {target}: {} vs table {want}",
                p.distance_m
            );
        }
        let mut all: Vec<f64> = f.pairs.iter().map(|p| p.distance_m).collect();
        all.sort_by(f64::total_cmp);
        assert!((all[0] - 3.125).abs() < 1e-9 && (all[47] - 3.125 * 72f64.sqrt()).abs() < 1e-9);
    }
    check_consistency(&gt, "uav1", 1280.0, 720.0);
}

/// Ground truth agrees with itself: world positions mapped through the stored homography
/// land on the stored ground pixels, boxes lie inside the image, and stored distances are
/// the distances of the stored positions.
fn check_consistency(gt: &Path, cam: &str, w: f64, h: f64) {
    let objects: Vec<(u64, proto::FrameObjects)> = messages(gt, &format!("/gt/{cam}/objects"));
    let rects: Vec<(u64, proto::Rectification)> = messages(gt, &format!("/gt/{cam}/rectification"));
    let prox: Vec<(u64, proto::FrameProximities)> = messages(gt, &format!("/gt/{cam}/proximities"));
    assert_eq!(objects.len(), rects.len());
    let mut checked = 0;
    for (((t, o), (tr, r)), (tp, p)) in objects.iter().zip(&rects).zip(&prox) {
        assert!(t == tr && t == tp, "one message per topic per frame");
        assert_eq!(
            o.frame.as_ref().map(|f| f.timestamp_ns),
            Some(*t),
            "frame ref carries the log time"
        );
        let hi = &r.image_to_ground.as_ref().expect("homography").h;
        let g2i = inverse(hi);
        for obj in &o.objects {
            let b = obj.r#box.as_ref().expect("box");
            assert!(
                b.x >= 0.0 && b.y >= 0.0 && b.x + b.width <= w + 1e-9 && b.y + b.height <= h + 1e-9,
                "box inside the image: {b:?}"
            );
            let wp = obj.world_position.as_ref().expect("world");
            let gp = obj.ground_point.as_ref().expect("ground point");
            let (u, v) = map(&g2i, wp.x, wp.y);
            assert!(
                (u - gp.x).abs() < 0.5 && (v - gp.y).abs() < 0.5,
                "world {wp:?} maps to ({u}, {v}), stored {gp:?}"
            );
            checked += 1;
        }
        for pair in &p.pairs {
            let pos = |id: u32| {
                o.objects
                    .iter()
                    .find(|x| x.track_id == id)
                    .and_then(|x| x.world_position)
            };
            if let (Some(a), Some(b)) = (pos(pair.worker_track_id), pos(pair.machine_track_id)) {
                let d = ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt();
                assert!(
                    (d - pair.distance_m).abs() < 1e-9,
                    "distance {} vs positions {d}",
                    pair.distance_m
                );
            }
        }
    }
    assert!(checked > 0, "some objects were checked");
}

#[test]
fn the_same_scenario_and_seed_give_byte_identical_files() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (s1, g1) = simulate("cobot", "7", &tmp.path().join("a"), &[]);
    let (s2, g2) = simulate("cobot", "7", &tmp.path().join("b"), &[]);
    assert_eq!(sha256(&s1), sha256(&s2));
    assert_eq!(sha256(&g1), sha256(&g2));
    let (s3, _) = simulate("cobot", "8", &tmp.path().join("c"), &[]);
    assert_ne!(sha256(&s1), sha256(&s3), "another seed, another session");
    // The cobot truth has poses with 17 joints and phase-3 verdicts with ISO/TS 15066 figures.
    let poses: Vec<(u64, proto::FramePoses)> = messages(&g1, "/gt/cobot1/poses");
    assert!(poses.iter().all(|(_, f)| f
        .poses
        .iter()
        .all(|p| p.joints_3d.len() == 17 && p.keypoints_2d.len() == 17)));
    let verdicts: Vec<(u64, proto::FrameVerdicts)> = messages(&g1, "/gt/cobot1/verdicts");
    let phase3: Vec<&proto::Verdict> = verdicts
        .iter()
        .flat_map(|(_, f)| &f.verdicts)
        .filter(|v| v.phase == 3 && !v.body_region.is_empty())
        .collect();
    assert!(
        !phase3.is_empty(),
        "the co-worker beside the arm reaches phase 3"
    );
    assert!(phase3
        .iter()
        .all(|v| v.force_limit_n > 0.0 && v.force_n >= 0.0));
    check_consistency(&g1, "cobot1", 1280.0, 720.0);
}

#[test]
fn busy_site_has_every_level_and_exports_a_yolo_set() {
    let tmp = tempfile::tempdir().expect("tmp");
    let yolo = tmp.path().join("yolo");
    let (_, gt) = simulate(
        "busy-site",
        "2",
        &tmp.path().join("s"),
        &["--export-yolo", s(&yolo)],
    );
    let verdicts: Vec<(u64, proto::FrameVerdicts)> = messages(&gt, "/gt/uav1/verdicts");
    let levels: std::collections::BTreeSet<i32> = verdicts
        .iter()
        .flat_map(|(_, f)| f.verdicts.iter().map(|v| v.level))
        .collect();
    for l in [
        proto::HazardLevel::Safe,
        proto::HazardLevel::Cautious,
        proto::HazardLevel::Hazardous,
    ] {
        assert!(levels.contains(&(l as i32)), "{l:?} occurs in busy-site");
    }
    let relations: Vec<(u64, proto::FrameRelations)> = messages(&gt, "/gt/uav1/relations");
    let kinds: std::collections::BTreeSet<String> = relations
        .iter()
        .flat_map(|(_, f)| f.relations.iter().map(|r| r.relation.clone()))
        .collect();
    assert!(
        kinds.contains("guiding") && kinds.contains("filling") && kinds.contains("not-co-working"),
        "{kinds:?}"
    );
    check_consistency(&gt, "uav1", 1280.0, 720.0);
    // YOLO export: 300 frames split 4:1, one label file per image, classes in data.yaml.
    let count = |d: &str| {
        std::fs::read_dir(yolo.join(d))
            .map(|r| r.count())
            .unwrap_or(0)
    };
    assert_eq!((count("images/train"), count("images/val")), (240, 60));
    assert_eq!((count("labels/train"), count("labels/val")), (240, 60));
    let yaml = std::fs::read_to_string(yolo.join("data.yaml")).expect("data.yaml");
    assert!(
        yaml.contains("0: worker") && yaml.contains("5: footing"),
        "{yaml}"
    );
    let label =
        std::fs::read_to_string(yolo.join("labels/train/busy-site-s2-000000.txt")).expect("label");
    for line in label.lines() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().expect("number"))
            .collect();
        assert_eq!(v.len(), 5);
        assert!(v[1..].iter().all(|x| (0.0..=1.0).contains(x)), "{line}");
    }
}

#[test]
fn shipped_scenarios_are_listed() {
    let out = ok(&["simulate", "--list"]);
    for name in [
        "lab",
        "patterns",
        "busy-site",
        "cobot",
        "approach-uav",
        "approach-cctv",
    ] {
        assert!(out.lines().any(|l| l.starts_with(name)), "{name} in {out}");
    }
}

#[test]
fn bad_scenarios_name_the_file_and_line() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("out");
    let base =
        std::fs::read_to_string(root().join("simulate/scenarios/cobot.toml")).expect("cobot");
    let try_bad = |name: &str, text: String, needles: &[&str]| {
        let p = tmp.path().join(name);
        std::fs::write(&p, &text).expect("write");
        let mut all = vec![name];
        all.extend_from_slice(needles);
        fails(&["simulate", "--scenario", s(&p), "--out", s(&out)], &all);
        assert!(
            listing(&out).is_empty(),
            "{name}: nothing written: {:?}",
            listing(&out)
        );
    };
    try_bad(
        "unknown.toml",
        base.replace("tilt_deg = 68.0", "tilt_deg = 68.0\nzoom = 2"),
        &["line 22", "zoom"],
    );
    try_bad(
        "horizon.toml",
        base.replace("tilt_deg = 68.0", "tilt_deg = 88.0"),
        &["line 15", "does not see the ground"],
    );
    try_bad(
        "offground.toml",
        base.replace(
            "path_m = [[-5.0, 4.0], [5.0, 4.0]]",
            "path_m = [[-5.0, 4.0], [50.0, 4.0]]",
        ),
        &["line 60", "off the ground plane"],
    );
    try_bad(
        "fast.toml",
        base.replace("speed_m_s = 1.2", "speed_m_s = 12.0"),
        &["line 60", "12 m/s"],
    );
    let lab = std::fs::read_to_string(root().join("simulate/scenarios/lab.toml")).expect("lab");
    assert!(
        lab.contains("shade = 225.0"),
        "the lab's reference has a shade"
    );
    try_bad(
        "shade.toml",
        lab.replace("shade = 225.0", "shade = 300.0"),
        &["[reference]", "shade in [0, 255]"],
    );
    fails(
        &[
            "simulate",
            "--scenario",
            "no-such-scenario",
            "--out",
            s(&out),
        ],
        &["no-such-scenario", "shipped scenarios: lab"],
    );
}
