//! A watcher's feed sees every unit exactly as the segment holds it: same order, same
//! `log_time`, same bytes; then the closed segment and the stop.

use livefeed::{feed, LiveEvent, WhenFull};
use prost::Message;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn the_feed_carries_what_the_segment_holds() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = tmp.path().join("clip.mp4");
    let made = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi"])
        .args([
            "-i",
            "testsrc2=size=320x240:rate=25",
            "-t",
            "2",
            "-c:v",
            "libx264",
        ])
        .args([
            "-preset",
            "ultrafast",
            "-g",
            "25",
            "-bf",
            "0",
            "-pix_fmt",
            "yuv420p",
        ])
        .arg(&clip)
        .status()
        .expect("ffmpeg runs (the set-up step installs it)");
    assert!(made.success());
    let req = record::RecordRequest {
        site: root().join("examples/site.toml"),
        out: tmp.path().join("rec"),
        segment: "10m".parse().expect("limit"),
        live: None,
        cameras: vec![format!("cctv1={}", clip.display()).parse().expect("camera")],
    };
    let (tx, rx) = feed(10_000, WhenFull::RejectNewest);
    let summary =
        record::record(&req, vec![tx.clone()], Arc::new(AtomicBool::new(false))).expect("record");
    assert_eq!(tx.dropped(), 0);
    let mut units = Vec::new();
    let mut closed = None;
    let mut events = Vec::new();
    while let Some(e) = rx.recv() {
        match &e {
            LiveEvent::Unit(u) => units.push((u.log_time, u.data.to_vec(), u.keyframe)),
            LiveEvent::SegmentClosed { path, .. } => closed = Some(path.clone()),
            _ => {}
        }
        events.push(e);
    }
    assert!(matches!(events.first(), Some(LiveEvent::Started { .. })));
    assert!(matches!(events.last(), Some(LiveEvent::Stopped { .. })));
    let path = closed.expect("a closed segment");
    assert_eq!(summary.segments.len(), 1);
    assert_eq!(summary.segments[0].path, path);
    let bytes = std::fs::read(&path).expect("segment");
    let mut written = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        if m.channel.topic == "/cam/cctv1/video" {
            let v = schemas::foxglove_types::CompressedVideo::decode(&m.data[..]).expect("video");
            written.push((m.log_time, v.data.to_vec()));
        }
    }
    assert_eq!(units.len(), 50);
    assert!(units[0].2, "starts on a keyframe");
    let fed: Vec<(u64, Vec<u8>)> = units.into_iter().map(|(t, d, _)| (t, d)).collect();
    assert!(fed == written, "the feed differs from the segment");
}
