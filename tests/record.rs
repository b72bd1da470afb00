//! `sitecap record` against a real RTSP server: GStreamer's (scripts/rtsp-server.py on
//! Debian's python3-gi), serving ffmpeg-made H.264 clips in a loop on 127.0.0.1. Segments
//! are checked with `sitecap inspect`, the PyPI mcap reader and a direct MCAP read; faults
//! are real (the server killed and restarted, signals, kill -9, a full tmpfs).

mod common;
use common::rtsp::*;
use common::*;
use prost::Message;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn site(dir: &Path) -> PathBuf {
    two_camera_site(dir)
}

fn record(site: &Path, out: &Path, segment: &str, cams: &[String]) -> Child {
    sitecap()
        .args([
            "record",
            "--site",
            s(site),
            "--out",
            s(out),
            "--segment",
            segment,
        ])
        .args(cams)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sitecap record")
}

/// A segment as a reader sees it.
struct Seg {
    path: PathBuf,
    meta: serde_json::Value,
    /// (topic, log_time, data) of every message, in file order.
    messages: Vec<(String, u64, Vec<u8>)>,
}

impl Seg {
    fn read(path: &Path) -> Seg {
        let bytes = std::fs::read(path).expect("segment");
        let mut messages = Vec::new();
        for m in mcap::MessageStream::new(&bytes).expect("mcap") {
            let m = m.expect("message");
            messages.push((m.channel.topic.clone(), m.log_time, m.data.into_owned()));
        }
        Seg {
            path: path.to_path_buf(),
            meta: inspect(path),
            messages,
        }
    }

    fn metadata(&self, name: &str) -> &serde_json::Value {
        self.meta["metadata"]
            .as_array()
            .expect("metadata")
            .iter()
            .find(|m| m["name"] == name)
            .map(|m| &m["entries"])
            .unwrap_or_else(|| panic!("{}: no {name} metadata", self.path.display()))
    }

    fn entry(&self, name: &str, key: &str) -> String {
        self.metadata(name)[key].as_str().unwrap_or("").to_string()
    }

    fn units(&self, cam: &str) -> Vec<(u64, Vec<u8>)> {
        let topic = format!("/cam/{cam}/video");
        self.messages
            .iter()
            .filter(|(t, _, _)| *t == topic)
            .map(|(_, time, data)| {
                let v = schemas::foxglove_types::CompressedVideo::decode(data.as_slice())
                    .expect("CompressedVideo");
                let stamp = v
                    .timestamp
                    .map(|t| t.sec() as u64 * 1_000_000_000 + t.nsec() as u64);
                assert_eq!(stamp, Some(*time), "timestamp equals log_time");
                assert_eq!(v.format, "h264");
                (*time, v.data.to_vec())
            })
            .collect()
    }

    fn gaps(&self, cam: &str) -> Vec<schemas::proto::RecordingGap> {
        let topic = format!("/cam/{cam}/gap");
        self.messages
            .iter()
            .filter(|(t, _, _)| *t == topic)
            .map(|(_, _, d)| schemas::proto::RecordingGap::decode(d.as_slice()).expect("gap"))
            .collect()
    }
}

/// An IDR with its SPS and PPS, in Annex B: a unit a decoder can start at.
fn starts_decodable(unit: &[u8]) -> bool {
    let types: Vec<u8> = unit
        .windows(4)
        .filter(|w| w[..3] == [0, 0, 1])
        .map(|w| w[3] & 0x1f)
        .collect();
    types.contains(&7) && types.contains(&8) && types.contains(&5)
}

/// The closed segments in `out`, walked along the chain from index 0.
fn chain(out: &Path) -> Vec<Seg> {
    let mut segs: Vec<Seg> = listing(out)
        .iter()
        .filter(|n| n.ends_with(".mcap"))
        .map(|n| Seg::read(&out.join(n)))
        .collect();
    segs.sort_by_key(|s| {
        s.entry("sitecap.segment", "segment_index")
            .parse::<u64>()
            .expect("index")
    });
    let recording = segs[0].entry("sitecap.segment", "recording_id");
    let mut previous = String::new();
    for (i, seg) in segs.iter().enumerate() {
        let id = seg.meta["session_id"].as_str().expect("id").to_string();
        assert_eq!(seg.meta["layer"], "session");
        assert_eq!(sha256(&seg.path), id, "named by its sha256");
        assert_eq!(seg.entry("sitecap.segment", "segment_index"), i.to_string());
        assert_eq!(seg.entry("sitecap.segment", "recording_id"), recording);
        assert_eq!(seg.entry("sitecap.segment", "previous_segment"), previous);
        previous = id;
    }
    segs
}

#[test]
fn two_cameras_rotate_into_a_chain_of_self_contained_segments() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let server = Server::start(free_port(), &[]);
    let out = tmp.path().join("rec");
    let cams = [
        format!("cctv1={}", server.url("")),
        format!("uav1={}", server.url("")),
    ];
    let child = record(&site(tmp.path()), &out, "2s", &cams);
    std::thread::sleep(Duration::from_secs(8));
    signal(&child, "-INT");
    let (ok, stdout, stderr) = finish(child);
    assert!(ok, "record failed: {stderr}");
    let segs = chain(&out);
    assert!(segs.len() >= 3, "{} segments: {stderr}", segs.len());
    assert_eq!(stdout.lines().count(), segs.len(), "one path per segment");
    for seg in &segs {
        for cam in ["cctv1", "uav1"] {
            let units = seg.units(cam);
            assert!(!units.is_empty(), "{} has no {cam}", seg.path.display());
            assert!(
                starts_decodable(&units[0].1),
                "{cam} starts on a keyframe with SPS/PPS"
            );
        }
    }
    // The cut: after boundary B, each camera's first unit in the next segment is its first
    // keyframe at or after B, and everything before it stayed behind.
    for pair in segs.windows(2) {
        let boundary: u64 = pair[1]
            .entry("sitecap.segment", "start_ns")
            .parse()
            .expect("start");
        for cam in ["cctv1", "uav1"] {
            let (before, after) = (pair[0].units(cam), pair[1].units(cam));
            assert!(after[0].0 >= boundary);
            let late_keys = before
                .iter()
                .filter(|(t, d)| *t >= boundary && starts_decodable(d));
            assert_eq!(
                late_keys.count(),
                0,
                "{cam}: a keyframe after the boundary stayed behind"
            );
        }
    }
    let last = segs.last().expect("segment");
    assert!(last
        .entry("sitecap.segment.close", "closed_because")
        .contains("SIGINT"));
    // The independent reader decodes every message of every segment.
    if let Some(py) = python() {
        for seg in &segs {
            let o = python_script(&py, "read_session.py", &[s(&seg.path)]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        }
    }
    // inspect names the chain.
    let text = ok_text(&["inspect", s(&segs[1].path)]);
    assert!(
        text.contains("recording:") && text.contains("previous"),
        "{text}"
    );
}

fn ok_text(args: &[&str]) -> String {
    let o = run(args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stdout(&o)
}

#[test]
fn a_restarted_server_leaves_a_gap_record_and_the_other_camera_records_on() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let (pa, pb) = (free_port(), free_port());
    let a = Server::start(pa, &[]);
    let b = Server::start(pb, &[]);
    let out = tmp.path().join("rec");
    let cams = [
        format!("cctv1={}", a.url("")),
        format!("uav1={}", b.url("")),
    ];
    let child = record(&site(tmp.path()), &out, "4s", &cams);
    std::thread::sleep(Duration::from_secs(4));
    a.kill();
    std::thread::sleep(Duration::from_secs(3));
    let _a = Server::start(pa, &[]);
    std::thread::sleep(Duration::from_secs(5));
    signal(&child, "-TERM");
    let (ok, _, stderr) = finish(child);
    assert!(ok, "record failed: {stderr}");
    let segs = chain(&out);
    let gaps: Vec<_> = segs.iter().flat_map(|s| s.gaps("cctv1")).collect();
    assert_eq!(gaps.len(), 1, "one gap: {gaps:?}\n{stderr}");
    let gap = &gaps[0];
    let secs = (gap.end_ns - gap.start_ns) as f64 / 1e9;
    assert!((2.0..8.0).contains(&secs), "gap of {secs} s");
    assert!(gap.reason.contains("reconnected"), "{}", gap.reason);
    assert!(segs.iter().all(|s| s.gaps("uav1").is_empty()));
    let a_units: Vec<u64> = segs
        .iter()
        .flat_map(|s| s.units("cctv1"))
        .map(|u| u.0)
        .collect();
    assert!(
        a_units.iter().any(|t| *t >= gap.end_ns),
        "cctv1 recorded after the gap"
    );
    assert!(a_units
        .iter()
        .all(|t| *t <= gap.start_ns || *t >= gap.end_ns));
    // The other camera never stopped: its units span the whole gap at 25 fps.
    let b_units: Vec<u64> = segs
        .iter()
        .flat_map(|s| s.units("uav1"))
        .map(|u| u.0)
        .collect();
    let during = b_units
        .iter()
        .filter(|t| (gap.start_ns..gap.end_ns).contains(t))
        .count();
    assert!(
        during as f64 >= secs * 25.0 * 0.8,
        "uav1 had {during} units in the gap"
    );
    let last = segs.last().expect("segment");
    assert!(last
        .entry("sitecap.segment.close", "closed_because")
        .contains("SIGTERM"));
}

#[test]
fn kill_9_leaves_a_partial_segment_that_recover_makes_valid() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let server = Server::start(free_port(), &[]);
    let out = tmp.path().join("rec");
    let child = record(
        &site(tmp.path()),
        &out,
        "10m",
        &[format!("cctv1={}", server.url(""))],
    );
    std::thread::sleep(Duration::from_secs(7));
    signal(&child, "-KILL");
    let _ = finish(child);
    let partial = listing(&out)
        .into_iter()
        .find(|n| n.ends_with(".partial"))
        .map(|n| out.join(n))
        .expect("a partial segment");
    let fixed = tmp.path().join("fixed.mcap");
    ok_text(&["recover", s(&partial), "--out", s(&fixed)]);
    let seg = Seg::read(&fixed);
    assert_eq!(seg.meta["layer"], "session");
    assert_eq!(seg.entry("sitecap.segment", "segment_index"), "0");
    let units = seg.units("cctv1");
    assert!(units.len() > 25, "{} units recovered", units.len());
    assert!(starts_decodable(&units[0].1));
    if let Some(py) = python() {
        let o = python_script(&py, "read_session.py", &[s(&fixed)]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
}

#[test]
fn bad_cameras_fail_with_an_error_naming_the_camera() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let server = Server::start(free_port(), &["--user", "op", "--password", "s3cret"]);
    let site = site(tmp.path());
    let out = tmp.path().join("rec");
    let fails = |cam: String, needles: &[&str]| {
        let (ok, _, stderr) = finish(record(&site, &out, "10m", &[cam]));
        assert!(!ok, "should fail");
        for n in needles {
            assert!(stderr.contains(n), "{n:?} not in: {stderr}");
        }
    };
    fails(
        format!("cctv1={}", server.url("op:wrong@")),
        &["camera cctv1", "credentials"],
    );
    fails(
        format!("uav1=rtsp://127.0.0.1:{}/cam", free_port()),
        &["camera uav1", "unreachable"],
    );
    fails(
        format!("cctv1=rtsp://op:s3cret@127.0.0.1:{}/mjpeg", server.port),
        &["camera cctv1", "unsupported codec", "jpeg"],
    );
    assert!(
        listing(&out).iter().all(|n| !n.ends_with(".mcap")),
        "nothing written"
    );
    // The right credentials record.
    let child = record(
        &site,
        &out,
        "10m",
        &[format!("cctv1={}", server.url("op:s3cret@"))],
    );
    std::thread::sleep(Duration::from_secs(3));
    signal(&child, "-INT");
    let (ok, _, stderr) = finish(child);
    assert!(ok, "{stderr}");
    let segs = chain(&out);
    assert!(!segs[0].units("cctv1").is_empty());
    let source = segs[0].entry("sitecap.sources", "cctv1.path");
    assert!(
        !source.contains("s3cret"),
        "credentials never recorded: {source}"
    );
}

#[test]
fn a_file_camera_plays_in_real_time_with_the_units_file_ingest_keeps() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("rec");
    let started = Instant::now();
    let child = record(
        &site(tmp.path()),
        &out,
        "10m",
        &[format!("cctv1={}", clip().display())],
    );
    let (ok, _, stderr) = finish(child);
    let took = started.elapsed().as_secs_f64();
    assert!(ok, "{stderr}");
    assert!(took >= 3.9, "a 4 s clip played in {took:.2} s");
    let segs = chain(&out);
    assert_eq!(segs.len(), 1);
    let recorded = segs[0].units("cctv1");
    let span = (recorded.last().expect("unit").0 - recorded[0].0) as f64 / 1e9;
    assert!((span - 3.96).abs() < 1e-6, "span {span}");
    // The same bytes as file ingest keeps of the same file.
    let ingested = ok_text(&[
        "ingest",
        "--site",
        s(&site(tmp.path())),
        "--out",
        s(&tmp.path().join("ing")),
        &format!("cctv1={}", clip().display()),
    ]);
    let session = Seg::read(Path::new(ingested.lines().last().expect("path")));
    let a: Vec<Vec<u8>> = recorded.into_iter().map(|u| u.1).collect();
    let b: Vec<Vec<u8>> = session.units("cctv1").into_iter().map(|u| u.1).collect();
    assert_eq!(a.len(), 100);
    assert!(a == b, "recorded units differ from ingested ones");
}

#[test]
fn a_full_disk_stops_with_the_reason_and_keeps_earlier_segments_intact() {
    if !server_available() {
        return;
    }
    let uid = Command::new("id").arg("-u").output().expect("id");
    if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
        eprintln!("skipping: mounting a small tmpfs needs root");
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let disk = tmp.path().join("disk");
    std::fs::create_dir_all(&disk).expect("mkdir");
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=7m", "tmpfs", s(&disk)])
        .status()
        .expect("mount");
    assert!(mounted.success(), "mount -t tmpfs failed as root");
    struct Unmount(PathBuf);
    impl Drop for Unmount {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let _unmount = Unmount(disk.clone());
    let server = Server::start(free_port(), &[]);
    let child = record(
        &site(tmp.path()),
        &disk,
        "2s",
        &[format!("cctv1={}", server.url(""))],
    );
    let (ok, _, stderr) = finish(child);
    assert!(!ok, "a full disk must fail");
    assert!(stderr.contains("No space left on device"), "{stderr}");
    assert!(
        stderr.contains("earlier segment(s) are complete"),
        "{stderr}"
    );
    let names = listing(&disk);
    assert!(
        names.iter().all(|n| !n.ends_with(".partial")),
        "partial removed: {names:?}"
    );
    let segs = chain(&disk);
    assert!(!segs.is_empty(), "earlier segments kept");
    for seg in &segs {
        assert!(starts_decodable(&seg.units("cctv1")[0].1));
    }
}

#[test]
#[ignore = "needs ../shared/data (the site clip test.mp4)"]
fn the_site_clip_is_recorded_from_the_server_with_its_size_and_keyframes() {
    assert!(server_available(), "GStreamer's RTSP server is missing");
    let clip = shared_data("construction/ppe_yolo/tests/videos/test.mp4");
    let tmp = tempfile::tempdir().expect("tmp");
    let port = free_port();
    let server = Server::serve(port, &["--mount", &format!("site={}", clip.display())]);
    let out = tmp.path().join("rec");
    let url = format!("rtsp://127.0.0.1:{}/site", server.port);
    let rec = record(&site(tmp.path()), &out, "10m", &[format!("cctv1={url}")]);
    std::thread::sleep(Duration::from_secs(6));
    signal(&rec, "-INT");
    let (ok, _, stderr) = finish(rec);
    assert!(ok, "{stderr}");
    let segs = chain(&out);
    let units = segs[0].units("cctv1");
    assert!(units.len() > 100, "{} units", units.len());
    assert!(starts_decodable(&units[0].1));
    assert_eq!(segs[0].entry("sitecap.video.cctv1", "width"), "640");
    assert_eq!(segs[0].entry("sitecap.video.cctv1", "height"), "352");
}
