//! Replay of sessions that keep the camera's own video: the access units decoded group of
//! pictures by group of pictures into exactly the pictures the ffmpeg CLI decodes (compared
//! frame by frame by hash at the session reader, which is what the engine is fed), the run
//! the same byte for byte at one and two threads, the decoder named in the provenance, and a
//! corrupt NAL unit recorded as that frame's failure. Clips are made with the ffmpeg CLI
//! (libx264, fixed settings) into temporary folders; the site clip and vtest.avi are real.

mod common;
use common::*;
use opencv::prelude::MatTraitConstManual;
use prost::Message;
use replay::session::Event;
use replay::Image;
use schemas::reader::{scan_topics, Flow, Item};
use sha2::{Digest, Sha256};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// 60 frames of testsrc2, 320x240 at 25 fps, libx264 single-threaded with B-frames and a
/// keyframe every 12 frames (`bf` B-frames at most).
fn x264_clip(dir: &Path, bf: u32) -> PathBuf {
    let out = dir.join(format!("cam-bf{bf}.mp4"));
    let bf = bf.to_string();
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=320x240:rate=25",
        "-frames:v",
        "60",
        "-c:v",
        "libx264",
        "-threads",
        "1",
        "-g",
        "12",
        "-bf",
        &bf,
        "-pix_fmt",
        "yuv420p",
        s(&out),
    ]);
    out
}

fn ingest(input: &Path, out: &Path) -> PathBuf {
    ingest_with(input, out, &[])
}

fn ingest_with(input: &Path, out: &Path, extra: &[&str]) -> PathBuf {
    let site = site_file();
    let mut args = vec!["ingest", "--site", s(&site), "--out", s(out)];
    args.extend_from_slice(extra);
    args.push(s(input));
    let o = ok(&args);
    PathBuf::from(o.lines().last().expect("session path"))
}

/// `sitecap replay --json` with RAYON_NUM_THREADS=`threads`: the run's JSON line.
fn replay_threads(session: &Path, out: &Path, threads: usize) -> serde_json::Value {
    let pipeline = root().join("examples/pipeline-v1.toml");
    let o = sitecap()
        .env("RAYON_NUM_THREADS", threads.to_string())
        .args(replay_args(s(session), s(&pipeline), s(out), &["--json"]))
        .output()
        .expect("sitecap runs");
    assert!(o.status.success(), "replay: {}", stderr(&o));
    let out = stdout(&o);
    let line = out.lines().find(|l| l.starts_with('{')).expect("json line");
    serde_json::from_str(line).expect("json")
}

/// Every frame the session reader hands the engine: (time, sha256 of the BGR pixels or the
/// failure's reason).
fn reader_frames(session: &Path) -> Vec<(u64, Result<String, String>)> {
    let mut out = Vec::new();
    let pool = replay::FramePool::new();
    let hash =
        |m: &opencv::core::Mat| hex::encode(Sha256::digest(m.data_bytes().expect("continuous")));
    replay::session::read(session, None, |e| {
        if let Event::Frames { frames, .. } = e {
            for f in frames {
                let pixels = match &f.image {
                    Image::Failed(why) => Err(why.clone()),
                    // Converted as the engine converts it when it prepares the frame.
                    Image::Picture(p) => pool.bgr_of(p).map(|m| hash(&m)),
                    image => image
                        .pixels()
                        .map(hash)
                        .ok_or_else(|| "a JPEG frame".to_string()),
                };
                out.push((f.log_time, pixels));
            }
        }
        Ok(())
    })
    .expect("the session reads");
    out
}

/// Per-frame sha256 of `ffmpeg -i src -f rawvideo -pix_fmt bgr24`, streamed.
fn ffmpeg_hashes(src: &Path, width: usize, height: usize) -> Vec<String> {
    let mut child = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-i", s(src)])
        .args(["-map", "0:v:0", "-vsync", "passthrough"])
        .args(["-f", "rawvideo", "-pix_fmt", "bgr24", "-"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("ffmpeg runs");
    let mut pipe = child.stdout.take().expect("stdout");
    let mut frame = vec![0u8; width * height * 3];
    let mut out = Vec::new();
    loop {
        match pipe.read_exact(&mut frame) {
            Ok(()) => out.push(hex::encode(Sha256::digest(&frame))),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => break,
            Err(e) => panic!("reading ffmpeg's frames: {e}"),
        }
    }
    assert!(child.wait().expect("ffmpeg ends").success());
    out
}

/// The reader gives ffmpeg's pictures, in presentation order, every one decoded.
fn assert_decodes_as_ffmpeg(session: &Path, src: &Path, width: usize, height: usize) {
    let ours = reader_frames(session);
    let cli = ffmpeg_hashes(src, width, height);
    assert_eq!(ours.len(), cli.len(), "frame count against ffmpeg");
    for (i, ((_, got), want)) in ours.iter().zip(&cli).enumerate() {
        assert_eq!(got.as_ref().expect("decodes"), want, "frame {i}");
    }
    assert!(
        ours.windows(2).all(|w| w[0].0 < w[1].0),
        "frames in presentation order, each at its own time"
    );
}

fn messages(file: &Path, topic: &str) -> Vec<Vec<u8>> {
    let f = std::fs::File::open(file).expect("open");
    let mut out = Vec::new();
    scan_topics(std::io::BufReader::new(f), |_, item| {
        if let Item::Message { topic: t, data, .. } = item {
            if t == topic {
                out.push(data.to_vec());
            }
        }
        Ok::<_, ()>(Flow::Continue)
    })
    .expect("scan")
    .expect("complete file");
    out
}

fn provenance(run: &Path) -> serde_json::Value {
    let r = inspect(run);
    r["metadata"]
        .as_array()
        .expect("metadata")
        .iter()
        .find(|m| m["name"] == "sitecap.run")
        .map(|m| m["entries"].clone())
        .expect("sitecap.run")
}

/// The whole check on one H.264 source: replayed at 1 and 2 threads into the same bytes,
/// every frame through every stage, the decoder named, and ffmpeg's pictures fed.
fn check_video_replay(src: &Path, width: usize, height: usize, frames: u64) {
    let tmp = tempfile::tempdir().expect("tmp");
    let session = ingest(src, &tmp.path().join("s"));
    assert!(
        !messages(&session, "/cam/cctv1/video").is_empty(),
        "kept as video"
    );
    let one = replay_threads(&session, &tmp.path().join("r1"), 1);
    let two = replay_threads(&session, &tmp.path().join("r2"), 2);
    let (a, b) = (
        Path::new(one["run"].as_str().expect("run")),
        Path::new(two["run"].as_str().expect("run")),
    );
    assert_eq!(sha256(a), sha256(b), "byte-identical at 1 and 2 threads");
    assert_eq!(one["frames"], frames);
    assert_eq!(one["failed_frames"], 0);
    assert_eq!(messages(a, "/run/cctv1/objects").len() as u64, frames);
    assert_eq!(messages(a, "/cam/cctv1/overlay").len() as u64, frames);
    let decoder = provenance(a)["video_decoder"]
        .as_str()
        .expect("video_decoder")
        .to_string();
    assert!(
        decoder.starts_with("cctv1: libavcodec ") && decoder.ends_with("(h264)"),
        "{decoder}"
    );
    assert_decodes_as_ffmpeg(&session, src, width, height);
}

#[test]
fn a_self_made_h264_clip_replays_the_same_at_any_thread_count_as_ffmpeg_decodes_it() {
    let tmp = tempfile::tempdir().expect("tmp");
    check_video_replay(&x264_clip(tmp.path(), 2), 320, 240, 60);
}

#[test]
#[ignore = "needs ../shared/data"]
fn the_site_clip_replays_the_same_at_any_thread_count_as_ffmpeg_decodes_it() {
    let src = shared_data("construction/ppe_yolo/tests/videos/test.mp4");
    check_video_replay(&src, 640, 352, 886);
}

#[test]
fn a_session_of_jpeg_frames_names_no_video_decoder() {
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = tmp.path().join("frames");
    make_frames(&frames, 4, 64, 48, "jpg");
    let session = ingest_with(&frames, &tmp.path().join("s"), &["--fps", "10"]);
    let run = replay_threads(&session, &tmp.path().join("r"), 1);
    let p = provenance(Path::new(run["run"].as_str().expect("run")));
    assert!(p.get("video_decoder").is_none(), "{p}");
}

#[test]
fn vtest_avi_is_reencoded_and_replays() {
    let Some(avi) = vtest_avi() else { return };
    let tmp = tempfile::tempdir().expect("tmp");
    let session = ingest(&avi, &tmp.path().join("s"));
    assert_eq!(messages(&session, "/cam/cctv1/image").len(), 795);
    let run = replay_threads(&session, &tmp.path().join("r"), 2);
    assert_eq!(run["frames"], 795);
    assert_eq!(run["failed_frames"], 0);
}

/// Where packet `n` (decode order) of the video stream lies in the file: (offset, size).
fn packet_at(src: &Path, n: usize) -> (usize, usize) {
    let o = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0"])
        .args(["-show_entries", "packet=pos,size", "-of", "json", s(src)])
        .output()
        .expect("ffprobe runs");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let p = &v["packets"][n];
    let num = |k: &str| -> usize { p[k].as_str().expect(k).parse().expect(k) };
    (num("pos"), num("size"))
}

#[test]
fn a_corrupt_nal_unit_is_recorded_as_its_frames_failure() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = x264_clip(tmp.path(), 0);
    // Garbage over the slice data of packet 5 (a P picture), its length prefix and NAL
    // header kept, so the damage is inside one NAL unit.
    let (pos, size) = packet_at(&src, 5);
    let mut bytes = std::fs::read(&src).expect("read");
    for (i, b) in bytes[pos + 8..pos + size].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37) | 0x80;
    }
    let bad = tmp.path().join("bad.mp4");
    std::fs::write(&bad, &bytes).expect("write");
    let session = ingest(&bad, &tmp.path().join("s"));
    let run = replay_threads(&session, &tmp.path().join("r"), 2);
    assert_eq!(run["frames"], 60, "no frame skipped");
    let run = PathBuf::from(run["run"].as_str().expect("run"));
    let failures: Vec<schemas::proto::FrameFailure> = messages(&run, "/run/cctv1/failures")
        .iter()
        .map(|d| schemas::proto::FrameFailure::decode(&d[..]).expect("FrameFailure"))
        .collect();
    let fifth = failures
        .iter()
        .find(|f| f.frame.as_ref().is_some_and(|r| r.frame_index == 5))
        .unwrap_or_else(|| panic!("frame 5 recorded as failed: {failures:?}"));
    assert!(
        fifth.reason.contains("/cam/cctv1/video access unit 5 "),
        "{}",
        fifth.reason
    );
    assert!(
        failures
            .iter()
            .all(|f| f.frame.as_ref().is_some_and(|r| r.frame_index >= 5)),
        "the frames before it decode: {failures:?}"
    );
    // Every frame still has every stage's record.
    assert_eq!(messages(&run, "/run/cctv1/objects").len(), 60);
}

/// Every log time on `topic`, in file order.
fn times(file: &Path, topic: &str) -> Vec<u64> {
    let f = std::fs::File::open(file).expect("open");
    let mut out = Vec::new();
    scan_topics(std::io::BufReader::new(f), |_, item| {
        if let Item::Message {
            topic: t, header, ..
        } = item
        {
            if t == topic {
                out.push(header.log_time);
            }
        }
        Ok::<_, ()>(Flow::Continue)
    })
    .expect("scan")
    .expect("complete file");
    out
}

#[test]
fn annotations_exports_and_the_overlay_join_a_video_session_on_the_presentation_time() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = x264_clip(tmp.path(), 2);
    let session = ingest(&src, &tmp.path().join("s"));
    // Frames in presentation order: the access units are in decode order in the file.
    let decode_order = times(&session, "/cam/cctv1/video");
    let mut pts = decode_order.clone();
    pts.sort_unstable();
    assert_ne!(decode_order, pts, "the clip has B-frames");
    // The run's records and overlay are stamped with each frame's presentation time.
    let run = replay_threads(&session, &tmp.path().join("r"), 2);
    let run = PathBuf::from(run["run"].as_str().expect("run"));
    for topic in ["/cam/cctv1/overlay", "/run/cctv1/objects"] {
        let mut t = times(&run, topic);
        t.sort_unstable();
        assert_eq!(t, pts, "{topic} at the frames' presentation times");
    }
    // An export has every picture, decoded as replay decodes it, named by presentation index.
    let dir = tmp.path().join("coco");
    ok(&[
        "annotate",
        "export",
        "--session",
        s(&session),
        "--format",
        "coco",
        "--from",
        s(&run),
        "--out",
        s(&dir),
    ]);
    let cli = ffmpeg_hashes(&src, 320, 240);
    for (i, want) in cli.iter().enumerate() {
        let png = dir.join(format!("images/frame_{i:06}.png"));
        let m = opencv::imgcodecs::imread(s(&png), opencv::imgcodecs::IMREAD_COLOR).expect("png");
        let got = hex::encode(Sha256::digest(m.data_bytes().expect("continuous")));
        assert_eq!(&got, want, "{} is ffmpeg's frame {i}", png.display());
    }
    assert_eq!(listing(&dir.join("images")).len(), 60);
    // A box drawn on frame 7 comes back on the frame shown 7th, at its presentation time.
    let coco_path = dir.join("annotations.json");
    let mut coco: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&coco_path).expect("read")).expect("json");
    let image = coco["images"]
        .as_array()
        .expect("images")
        .iter()
        .find(|i| i["file_name"] == "frame_000007.png")
        .expect("frame 7 listed")["id"]
        .clone();
    let category = coco["categories"][0]["id"].clone();
    coco["annotations"] = serde_json::json!([{"id": 1, "image_id": image, "category_id": category,
        "bbox": [10.0, 20.0, 30.0, 40.0], "area": 1200.0, "iscrowd": 0}]);
    std::fs::write(&coco_path, coco.to_string()).expect("write");
    let layer = tmp.path().join("gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--session",
        s(&session),
        "--format",
        "coco",
        "--out",
        s(&layer),
        s(&coco_path),
    ]);
    let boxed: Vec<u64> = messages(&layer, "/gt/cctv1/objects")
        .iter()
        .zip(times(&layer, "/gt/cctv1/objects"))
        .filter(|(d, _)| {
            !schemas::proto::FrameObjects::decode(&d[..])
                .expect("FrameObjects")
                .objects
                .is_empty()
        })
        .map(|(_, t)| t)
        .collect();
    assert_eq!(
        boxed,
        vec![pts[7]],
        "the box at frame 7's presentation time"
    );
}

/// `replay --tracks-from` on a session that mixes a JPEG camera (an MJPEG clip, kept as
/// CompressedImage frames) with a camera's own H.264 video: the video camera's groups of
/// pictures reach the engine after the JPEG frames read meanwhile, so the layer's frames are
/// asked for out of time order across cameras; every frame of both cameras must still get
/// its own true box.
#[test]
fn true_tracks_join_every_frame_of_a_session_mixing_jpeg_and_video_cameras() {
    let tmp = tempfile::tempdir().expect("tmp");
    let h264 = x264_clip(tmp.path(), 2);
    let mjpeg = tmp.path().join("uav1.mkv");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=160x120:rate=25",
        "-frames:v",
        "60",
        "-c:v",
        "mjpeg",
        s(&mjpeg),
    ]);
    let site = two_camera_site(tmp.path());
    let out = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&tmp.path().join("s")),
        &format!("cctv1={}", s(&h264)),
        &format!("uav1={}", s(&mjpeg)),
    ]);
    let session = PathBuf::from(out.lines().last().expect("session path"));
    let mut cameras = Vec::new();
    for (cam, topic) in [("cctv1", "/cam/cctv1/video"), ("uav1", "/cam/uav1/image")] {
        let mut t = times(&session, topic);
        t.sort_unstable();
        assert_eq!(t.len(), 60, "{topic}");
        cameras.push((cam, t));
    }
    // One true box a frame, its x the frame's place among its camera's frames.
    let mut gt = annotate::model::Annotations {
        session_id: sha256(&session),
        name: "mixed".into(),
        source_format: "test".into(),
        ..Default::default()
    };
    for (cam, ts) in &cameras {
        for (i, &t) in ts.iter().enumerate() {
            gt.frame(cam, t, i as u32)
                .objects
                .push(schemas::proto::DetectedObject {
                    r#box: Some(schemas::proto::Box2D {
                        x: 1.0 + i as f64,
                        y: 10.0,
                        width: 20.0,
                        height: 30.0,
                    }),
                    class_name: "worker".into(),
                    score: 1.0,
                    track_id: 7,
                    ..Default::default()
                });
        }
    }
    let layer = gt.write(&tmp.path().join("gt.mcap")).expect("layer");
    let pipeline = root().join("examples/pipeline-v1.toml");
    let runs = tmp.path().join("r");
    let o = ok(&replay_args(
        s(&session),
        s(&pipeline),
        s(&runs),
        &["--json", "--tracks-from", s(&layer)],
    ));
    let line = o.lines().find(|l| l.starts_with('{')).expect("json line");
    let run: serde_json::Value = serde_json::from_str(line).expect("json");
    let run = PathBuf::from(run["run"].as_str().expect("run"));
    for (cam, ts) in &cameras {
        let topic = format!("/run/{cam}/objects");
        let mut got: Vec<(u64, Vec<f64>)> = messages(&run, &topic)
            .iter()
            .zip(times(&run, &topic))
            .map(|(d, t)| {
                let o = schemas::proto::FrameObjects::decode(&d[..]).expect("FrameObjects");
                (
                    t,
                    o.objects
                        .iter()
                        .filter_map(|o| o.r#box.as_ref().map(|b| b.x))
                        .collect(),
                )
            })
            .collect();
        got.sort_by_key(|g| g.0);
        let want: Vec<(u64, Vec<f64>)> = ts
            .iter()
            .enumerate()
            .map(|(i, &t)| (t, vec![1.0 + i as f64]))
            .collect();
        assert_eq!(got, want, "{cam}: every frame has its own true box");
    }
}

/// The NAL unit types of an Annex B access unit (5 IDR slice, 7 SPS, 8 PPS).
fn h264_nal_types(data: &[u8]) -> Vec<u8> {
    data.windows(4)
        .filter(|w| w[..3] == [0, 0, 1])
        .map(|w| w[3] & 0x1f)
        .collect()
}

/// `sitecap simulate`, the session's path.
fn simulate_h264(seed: &str, out: &Path, extra: &[&str]) -> PathBuf {
    let mut args = vec![
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        seed,
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    let o = ok(&args);
    PathBuf::from(o.lines().next().expect("session path"))
}

#[test]
fn a_simulated_h264_session_is_deterministic_kept_as_video_and_replays() {
    let tmp = tempfile::tempdir().expect("tmp");
    let h264 = ["--video", "h264"];
    let a = simulate_h264("3", &tmp.path().join("a"), &h264);
    let b = simulate_h264("3", &tmp.path().join("b"), &h264);
    let c = simulate_h264("4", &tmp.path().join("c"), &h264);
    let jpeg = simulate_h264("3", &tmp.path().join("j"), &[]);
    assert_eq!(sha256(&a), sha256(&b), "the same seed gives the same bytes");
    assert_ne!(sha256(&a), sha256(&c), "another seed, another session");
    // The default stays JPEG; the video session has the same frames, as H.264.
    let images = messages(&jpeg, "/cam/uav1/image");
    assert!(messages(&jpeg, "/cam/uav1/video").is_empty());
    assert!(messages(&a, "/cam/uav1/image").is_empty());
    let units: Vec<schemas::foxglove_types::CompressedVideo> = messages(&a, "/cam/uav1/video")
        .iter()
        .map(|d| schemas::foxglove_types::CompressedVideo::decode(&d[..]).expect("decodes"))
        .collect();
    assert_eq!(units.len(), images.len(), "one unit per rendered frame");
    assert!(units.iter().all(|u| u.format == "h264"));
    let keys: Vec<usize> = (0..units.len())
        .filter(|&i| h264_nal_types(&units[i].data).contains(&5))
        .collect();
    assert_eq!(keys.first(), Some(&0), "the stream starts at a keyframe");
    assert!(keys.len() >= 2, "a keyframe every 2 s of frames: {keys:?}");
    for &k in &keys {
        let types = h264_nal_types(&units[k].data);
        assert!(
            types.contains(&7) && types.contains(&8),
            "keyframe {k} carries its SPS and PPS, as Foxglove needs: {types:?}"
        );
    }
    let record = &inspect(&a)["videos"][0];
    assert_eq!(record["codec"], "h264");
    assert_eq!(record["keyframes"], keys.len());
    // Replay decodes every frame, the same at 1 and 2 threads, at the JPEG frames' times.
    let one = replay_threads(&a, &tmp.path().join("r1"), 1);
    let two = replay_threads(&a, &tmp.path().join("r2"), 2);
    let (r1, r2) = (
        Path::new(one["run"].as_str().expect("run")),
        Path::new(two["run"].as_str().expect("run")),
    );
    assert_eq!(sha256(r1), sha256(r2), "byte-identical at 1 and 2 threads");
    assert_eq!(one["frames"], images.len() as u64);
    assert_eq!(one["failed_frames"], 0);
    let frames = reader_frames(&a);
    assert!(
        frames.iter().all(|(_, p)| p.is_ok()),
        "every picture decodes"
    );
    let jpeg_times: Vec<u64> = reader_frames(&jpeg).iter().map(|(t, _)| *t).collect();
    let video_times: Vec<u64> = frames.iter().map(|(t, _)| *t).collect();
    assert_eq!(
        video_times, jpeg_times,
        "the frames' times are the rendered frames'"
    );
}
