//! `sitecap monitor`'s promise: the run it writes live of a segment is the run `sitecap
//! replay` writes of the segment's file, byte for byte — fed one unit at a time as a
//! recorder would (the units read back from a session made by `sitecap ingest` of an H.264
//! clip with B-frames, in file order, with their log times), at one and two threads, with
//! one camera and with two, and when its feed overflows (then the segment is replayed from
//! its file, said so, and the bytes still agree).

mod common;
use common::*;
use livefeed::{feed, WhenFull};
use monitor::segment::Setup;
use monitor::{Monitor, SegmentRun, VerdictChange};
use std::path::{Path, PathBuf};

/// `frames` frames of testsrc2 at 320x240, libx264 with `-bf 2` and a keyframe every 12.
fn x264_clip(dir: &Path, name: &str, frames: u32) -> PathBuf {
    let out = dir.join(name);
    let frames = frames.to_string();
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=320x240:rate=25",
        "-frames:v",
        &frames,
        "-c:v",
        "libx264",
        "-threads",
        "1",
        "-g",
        "12",
        "-bf",
        "2",
        "-pix_fmt",
        "yuv420p",
        s(&out),
    ]);
    out
}

fn ingest(site: &Path, inputs: &[&str], out: &Path) -> PathBuf {
    let mut args = vec!["ingest", "--site", s(site), "--out", s(out)];
    args.extend_from_slice(inputs);
    let o = ok(&args);
    PathBuf::from(o.lines().last().expect("session path"))
}

fn pipeline() -> PathBuf {
    root().join("examples/pipeline-v1.toml")
}

/// `sitecap replay` of the session: the run file.
fn offline(session: &Path, out: &Path) -> PathBuf {
    let o = ok(&replay_args(s(session), s(&pipeline()), s(out), &[]));
    PathBuf::from(o.lines().last().expect("run path"))
}

/// The session played into a feed of `capacity` (all of it sent before the monitor reads,
/// so a small feed overflows), then the monitor on `threads` threads.
fn live(
    session: &Path,
    out: &Path,
    capacity: usize,
    threads: usize,
) -> (Vec<SegmentRun>, Vec<VerdictChange>) {
    let (tx, rx) = feed(capacity, WhenFull::RejectNewest);
    monitor::source::play(session, &tx, false).expect("play");
    let setup = Setup::load(
        &pipeline(),
        &root().join("models"),
        env!("SITECAP_GIT_COMMIT"),
    )
    .expect("setup");
    let site = monitor::source::site_of(session).expect("site");
    let mut changes = Vec::new();
    let mut on_change = |c: &VerdictChange| changes.push(c.clone());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let runs = pool.install(|| {
        let mut m = Monitor::new(setup, Some(site), Some(out.to_path_buf()), &mut on_change);
        monitor::watch(&rx, capacity, &mut m).expect("monitor");
        m.runs
    });
    (runs, changes)
}

fn bytes(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn assert_live_equals_offline(
    session: &Path,
    tmp: &Path,
    capacity: usize,
    threads: usize,
) -> SegmentRun {
    let want = offline(session, &tmp.join(format!("offline-{capacity}-{threads}")));
    let (runs, _) = live(
        session,
        &tmp.join(format!("live-{capacity}-{threads}")),
        capacity,
        threads,
    );
    assert_eq!(runs.len(), 1, "one segment, one run: {runs:?}");
    let run = runs.into_iter().next().expect("run");
    assert_eq!(run.run.file_name(), want.file_name(), "the same run id");
    assert!(
        bytes(&run.run) == bytes(&want),
        "{} is byte for byte {}",
        run.run.display(),
        want.display()
    );
    run
}

#[test]
fn a_live_run_of_one_camera_equals_the_offline_replay_at_one_and_two_threads() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = x264_clip(tmp.path(), "cam.mp4", 60);
    let session = ingest(&site_file(), &[s(&clip)], &tmp.path().join("s"));
    for threads in [1, 2] {
        let run = assert_live_equals_offline(&session, tmp.path(), 1 << 20, threads);
        assert!(run.live, "made live, not replayed: {run:?}");
    }
}

#[test]
fn a_live_run_of_two_cameras_writes_their_frames_in_the_offline_order() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = x264_clip(tmp.path(), "a.mp4", 50);
    let b = x264_clip(tmp.path(), "b.mp4", 37);
    let site = two_camera_site(tmp.path());
    let (a, b) = (format!("cctv1={}", s(&a)), format!("uav1={}", s(&b)));
    let session = ingest(&site, &[&a, &b], &tmp.path().join("s"));
    let run = assert_live_equals_offline(&session, tmp.path(), 1 << 20, 2);
    assert!(run.live, "made live: {run:?}");
}

#[test]
fn an_overflowing_feed_says_so_and_the_segment_is_replayed_from_its_file() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = x264_clip(tmp.path(), "cam.mp4", 40);
    let session = ingest(&site_file(), &[s(&clip)], &tmp.path().join("s"));
    let run = assert_live_equals_offline(&session, tmp.path(), 8, 1);
    assert!(!run.live, "not live: {run:?}");
    let why = run.replayed_because.expect("a reason");
    assert!(
        why.contains("fell behind") && why.contains("rejected"),
        "{why}"
    );
}

#[test]
fn the_command_plays_a_session_at_its_rate_and_writes_the_offline_run() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = x264_clip(tmp.path(), "cam.mp4", 25);
    let session = ingest(&site_file(), &[s(&clip)], &tmp.path().join("s"));
    let want = offline(&session, &tmp.path().join("offline"));
    let out = tmp.path().join("live");
    let started = std::time::Instant::now();
    let o = run(&[
        "monitor",
        "--pipeline",
        s(&pipeline()),
        "--source",
        s(&session),
        "--realtime",
        "--runs",
        s(&out),
    ]);
    assert!(o.status.success(), "monitor: {}", stderr(&o));
    // 25 frames at 25 fps: about a second of units.
    assert!(
        started.elapsed().as_secs_f64() > 0.9,
        "played at its own rate"
    );
    for line in stdout(&o).lines() {
        let c: VerdictChange = serde_json::from_str(line).expect("each stdout line is a change");
        assert_eq!(c.camera, "cctv1");
    }
    let err = stderr(&o);
    assert!(err.contains("(live)"), "{err}");
    let got = out.join(want.file_name().expect("name"));
    assert!(
        bytes(&got) == bytes(&want),
        "the command's run is the offline run"
    );
    // A bad URL is a usage error (clap's exit 2) naming the fix.
    let bad = run(&[
        "monitor",
        "--pipeline",
        s(&pipeline()),
        "--source",
        s(&session),
        "--alert-url",
        "https://x/",
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(stderr(&bad).contains("only http://"), "{}", stderr(&bad));
    fails(
        &[
            "monitor",
            "--pipeline",
            s(&pipeline()),
            "--source",
            s(&tmp.path().join("none.mcap")),
        ],
        &["none.mcap", "cannot read"],
    );
}
