//! End-to-end tests of video passthrough: the camera's bitstream archived bit for bit
//! (checked against the ffmpeg CLI's own stream copy), exported back to MP4 (checked with
//! ffprobe), MJPEG kept byte for byte, other codecs re-encoded and recorded so, and every
//! kind of bad video refused or reported with nothing written under a final name.
//!
//! Inputs besides the real clips are made with the ffmpeg CLI (installed by the set-up
//! step) into temporary folders.

mod common;
use common::*;
use prost::Message;
use schemas::foxglove_types::{CompressedImage, CompressedVideo};
use schemas::reader::{scan_topics, Flow, Item};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The real site CCTV clip: H.264 Main, B-frames, 640x352, 886 frames, with AAC audio.
fn test_mp4() -> PathBuf {
    let p = root().join("../shared/data/construction/ppe_yolo/tests/videos/test.mp4");
    assert!(
        p.is_file(),
        "{} is absent: these tests need ../shared/data",
        p.display()
    );
    p
}

fn ffprobe(args: &[&str]) -> String {
    let o = Command::new("ffprobe")
        .args(["-v", "error"])
        .args(args)
        .output()
        .expect("ffprobe runs");
    assert!(
        o.status.success(),
        "ffprobe {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The source's elementary stream as `ffmpeg -c:v copy -bsf:v <codec>_mp4toannexb` writes it.
fn annexb(src: &Path, codec: &str, dir: &Path) -> Vec<u8> {
    let out = dir.join(format!("elementary.{codec}"));
    let (bsf, muxer) = match codec {
        "h264" => ("h264_mp4toannexb", "h264"),
        _ => ("hevc_mp4toannexb", "hevc"),
    };
    ffmpeg(&[
        "-i",
        s(src),
        "-map",
        "0:v:0",
        "-c:v",
        "copy",
        "-bsf:v",
        bsf,
        "-f",
        muxer,
        s(&out),
    ]);
    let data = std::fs::read(&out).expect("elementary stream");
    std::fs::remove_file(&out).expect("remove");
    data
}

/// A synthetic clip made by ffmpeg: `frames` frames of testsrc at 25 fps, `size`, encoded
/// with `codec_args` into `name` (the extension picks the container).
fn make_clip(dir: &Path, name: &str, size: &str, frames: u32, codec_args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let src = format!("testsrc2=size={size}:rate=25");
    let n = frames.to_string();
    let mut args = vec!["-f", "lavfi", "-i", src.as_str(), "-frames:v", n.as_str()];
    args.extend_from_slice(codec_args);
    args.push(s(&out));
    ffmpeg(&args);
    out
}

const X264: &[&str] = &[
    "-c:v", "libx264", "-g", "12", "-bf", "2", "-pix_fmt", "yuv420p",
];

fn ingest_session(input: &Path, out: &Path, extra: &[&str]) -> PathBuf {
    let site = site_file();
    let mut args = vec!["ingest", "--site", s(&site), "--out", s(out)];
    args.extend_from_slice(extra);
    args.push(s(input));
    let stdout = ok(&args);
    PathBuf::from(stdout.lines().last().expect("session path"))
}

/// Every message on `topic`, in file order: (log_time, payload).
fn messages(session: &Path, topic: &str) -> Vec<(u64, Vec<u8>)> {
    let file = std::fs::File::open(session).expect("open session");
    let mut out = Vec::new();
    scan_topics(std::io::BufReader::new(file), |_, item| {
        if let Item::Message {
            topic: t,
            header,
            data,
        } = item
        {
            if t == topic {
                out.push((header.log_time, data.to_vec()));
            }
        }
        Ok::<_, ()>(Flow::Continue)
    })
    .expect("scan")
    .expect("complete file");
    out
}

fn video_units(session: &Path, camera: &str) -> Vec<(u64, CompressedVideo)> {
    messages(session, &format!("/cam/{camera}/video"))
        .into_iter()
        .map(|(t, d)| (t, CompressedVideo::decode(&d[..]).expect("CompressedVideo")))
        .collect()
}

fn video_record(session: &Path, camera: &str) -> serde_json::Value {
    let r = inspect(session);
    r["metadata"]
        .as_array()
        .expect("metadata")
        .iter()
        .find(|m| m["name"] == format!("sitecap.video.{camera}"))
        .unwrap_or_else(|| panic!("no sitecap.video.{camera} record: {r}"))["entries"]
        .clone()
}

/// Presentation times in seconds as ffprobe prints them, sorted.
fn probe_pts(file: &Path) -> Vec<String> {
    let mut v: Vec<String> = ffprobe(&[
        "-select_streams",
        "v:0",
        "-show_entries",
        "packet=pts_time",
        "-of",
        "csv=p=0",
        s(file),
    ])
    .lines()
    .map(str::to_string)
    .collect();
    v.sort_by(|a, b| {
        a.parse::<f64>()
            .unwrap_or(0.0)
            .total_cmp(&b.parse::<f64>().unwrap_or(0.0))
    });
    v
}

fn starts_with_parameter_sets(codec: &str, data: &[u8]) -> bool {
    let types: Vec<u8> = data
        .windows(4)
        .enumerate()
        .filter(|(_, w)| w[..3] == [0, 0, 1])
        .map(|(i, _)| data[i + 3])
        .map(|b| {
            if codec == "h264" {
                b & 0x1f
            } else {
                (b >> 1) & 0x3f
            }
        })
        .collect();
    if codec == "h264" {
        types.contains(&7) && types.contains(&8)
    } else {
        types.contains(&32) && types.contains(&33) && types.contains(&34)
    }
}

/// The bit-exact check and the Foxglove rules, for any passthrough session.
fn assert_bit_exact(
    src: &Path,
    session: &Path,
    codec: &str,
    dir: &Path,
) -> Vec<(u64, CompressedVideo)> {
    let units = video_units(session, "cctv1");
    assert!(!units.is_empty(), "no video messages");
    let archived: Vec<u8> = units
        .iter()
        .flat_map(|(_, m)| m.data.iter().copied())
        .collect();
    let expected = annexb(src, codec, dir);
    assert_eq!(archived.len(), expected.len(), "elementary stream length");
    assert!(
        archived == expected,
        "the archived elementary stream differs from ffmpeg's stream copy"
    );
    let record = video_record(session, "cctv1");
    let keys: Vec<u64> = record["keyframes"]
        .as_str()
        .expect("keyframe index")
        .split(',')
        .map(|e| {
            e.split_once(':')
                .expect("index:time")
                .0
                .parse()
                .expect("index")
        })
        .collect();
    assert!(
        !keys.is_empty() && keys[0] == 0,
        "the first message is a keyframe: {keys:?}"
    );
    for (t, m) in &units {
        assert_eq!(m.format, codec);
        let stamp = m.timestamp.expect("timestamp");
        assert_eq!(
            u64::from(stamp.sec()) * 1_000_000_000 + u64::from(stamp.nsec()),
            *t,
            "timestamp == log_time"
        );
    }
    for k in &keys {
        let data = &units[*k as usize].1.data;
        assert!(
            starts_with_parameter_sets(codec, data),
            "keyframe message {k} carries its parameter sets"
        );
    }
    units
}

#[test]
#[ignore = "needs ../shared/data"]
fn the_site_clip_is_archived_bit_for_bit_at_the_size_of_its_video() {
    let src = test_mp4();
    let tmp = tempfile::tempdir().expect("tmp");
    let session = ingest_session(&src, &tmp.path().join("s"), &[]);
    let units = assert_bit_exact(&src, &session, "h264", tmp.path());
    assert_eq!(units.len(), 886, "test.mp4 has 886 frames");
    let ratio = std::fs::metadata(&session).expect("session").len() as f64
        / std::fs::metadata(&src).expect("src").len() as f64;
    assert!(
        ratio <= 1.05,
        "session / source = {ratio:.3}, the goal is <= 1.05"
    );
    // B-frames: decode order is not presentation order, and the times are ffprobe's.
    let times: Vec<u64> = units.iter().map(|(t, _)| *t).collect();
    assert!(
        times.windows(2).any(|w| w[1] < w[0]),
        "B-frames put presentation times out of decode order"
    );
    let mut sorted = times.clone();
    sorted.sort_unstable();
    let start = sorted[0];
    let src_pts: Vec<f64> = probe_pts(&src)
        .iter()
        .map(|p| p.parse().expect("pts"))
        .collect();
    let ours: Vec<f64> = sorted.iter().map(|t| (t - start) as f64 / 1e9).collect();
    assert_eq!(src_pts.len(), ours.len());
    for (a, b) in src_pts.iter().zip(&ours) {
        assert!(
            (a - b).abs() < 1e-6,
            "presentation time {b} against ffprobe's {a}"
        );
    }
    let record = video_record(&session, "cctv1");
    assert_eq!(record["stored"], "passthrough");
    assert_eq!(record["codec"], "h264");
    assert_eq!(record["profile"], "Main");
    assert_eq!(record["width"], "640");
    assert_eq!(record["source_sha256"], sha256(&src).as_str());
    assert_eq!(record["time_base"], "1/11800");
    let r = inspect(&session);
    let v = &r["videos"][0];
    assert_eq!(v["codec"], "h264");
    assert_eq!(v["frames"], 886);
    assert!(v["audio"]
        .as_str()
        .expect("audio")
        .contains("aac (not archived)"));
    let text = ok(&["inspect", s(&session)]);
    assert!(
        text.contains("sessions archive video only"),
        "inspect says audio is not archived:\n{text}"
    );
}

#[test]
#[ignore = "needs ../shared/data"]
fn export_video_gives_back_the_cameras_stream_with_its_times() {
    let src = test_mp4();
    let tmp = tempfile::tempdir().expect("tmp");
    let session = ingest_session(&src, &tmp.path().join("s"), &[]);
    let out = tmp.path().join("audit.mp4");
    let stdout = ok(&[
        "export-video",
        s(&session),
        "--camera",
        "cctv1",
        "--out",
        s(&out),
    ]);
    assert_eq!(stdout.lines().last(), Some(s(&out)));
    let probe = |f: &Path| {
        ffprobe(&[
            "-select_streams",
            "v:0",
            "-count_frames",
            "-show_entries",
            "stream=codec_name,profile,width,height,nb_read_frames",
            "-of",
            "default=nw=1",
            s(f),
        ])
    };
    assert_eq!(probe(&out), probe(&src));
    assert_eq!(probe_pts(&out), probe_pts(&src), "presentation times");
    assert!(
        annexb(&out, "h264", tmp.path()) == annexb(&src, "h264", tmp.path()),
        "elementary stream"
    );
    // Never over an existing file, and nothing half-written beside it.
    fails(
        &[
            "export-video",
            s(&session),
            "--camera",
            "cctv1",
            "--out",
            s(&out),
        ],
        &["already exists"],
    );
    assert_eq!(
        listing(tmp.path()),
        vec!["audit.mp4".to_string(), "s".to_string()]
    );
}

#[test]
fn h265_in_matroska_and_h264_in_mpeg_ts_pass_through_bit_for_bit() {
    let tmp = tempfile::tempdir().expect("tmp");
    let hevc = make_clip(
        tmp.path(),
        "cam.mkv",
        "320x240",
        40,
        &[
            "-c:v",
            "libx265",
            "-x265-params",
            "keyint=10:bframes=2:log-level=error",
            "-pix_fmt",
            "yuv420p",
        ],
    );
    let session = ingest_session(&hevc, &tmp.path().join("a"), &[]);
    let units = assert_bit_exact(&hevc, &session, "h265", tmp.path());
    assert_eq!(units.len(), 40);
    assert_eq!(
        video_record(&session, "cctv1")["container"],
        "matroska,webm"
    );
    let out = tmp.path().join("hevc.mp4");
    ok(&[
        "export-video",
        s(&session),
        "--camera",
        "cctv1",
        "--out",
        s(&out),
    ]);
    // The export's hvcC is rebuilt from the units hevc_mp4toannexb put before the first
    // picture (VPS, SPS, PPS and x265's SEI), so the round trip is bit for bit.
    assert!(
        annexb(&out, "h265", tmp.path()) == annexb(&hevc, "h265", tmp.path()),
        "the H.265 export's elementary stream equals the source's"
    );
    let probe = ffprobe(&[
        "-select_streams",
        "v:0",
        "-count_frames",
        "-show_entries",
        "stream=codec_name,nb_read_frames",
        "-of",
        "csv=p=0",
        s(&out),
    ]);
    assert_eq!(probe.trim(), "hevc,40");

    let ts = make_clip(tmp.path(), "cam.ts", "320x240", 30, X264);
    let session = ingest_session(&ts, &tmp.path().join("b"), &[]);
    assert_eq!(
        assert_bit_exact(&ts, &session, "h264", tmp.path()).len(),
        30
    );
    assert_eq!(video_record(&session, "cctv1")["container"], "mpegts");
}

#[test]
fn mjpeg_frames_are_kept_byte_for_byte() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = make_clip(
        tmp.path(),
        "cam.avi",
        "160x120",
        12,
        &["-c:v", "mjpeg", "-q:v", "3"],
    );
    let session = ingest_session(&clip, &tmp.path().join("s"), &[]);
    let frames = messages(&session, "/cam/cctv1/image");
    assert_eq!(frames.len(), 12);
    let jpegs = tmp.path().join("frames.mjpeg");
    ffmpeg(&["-i", s(&clip), "-c:v", "copy", "-f", "mjpeg", s(&jpegs)]);
    let archived: Vec<u8> = frames
        .iter()
        .flat_map(|(_, d)| {
            CompressedImage::decode(&d[..])
                .expect("CompressedImage")
                .data
                .to_vec()
        })
        .collect();
    assert!(
        archived == std::fs::read(&jpegs).expect("jpegs"),
        "MJPEG frames byte for byte"
    );
    assert_eq!(
        video_record(&session, "cctv1")["stored"],
        "mjpeg-passthrough"
    );
}

#[test]
fn other_codecs_are_reencoded_and_say_so() {
    let Some(avi) = vtest_avi() else { return };
    let tmp = tempfile::tempdir().expect("tmp");
    let session = ingest_session(&avi, &tmp.path().join("s"), &[]);
    assert_eq!(messages(&session, "/cam/cctv1/image").len(), 795);
    let record = video_record(&session, "cctv1");
    assert_eq!(record["stored"], "reencoded");
    assert_eq!(record["codec"], "msmpeg4v3");
    // Forcing passthrough on a codec that cannot be kept is refused, and nothing is written.
    let out = tmp.path().join("p");
    fails(
        &[
            "ingest",
            "--site",
            s(&site_file()),
            "--out",
            s(&out),
            "--video",
            "passthrough",
            s(&avi),
        ],
        &["vtest.avi", "msmpeg4v3", "--video auto"],
    );
    assert!(
        listing(&out).is_empty(),
        "nothing written: {:?}",
        listing(&out)
    );
    // --video reencode re-encodes an H.264 file too.
    let h264 = make_clip(tmp.path(), "cam.mp4", "160x120", 10, X264);
    let session = ingest_session(&h264, &tmp.path().join("r"), &["--video", "reencode"]);
    assert_eq!(messages(&session, "/cam/cctv1/image").len(), 10);
    assert!(messages(&session, "/cam/cctv1/video").is_empty());
    assert_eq!(video_record(&session, "cctv1")["stored"], "reencoded");
}

fn refused(input: &Path, dir: &Path, needles: &[&str]) {
    let out = dir.join("refused");
    fails(
        &[
            "ingest",
            "--site",
            s(&site_file()),
            "--out",
            s(&out),
            s(input),
        ],
        needles,
    );
    assert!(
        listing(&out).is_empty(),
        "nothing written: {:?}",
        listing(&out)
    );
}

#[test]
fn a_truncated_mp4_without_its_moov_box_is_refused() {
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = make_clip(tmp.path(), "cut.mp4", "160x120", 50, X264);
    let bytes = std::fs::read(&clip).expect("clip");
    // The recorder writes moov last: cut there, it is gone.
    std::fs::write(&clip, &bytes[..bytes.len() * 2 / 3]).expect("truncate");
    refused(&clip, tmp.path(), &["cut.mp4", "without its moov box"]);
}

#[test]
fn a_truncated_mp4_with_its_index_keeps_the_complete_frames() {
    let tmp = tempfile::tempdir().expect("tmp");
    let mut args = X264.to_vec();
    args.extend_from_slice(&["-movflags", "+faststart"]);
    let clip = make_clip(tmp.path(), "short.mp4", "160x120", 50, &args);
    let bytes = std::fs::read(&clip).expect("clip");
    std::fs::write(&clip, &bytes[..bytes.len() * 3 / 4]).expect("truncate");
    let o = run(&[
        "ingest",
        "--site",
        s(&site_file()),
        "--out",
        s(&tmp.path().join("s")),
        s(&clip),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("truncated") && err.contains("of the 50 frames"),
        "the loss is reported:\n{err}"
    );
    let session = PathBuf::from(stdout(&o).lines().last().expect("path"));
    let n = video_units(&session, "cctv1").len();
    assert!(n > 10 && n < 50, "the complete frames are archived: {n}");
    let record = video_record(&session, "cctv1");
    assert!(record["truncated"]
        .as_str()
        .expect("truncated note")
        .contains("are missing"));
}

#[test]
fn timestamps_that_go_backwards_are_refused() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = make_clip(tmp.path(), "a.ts", "160x120", 20, X264);
    let joined = tmp.path().join("joined.ts");
    let mut bytes = std::fs::read(&a).expect("a");
    bytes.extend(std::fs::read(&a).expect("a"));
    std::fs::write(&joined, bytes).expect("join");
    refused(
        &joined,
        tmp.path(),
        &["joined.ts", "timestamps go backwards", "split the file"],
    );
}

#[test]
fn a_stream_whose_parameters_change_mid_file_is_refused() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = make_clip(tmp.path(), "a.ts", "160x120", 20, X264);
    let mut later = X264.to_vec();
    later.extend_from_slice(&["-output_ts_offset", "10"]);
    let b = make_clip(tmp.path(), "b.ts", "320x240", 20, &later);
    let joined = tmp.path().join("changes.ts");
    let mut bytes = std::fs::read(&a).expect("a");
    bytes.extend(std::fs::read(&b).expect("b"));
    std::fs::write(&joined, bytes).expect("join");
    refused(
        &joined,
        tmp.path(),
        &["changes.ts", "parameters (SPS/PPS) change mid-file"],
    );
}

#[test]
fn ten_bit_and_422_streams_are_refused_at_ingest() {
    let tmp = tempfile::tempdir().expect("tmp");
    let deep = make_clip(
        tmp.path(),
        "deep.mp4",
        "160x120",
        5,
        &["-c:v", "libx264", "-pix_fmt", "yuv420p10le"],
    );
    refused(
        &deep,
        tmp.path(),
        &["deep.mp4", "10-bit", "8-bit 4:2:0", "--video reencode"],
    );
    let wide = make_clip(
        tmp.path(),
        "wide.mp4",
        "160x120",
        5,
        &["-c:v", "libx264", "-pix_fmt", "yuv422p"],
    );
    refused(&wide, tmp.path(), &["wide.mp4", "4:2:2", "8-bit 4:2:0"]);
}
