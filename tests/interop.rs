//! Interop: a sitecap session read by an independent reader (PyPI `mcap` with
//! `mcap-protobuf-support`), every message decoded from the schemas stored in the file,
//! with Foxglove's schema names so that the session opens in Foxglove with images shown.

mod common;
use common::*;
use std::path::PathBuf;

#[test]
fn the_python_mcap_reader_decodes_every_message_of_a_session() {
    let Some(py) = python() else { return };
    let Some(video) = vtest_avi() else { return };
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = tmp.path().join("frames");
    make_frames(&frames, 9, 120, 90, "png");
    let site = two_camera_site(tmp.path());
    let out = tmp.path().join("s");
    let uav = format!("uav1={}", frames.display());
    let path = ok(&[
        "ingest",
        "--site",
        site.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        "--fps",
        "2",
        &format!("cctv1={}", video.display()),
        &uav,
    ]);
    // --fps applies to the video too, overriding its container timing.
    let path = PathBuf::from(path.lines().last().expect("path"));

    let o = python_script(&py, "read_session.py", &[path.to_str().expect("utf8")]);
    assert!(o.status.success(), "python reader failed: {}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("json");
    assert_eq!(v["counts"]["/cam/cctv1/image"], 795);
    assert_eq!(v["counts"]["/cam/uav1/image"], 9);
    assert_eq!(v["images"], 795 + 9);
    assert_eq!(v["schemas"]["/cam/cctv1/image"], "foxglove.CompressedImage");
    assert_eq!(
        v["schemas"]["/cam/uav1/calibration"],
        "foxglove.CameraCalibration"
    );
    assert_eq!(v["schemas"]["/session/info"], "sitecap.SessionInfo");
    assert_eq!(v["image_formats"], serde_json::json!(["jpeg", "png"]));
    assert_eq!(v["info"]["site_id"], "opencv-sample-yard");
    assert_eq!(v["info"]["classes"]["excavator"], 12.1);
    assert_eq!(v["info"]["reference_objects"]["footing"], 2.89);
    let r = inspect(&path);
    assert_eq!(v["statistics_messages"], r["message_count"]);
}
