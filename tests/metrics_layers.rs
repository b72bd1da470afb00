//! `sitecap metrics --run ... --gt ...`: run layers scored against their session's
//! annotations, joined on (camera, timestamp), with uncovered frames reported and runs of
//! another session refused.

mod common;
use common::*;
use prost::Message;
use schemas::layer::{layer_record, Layer, LAYER_RECORD};
use schemas::proto;
use schemas::writer::{LayerOptions, LayerWriter};
use std::path::{Path, PathBuf};

/// A run layer made from ground truth: boxes shifted by `shift` px, world positions moved by
/// `shift` cm, every frame whose index is in `skip` left out.
fn fake_run(gt: &Path, out_dir: &Path, session_id: &str, shift: f64, skip: &[u32]) -> PathBuf {
    let bytes = std::fs::read(gt).expect("gt");
    let mut w = LayerWriter::create(out_dir, "run", &LayerOptions::default()).expect("writer");
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Run,
            &[
                ("session_id", session_id.to_string()),
                ("run_id", format!("shift{shift}")),
                ("model_version", "detector@test".into()),
            ],
        ),
    )
    .expect("meta");
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        if let Some(cam) = m
            .channel
            .topic
            .strip_prefix("/gt/")
            .and_then(|t| t.strip_suffix("/proximities"))
        {
            let mut f = proto::FrameProximities::decode(&m.data[..]).expect("decode");
            if f.frame
                .as_ref()
                .is_some_and(|fr| skip.contains(&fr.frame_index))
            {
                continue;
            }
            f.pairs
                .iter_mut()
                .for_each(|p| p.distance_m += shift / 100.0);
            let ch = w
                .sitecap_channel::<proto::FrameProximities>(&format!("/run/{cam}/proximities"))
                .expect("channel");
            w.write_sitecap(ch, m.log_time, &f).expect("write");
            continue;
        }
        if let Some(cam) = m
            .channel
            .topic
            .strip_prefix("/gt/")
            .and_then(|t| t.strip_suffix("/verdicts"))
        {
            let f = proto::FrameVerdicts::decode(&m.data[..]).expect("decode");
            if f.frame
                .as_ref()
                .is_some_and(|fr| skip.contains(&fr.frame_index))
            {
                continue;
            }
            let ch = w
                .sitecap_channel::<proto::FrameVerdicts>(&format!("/run/{cam}/verdicts"))
                .expect("channel");
            w.write_sitecap(ch, m.log_time, &f).expect("write");
            continue;
        }
        let Some(cam) = m
            .channel
            .topic
            .strip_prefix("/gt/")
            .and_then(|t| t.strip_suffix("/objects"))
        else {
            continue;
        };
        let mut f = proto::FrameObjects::decode(&m.data[..]).expect("decode");
        if f.frame
            .as_ref()
            .is_some_and(|fr| skip.contains(&fr.frame_index))
        {
            continue;
        }
        for o in &mut f.objects {
            if let Some(b) = o.r#box.as_mut() {
                b.x += shift;
            }
            if let Some(p) = o.world_position.as_mut() {
                p.x += shift / 100.0;
            }
            o.score = 0.9;
        }
        let ch = w
            .sitecap_channel::<proto::FrameObjects>(&format!("/run/{cam}/objects"))
            .expect("channel");
        w.write_sitecap(ch, m.log_time, &f).expect("write");
    }
    let done = w.finish().expect("finish");
    done.persist(&out_dir.join(format!("run-shift{shift}.mcap")))
        .expect("persist")
}

/// The range of the ground's metres per pixel over the truth's objects: the smallest and
/// largest of the frames' recorded `metres_per_pixel`, widened by half each way (that scale
/// is taken at the reference, the objects stand elsewhere).
fn lab_metres_per_pixel(gt: &Path) -> (f64, f64) {
    let bytes = std::fs::read(gt).expect("gt");
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        if m.channel.topic.ends_with("/rectification") {
            let r = proto::Rectification::decode(&m.data[..]).expect("decode");
            lo = lo.min(r.metres_per_pixel);
            hi = hi.max(r.metres_per_pixel);
        }
    }
    assert!(hi > 0.0, "the truth records its homography");
    (lo * 0.5, hi * 1.5)
}

#[test]
fn runs_are_scored_against_their_sessions_annotations() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "5",
        "--out",
        s(&tmp.path().join("sim")),
    ]);
    let lines: Vec<&str> = out.lines().collect();
    let (session, gt) = (PathBuf::from(lines[0]), PathBuf::from(lines[1]));
    let id = sha256(&session);

    let perfect = fake_run(&gt, tmp.path(), &id, 0.0, &[]);
    let shifted = fake_run(&gt, tmp.path(), &id, 4.0, &[3, 7, 11]);
    let dir = tmp.path().join("report");
    let o = ok(&[
        "metrics",
        "--run",
        s(&perfect),
        s(&shifted),
        "--gt",
        s(&gt),
        "--out",
        s(&dir),
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&o).expect("json");
    let (p, q) = (&v[0], &v[1]);
    assert_eq!(p["session_id"], id.as_str());
    assert_eq!(
        (p["frames_joined"].as_u64(), p["frames_only_in_gt"].as_u64()),
        (Some(148), Some(0))
    );
    assert_eq!(
        p["coco"]["AP50"], 1.0,
        "a run equal to the truth is perfect"
    );
    assert_eq!(p["ale_m"], 0.0);
    assert_eq!(
        (
            q["frames_joined"].as_u64(),
            q["frames_only_in_gt"].as_u64(),
            q["frames_only_in_run"].as_u64()
        ),
        (Some(145), Some(3), Some(0)),
        "skipped frames are counted"
    );
    let ap = q["coco"]["AP"].as_f64().expect("AP");
    assert!(
        ap < p["coco"]["AP"].as_f64().expect("AP") && ap > 0.0,
        "shifted boxes score lower: {ap}"
    );
    assert_eq!(p["position_error_m"], 0.0);
    assert!(
        (q["position_error_m"].as_f64().expect("position error") - 0.04).abs() < 1e-9,
        "the position error is the 4 cm shift: {}",
        q["position_error_m"]
    );
    // ALE (eq. 2.3): 4 px between the box centres times the ground's metres per pixel at
    // each true ground point, from the truth's homography (the run has none).
    let (ale, per_px) = (q["ale_m"].as_f64().expect("ale"), lab_metres_per_pixel(&gt));
    assert!(
        ale > 4.0 * per_px.0 && ale < 4.0 * per_px.1 && q["ale_unscaled"] == 0,
        "ALE {ale} m is 4 px at {per_px:?} m/px"
    );
    // Proximities: exact for the perfect run, 4 cm off for the shifted one; verdicts joined.
    assert_eq!(p["proximity"]["overall"]["made"], 0.0);
    assert!(
        (q["proximity"]["overall"]["made"].as_f64().expect("made") - 0.04).abs() < 1e-9,
        "{}",
        q["proximity"]
    );
    assert_eq!(q["pairs_joined"].as_u64(), Some(145 * 48));
    assert_eq!(
        q["pairs_only_in_gt"].as_u64(),
        Some(0),
        "skipped frames are not joined at all"
    );
    assert_eq!(p["verdicts"]["frames"].as_u64(), Some(148 * 48));
    assert_eq!(
        p["verdicts"]["confusion"][0][0].as_u64(),
        Some(148 * 48),
        "in the lab every pair is safe"
    );
    for run in ["shift0", "shift4"] {
        assert!(dir.join(run).join("detection_summary.parquet").is_file());
        assert!(dir.join(run).join("detection_detections.parquet").is_file());
        assert!(dir.join(run).join("pairs_per_frame.parquet").is_file());
    }
    if let Some(py) = python() {
        let script = "import sys, pyarrow.parquet as pq\nt = pq.read_table(sys.argv[1]).to_pydict()\nassert set(t['run_id']) == {'shift4'}, t['run_id']\nassert set(t['session_id']) == {sys.argv[2]}\nassert set(t['model_version']) == {'detector@test'}\nassert 'localization' in t['family'] and 'voc11' in t['family'] and 'coco' in t['family'], set(t['family'])\np = pq.read_table(sys.argv[3]).to_pydict()\nassert len(p['run_id']) == 145 * 48, len(p['run_id'])\nassert all(abs(r - g - 0.04) < 1e-9 for r, g in zip(p['run_distance_m'], p['gt_distance_m']))\nassert set(p['gt_level']) == {'safe'} and set(p['run_level']) == {'safe'}\nprint(len(t['run_id']))\n";
        let o = std::process::Command::new(py)
            .args([
                "-c",
                script,
                s(&dir.join("shift4/detection_summary.parquet")),
                &id,
                s(&dir.join("shift4/pairs_per_frame.parquet")),
            ])
            .output()
            .expect("python");
        assert!(o.status.success(), "{}", stderr(&o));
    }

    // Annotations of another session: refused, naming both.
    let other = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "6",
        "--out",
        s(&tmp.path().join("other")),
    ]);
    let other_gt = other.lines().nth(1).expect("gt").to_string();
    let other_id = sha256(Path::new(other.lines().next().expect("session")));
    fails(
        &["metrics", "--run", s(&shifted), "--gt", &other_gt],
        &[&id, &other_id, "no --gt annotation layer"],
    );
}
