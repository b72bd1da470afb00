//! The per-session round trip: sessions scored one by one, encoded, decoded and merged in
//! several orders give every number and every Parquet byte of one pass over all of them.

use annotate::{Annotations, FrameAnnotations};
use metrics::Mergeable;
use schemas::proto::rectification::Status;
use schemas::proto::{
    DetectedObject, FrameTrajectories, Homography, Point2, Point3, Pose, PredictedProximity,
    Proximity, Rectification, Relation, Trajectory, TrajectorySample, Verdict,
};
use scoring::{RunScores, ScoreSet, SessionState};
use std::collections::BTreeMap;
use std::path::Path;

const STEP_NS: u64 = 100_000_000;

fn object(class: &str, track: u32, b: [f64; 4], score: f64, world: [f64; 2]) -> DetectedObject {
    DetectedObject {
        world_position: Some(Point3 {
            x: world[0],
            y: world[1],
            z: 0.0,
        }),
        has_world_position: true,
        ..DetectedObject::boxed(class, track, b, score)
    }
}

fn pose(shift: f64, action: &str, track: u32) -> Pose {
    Pose {
        track_id: track,
        keypoints_2d: (0..17)
            .map(|i| Point2 {
                x: 10.0 + i as f64 + shift,
                y: 20.0,
            })
            .collect(),
        joints_3d: (0..17)
            .map(|i| Point3 {
                x: i as f64 * 0.05 + shift * 0.01,
                y: 0.3 * shift,
                z: 1.0,
            })
            .collect(),
        action: action.into(),
        ..Default::default()
    }
}

/// A frame of the truth and of the run: a worker walking towards an excavator, a second
/// worker, the run's boxes off by a frame-dependent jitter, a false positive now and then.
fn frames(k: u32, i: u64) -> (FrameAnnotations, FrameAnnotations) {
    let t = i as f64;
    let (w, m, w2) = (100 * k + 1, 100 * k + 2, 100 * k + 3);
    let jitter = ((i * 7 + u64::from(k) * 3) % 5) as f64 * 0.7;
    let worker = [10.0 + 4.0 * t, 50.0, 20.0, 40.0];
    let machine = [120.0, 40.0, 80.0, 60.0];
    let far = [300.0, 60.0, 18.0, 36.0];
    let gt_objects = vec![
        object("worker", w, worker, 1.0, [t * 0.4, 1.0]),
        object("excavator", m, machine, 1.0, [8.0, 1.0]),
        object("worker", w2, far, 1.0, [20.0, 3.0]),
    ];
    let mut run_objects = vec![
        object(
            "worker",
            w,
            [worker[0] + jitter, 50.0, 20.0, 40.0],
            0.9 - 0.01 * t,
            [t * 0.4 + 0.1 * jitter, 1.1],
        ),
        object("excavator", m, machine, 0.8, [8.2, 0.9]),
    ];
    if !i.is_multiple_of(3) {
        run_objects.push(object(
            "worker",
            w2,
            [far[0] + 2.0 * jitter, 60.0, 18.0, 36.0],
            0.5,
            [20.5, 3.0],
        ));
    }
    if i % 4 == 1 {
        run_objects.push(object(
            "excavator",
            100 * k + 9,
            [400.0, 10.0, 50.0, 50.0],
            0.9,
            [30.0, 0.0],
        ));
    }
    let d = 8.0 - t * 0.4;
    let level = |d: f64| {
        if d < 5.0 {
            3
        } else if d < 6.5 {
            2
        } else {
            1
        }
    };
    let prox = |dist: f64| Proximity {
        worker_track_id: w,
        machine_track_id: m,
        machine_class: "excavator".into(),
        distance_m: dist,
        ..Default::default()
    };
    let verdict = |lv: i32| Verdict {
        worker_track_id: w,
        machine_track_id: m,
        machine_class: "excavator".into(),
        level: lv,
        phase: 1,
        ..Default::default()
    };
    let rel = |relation: &str, scores: Vec<f64>| Relation {
        subject_track_id: w,
        object_track_id: m,
        relation: relation.into(),
        relation_classes: if scores.is_empty() {
            vec![]
        } else {
            vec!["guiding".into(), "not-co-working".into()]
        },
        scores,
        ..Default::default()
    };
    let truth_rel = if i.is_multiple_of(2) {
        "guiding"
    } else {
        "not-co-working"
    };
    let p = 0.3 + 0.1 * ((i + u64::from(k)) % 5) as f64;
    let gt = FrameAnnotations {
        frame_index: i as u32,
        objects: gt_objects,
        proximities: vec![prox(d)],
        verdicts: vec![verdict(level(d))],
        relations: vec![rel(truth_rel, vec![])],
        poses: vec![pose(0.0, if k == 2 { "digging" } else { "walking" }, w)],
        ..Default::default()
    };
    let run_d = d + 0.1 * jitter - 0.2;
    let trajectories = FrameTrajectories {
        agents: vec![Trajectory {
            track_id: w,
            step_s: 0.1,
            samples: vec![TrajectorySample {
                points: (1..=3)
                    .map(|s| Point2 {
                        x: (t + s as f64) * 0.4 + 0.05 * jitter,
                        y: 1.0,
                    })
                    .collect(),
                ..Default::default()
            }],
            ..Default::default()
        }],
        proximities: vec![PredictedProximity {
            worker_track_id: w,
            machine_track_id: m,
            distances_m: (1..=3).map(|s| run_d - 0.4 * s as f64).collect(),
            ..Default::default()
        }],
        ..Default::default()
    };
    let run = FrameAnnotations {
        frame_index: i as u32,
        objects: run_objects,
        proximities: vec![prox(run_d)],
        verdicts: vec![verdict(level(run_d + 0.5))],
        relations: vec![rel("guiding", vec![p, 1.0 - p])],
        poses: vec![pose(0.5 + 0.1 * jitter, "", w)],
        trajectories: Some(trajectories),
        keypoints: None,
    };
    (gt, run)
}

/// A rectification with an image-to-ground homography of some perspective; `reference`
/// names the reference object the run rectified from (empty for a calibrated camera).
fn rectification(scale: f64, reference: &str) -> Rectification {
    Rectification {
        status: Status::Ok as i32,
        image_to_ground: Some(Homography {
            h: vec![scale, 0.0, 1.0, 0.0, scale, 2.0, 0.0, 1e-4, 1.0],
        }),
        reference_object: reference.into(),
        ..Default::default()
    }
}

/// Session `k` (1-based) on camera `cam-<k>`: 14 frames, the run missing the first, the
/// truth missing the last. The truth has its homography in every frame but the fifth (where
/// ALE falls back on the run's); the run rectified from a reference object in every third
/// frame (no position error there).
fn session(k: u32) -> (Annotations, Annotations) {
    let (mut run, mut gt) = (Annotations::default(), Annotations::default());
    let cam = format!("cam-{k}");
    for i in 0..14u64 {
        let (g, r) = frames(k, i);
        let key = (cam.clone(), i * STEP_NS);
        if i > 0 {
            run.frames.insert(key.clone(), r);
            let reference = if i.is_multiple_of(3) { "footing" } else { "" };
            run.rectifications
                .insert(key.clone(), rectification(0.04, reference));
        }
        if i < 13 {
            gt.frames.insert(key.clone(), g);
            if i != 5 {
                gt.rectifications.insert(key, rectification(0.05, ""));
            }
        }
    }
    run.session_id = format!("s{k}");
    run.run_id = format!("r{k}");
    run.model_version = "det@1".into();
    gt.session_id = format!("s{k}");
    (run, gt)
}

/// Every session as one: one run layer and one truth layer holding all their frames.
fn together(sessions: &[(Annotations, Annotations)]) -> (Annotations, Annotations) {
    let (mut run, mut gt) = (Annotations::default(), Annotations::default());
    for (r, g) in sessions {
        run.frames.extend(r.frames.clone());
        gt.frames.extend(g.frames.clone());
        run.rectifications.extend(r.rectifications.clone());
        gt.rectifications.extend(g.rectifications.clone());
    }
    run.session_id = "all".into();
    gt.session_id = "all".into();
    run.model_version = "det@1".into();
    (run, gt)
}

/// Every Parquet table of a run, by file name.
fn tables(r: &RunScores) -> BTreeMap<String, Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    scoring::tables::write_run(dir.path(), r).unwrap();
    let d = dir.path().join(&r.run_id);
    let mut out = BTreeMap::new();
    for e in std::fs::read_dir(&d).unwrap() {
        let p = e.unwrap().path();
        out.insert(name(&p), std::fs::read(&p).unwrap());
    }
    out
}

fn name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

/// The scores under one set of ids, so that only the numbers and rows are compared.
fn neutral(mut r: RunScores) -> RunScores {
    r.run_id = "pooled".into();
    r.session_id = "pooled".into();
    r
}

#[test]
fn merged_sessions_equal_one_pass_over_all() {
    let sessions: Vec<_> = (1..=3).map(session).collect();
    let encoded: Vec<Vec<u8>> = sessions
        .iter()
        .map(|(r, g)| {
            SessionState::score(r, g, &r.run_id)
                .unwrap()
                .to_bytes()
                .unwrap()
        })
        .collect();
    let (run, gt) = together(&sessions);
    let one_pass = neutral(SessionState::score(&run, &gt, "all").unwrap().evaluate());
    assert!(
        one_pass.relation.is_some() && one_pass.prediction.is_some() && one_pass.pose.is_some()
    );
    assert!(one_pass
        .pose
        .as_ref()
        .is_some_and(|p| p.frames > 0 && p.mpjpe_mm.is_some()));
    assert!(one_pass
        .prediction
        .as_ref()
        .is_some_and(|p| p.agents > 0 && p.pairs > 0));
    assert!(one_pass
        .relation
        .as_ref()
        .is_some_and(|r| r.images == 36 && r.recall_at_5 > Some(0.0)));
    let verdicts = one_pass.verdicts.as_ref().unwrap();
    assert!(
        verdicts.confusion[2].iter().sum::<u64>() > 0,
        "some hazards in the truth"
    );
    assert!(one_pass.proximity.contains_key("excavator") && one_pass.coco["AP"] > 0.0);
    let (ale, position) = (one_pass.ale_m.unwrap(), one_pass.position_error_m.unwrap());
    assert!(ale > 0.0 && position > 0.0, "{ale} {position}");
    assert!(one_pass.ale_per_class_m.contains_key("worker") && one_pass.ale_unscaled == 0);
    assert_eq!(one_pass.frames_joined, 36);
    assert_eq!(
        (one_pass.frames_only_in_run, one_pass.frames_only_in_gt),
        (3, 3)
    );
    let expected_tables = tables(&one_pass);
    assert!(expected_tables.contains_key("relation.parquet"));
    assert_eq!(expected_tables.len(), 6);
    for order in [[0, 1, 2], [2, 0, 1], [1, 2, 0], [2, 1, 0]] {
        let mut set = ScoreSet::default();
        for i in order {
            let mut one = ScoreSet::default();
            one.insert(SessionState::from_bytes(&encoded[i]).unwrap())
                .unwrap();
            set.merge(one).unwrap();
        }
        let pooled = neutral(set.pooled().unwrap().evaluate());
        assert_eq!(pooled, one_pass, "merged in order {order:?}");
        assert_eq!(
            tables(&pooled),
            expected_tables,
            "tables merged in order {order:?}"
        );
        let json =
            |r: &RunScores| serde_json::to_string(&serde_json::to_value(r).unwrap()).unwrap();
        assert_eq!(json(&pooled), json(&one_pass));
    }
}

#[test]
fn a_decoded_state_is_the_encoded_one_and_a_single_session_pools_to_itself() {
    let (run, gt) = session(1);
    let st = SessionState::score(&run, &gt, "r1").unwrap();
    let back = SessionState::from_bytes(&st.to_bytes().unwrap()).unwrap();
    assert_eq!(back, st);
    assert_eq!(
        back.to_bytes().unwrap(),
        st.to_bytes().unwrap(),
        "the encoding is stable"
    );
    let mut set = ScoreSet::default();
    set.insert(back.clone()).unwrap();
    set.insert(back).unwrap(); // the same run twice counts once
    let alone = st.evaluate();
    assert_eq!(set.pooled().unwrap().evaluate(), alone);
    assert_eq!(tables(&set.pooled().unwrap().evaluate()), tables(&alone));
}

#[test]
fn a_run_scored_twice_differently_does_not_merge() {
    let (run, gt) = session(1);
    let mut set = ScoreSet::default();
    set.insert(SessionState::score(&run, &gt, "r1").unwrap())
        .unwrap();
    let (_, other_gt) = session(2);
    let mut other = SessionState::score(&run, &other_gt, "r1").unwrap();
    other.session_id = "s1".into();
    assert!(set.insert(other).is_err());
}
