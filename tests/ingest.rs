//! End-to-end tests of `sitecap ingest`: real videos and real image folders into session
//! files, read back with `inspect`; and every kind of bad input refused cleanly.

mod common;
use common::*;
use std::path::Path;

#[test]
fn a_real_video_becomes_a_session_named_by_its_hash() {
    let Some(video) = vtest_avi() else { return };
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("sessions");
    let stdout = ok(&[
        "ingest",
        "--site",
        s(&site_file()),
        "--out",
        s(&out),
        s(&video),
    ]);
    let path = Path::new(stdout.lines().last().expect("a last line")).to_path_buf();
    assert!(
        path.is_file(),
        "last line of stdout is the session file: {stdout}"
    );
    let id = sha256(&path);
    assert_eq!(
        path.file_name().and_then(|n| n.to_str()),
        Some(format!("{id}.mcap").as_str())
    );

    let r = inspect(&path);
    assert_eq!(r["layer"], "session");
    assert_eq!(r["session_id"], id.as_str());
    let topics = r["topics"].as_array().expect("topics");
    let image = topics
        .iter()
        .find(|t| t["topic"] == "/cam/cctv1/image")
        .expect("image topic");
    assert_eq!(image["schema"], "foxglove.CompressedImage");
    assert_eq!(image["encoding"], "protobuf");
    assert_eq!(image["message_count"], 795, "vtest.avi has 795 frames");
    // 10 fps from the container: 794 intervals of 100 ms, starting at the site file's start.
    let start = 1_777_881_600_000_000_000u64;
    assert_eq!(image["first_ns"].as_u64(), Some(start));
    assert_eq!(image["last_ns"].as_u64(), Some(start + 79_400_000_000));
    assert!(topics
        .iter()
        .any(|t| t["topic"] == "/session/info" && t["schema"] == "sitecap.SessionInfo"));
    assert!(topics.iter().any(|t| t["topic"] == "/session/sources"));
    let sources = r["metadata"]
        .as_array()
        .expect("metadata")
        .iter()
        .find(|m| m["name"] == "sitecap.sources")
        .expect("sources record");
    assert_eq!(sources["entries"]["cctv1.sha256"], sha256(&video).as_str());
    assert!(
        r["compression"]["zstd"].as_u64().unwrap_or(0) > 0,
        "zstd chunks"
    );
}

#[test]
fn the_same_input_gives_the_same_session_and_is_never_overwritten() {
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = tmp.path().join("frames");
    make_frames(&frames, 12, 160, 120, "jpg");
    let out = tmp.path().join("s");
    let site = site_file();
    let args = [
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&out),
        "--fps",
        "5",
        s(&frames),
    ];
    let first = ok(&args);
    let path = first.lines().last().expect("path").to_string();
    let before = sha256(Path::new(&path));
    // A second ingest of the same input would write the same file: refused, nothing changed.
    fails(&args, &["already archived", &path]);
    assert_eq!(sha256(Path::new(&path)), before);
    assert_eq!(
        listing(&out).len(),
        1,
        "no partial file left: {:?}",
        listing(&out)
    );
    // --skip-existing accepts the archived copy.
    let mut skip = args.to_vec();
    skip.insert(1, "--skip-existing");
    assert_eq!(ok(&skip).lines().last(), Some(path.as_str()));
    // Into another directory: byte-identical, so the same session id.
    let other = tmp.path().join("t");
    let second = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&other),
        "--fps",
        "5",
        s(&frames),
    ]);
    assert_eq!(
        sha256(Path::new(second.lines().last().expect("path"))),
        before
    );
}

#[test]
fn image_folders_are_kept_byte_for_byte_in_natural_order_with_their_times() {
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = tmp.path().join("frames");
    let files = make_frames(&frames, 11, 96, 64, "png");
    let times: String = (0..11)
        .map(|i| {
            format!(
                "frame{} {}\n",
                i + 1,
                0.25 * i as f64 + 0.125 * (i % 2) as f64
            )
        })
        .collect();
    // Names in the timestamps file carry the extension.
    let times = times
        .lines()
        .map(|l| l.replacen(' ', ".png ", 1))
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(frames.join("timestamps.txt"), times).expect("write");
    let out = tmp.path().join("s");
    let path = ok(&[
        "ingest",
        "--site",
        s(&site_file()),
        "--out",
        s(&out),
        s(&frames),
    ]);
    let path = Path::new(path.lines().last().expect("path")).to_path_buf();

    // Read the frames back with the mcap crate and compare with the files.
    let bytes = std::fs::read(&path).expect("read");
    let mut got = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let m = m.expect("message");
        if m.channel.topic == "/cam/cctv1/image" {
            let img = <foxglove_image::CompressedImage as prost::Message>::decode(&m.data[..])
                .expect("decodes");
            assert_eq!(img.format, "png");
            got.push((m.log_time, img.data));
        }
    }
    assert_eq!(got.len(), 11);
    let start = 1_777_881_600_000_000_000u64;
    for (i, (t, data)) in got.iter().enumerate() {
        assert_eq!(
            data.as_slice(),
            std::fs::read(&files[i]).expect("frame").as_slice(),
            "frame {i} byte for byte"
        );
        let want = start + ((0.25 * i as f64 + 0.125 * (i % 2) as f64) * 1e9).round() as u64;
        assert_eq!(*t, want, "frame {i} time");
    }
    let r = inspect(&path);
    assert_eq!(
        r["attachment_count"], 1,
        "the folder's sha256 manifest is attached"
    );
}

/// The CompressedImage wire format, decoded independently of sitecap's own types.
mod foxglove_image {
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct CompressedImage {
        #[prost(string, tag = "4")]
        pub frame_id: String,
        #[prost(bytes = "vec", tag = "2")]
        pub data: Vec<u8>,
        #[prost(string, tag = "3")]
        pub format: String,
    }
}

#[test]
fn several_cameras_merge_into_one_session_in_time_order() {
    let tmp = tempfile::tempdir().expect("tmp");
    let a = tmp.path().join("a");
    let b = tmp.path().join("b");
    make_frames(&a, 6, 80, 60, "jpg");
    make_frames(&b, 4, 160, 120, "jpg");
    let site = two_camera_site(tmp.path());
    let out = tmp.path().join("s");
    let cam_b = format!("uav1={}", s(&b));
    let path = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&out),
        "--fps",
        "4",
        s(&a),
        &cam_b,
    ]);
    let path = Path::new(path.lines().last().expect("path")).to_path_buf();
    let r = inspect(&path);
    let count = |topic: &str| {
        r["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .find(|t| t["topic"] == topic)
            .map(|t| t["message_count"].clone())
    };
    assert_eq!(count("/cam/cctv1/image"), Some(6.into()));
    assert_eq!(count("/cam/uav1/image"), Some(4.into()));
    assert_eq!(
        count("/cam/uav1/calibration"),
        Some(1.into()),
        "intrinsics become foxglove.CameraCalibration"
    );
    let bytes = std::fs::read(&path).expect("read");
    let times: Vec<u64> = mcap::MessageStream::new(&bytes)
        .expect("stream")
        .filter_map(|m| m.ok())
        .filter(|m| m.channel.topic.ends_with("/image"))
        .map(|m| m.log_time)
        .collect();
    assert!(
        times.windows(2).all(|w| w[0] <= w[1]),
        "frames in time order: {times:?}"
    );
}

#[test]
fn bad_inputs_fail_cleanly_and_leave_nothing() {
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("out");
    std::fs::create_dir_all(&out).expect("mkdir");
    let site = site_file();
    let good = tmp.path().join("good");
    make_frames(&good, 3, 64, 48, "jpg");
    let ingest = |input: &str, extra: &[&str], needles: &[&str]| {
        let mut args = vec!["ingest", "--site", s(&site), "--out", s(&out)];
        args.extend_from_slice(extra);
        args.push(input);
        fails(&args, needles);
        assert!(
            listing(&out).is_empty(),
            "nothing may be left in --out after {input}: {:?}",
            listing(&out)
        );
    };

    // Missing input.
    let missing = tmp.path().join("no-such-video.mp4");
    ingest(s(&missing), &[], &["no-such-video.mp4"]);
    // A file OpenCV cannot open as a video.
    let text = tmp.path().join("notes.mp4");
    std::fs::write(&text, "this is not a video").expect("write");
    ingest(s(&text), &[], &["notes.mp4", "OpenCV cannot open"]);
    // An empty folder.
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    ingest(s(&empty), &["--fps", "5"], &["empty", "no .jpg"]);
    // A folder without times.
    ingest(s(&good), &[], &["good", "--fps"]);
    // Frames of mixed sizes within one camera: the odd frame is named.
    let mixed = tmp.path().join("mixed");
    make_frames(&mixed, 4, 64, 48, "jpg");
    make_frames(&tmp.path().join("big"), 5, 80, 48, "jpg");
    std::fs::copy(tmp.path().join("big/frame5.jpg"), mixed.join("frame5.jpg")).expect("copy");
    ingest(
        s(&mixed),
        &["--fps", "5"],
        &["frame5.jpg", "80x48", "64x48"],
    );
    // A frame that is not an image.
    let broken = tmp.path().join("broken");
    make_frames(&broken, 2, 64, 48, "jpg");
    std::fs::write(broken.join("frame3.jpg"), "garbage").expect("write");
    ingest(
        s(&broken),
        &["--fps", "5"],
        &["frame3.jpg", "not a valid JPEG"],
    );
    // An unknown camera name.
    ingest(
        &format!("drone9={}", s(&good)),
        &["--fps", "5"],
        &["drone9", "not in the site file"],
    );

    // --out that is a file.
    let file_out = tmp.path().join("out.mcap");
    std::fs::write(&file_out, "x").expect("write");
    fails(
        &[
            "ingest",
            "--site",
            s(&site),
            "--out",
            s(&file_out),
            "--fps",
            "5",
            s(&good),
        ],
        &["out.mcap", "is a file"],
    );
    assert_eq!(std::fs::read(&file_out).expect("read"), b"x");
}

#[test]
fn bad_site_files_name_the_file_and_the_line() {
    let tmp = tempfile::tempdir().expect("tmp");
    let good = tmp.path().join("good");
    make_frames(&good, 2, 64, 48, "jpg");
    let out = tmp.path().join("out");
    let example = std::fs::read_to_string(site_file()).expect("example");
    let try_site = |name: &str, text: String, needles: &[&str]| {
        let p = tmp.path().join(name);
        std::fs::write(&p, text).expect("write");
        fails(
            &[
                "ingest",
                "--site",
                s(&p),
                "--out",
                s(&out),
                "--fps",
                "5",
                s(&good),
            ],
            needles,
        );
        assert!(listing(&out).is_empty());
    };
    try_site(
        "unknown.toml",
        example.replace("jpeg_quality = 90", "jpeg_quality = 90\nframerate = 10"),
        &["unknown.toml", "framerate", "line"],
    );
    try_site(
        "missing.toml",
        example.replace("id = \"opencv-sample-yard\"", ""),
        &["missing.toml", "id"],
    );
    try_site(
        "badkind.toml",
        example.replace("kind = \"cctv\"", "kind = \"webcam\""),
        &["badkind.toml", "webcam"],
    );
    fails(
        &[
            "ingest",
            "--site",
            "/no/such/site.toml",
            "--out",
            s(&out),
            s(&good),
        ],
        &["/no/such/site.toml"],
    );
}
