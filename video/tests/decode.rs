//! GOP-parallel decoding against the ffmpeg CLI's own decode, frame by frame by hash, at
//! one and two threads; and damaged NAL units reported per frame, never skipped.

mod support;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use support::ffmpeg;
use video::{decode::starts_group, AccessUnit, Codec, Demuxer, Policy, Stored};

/// Per-frame sha256 of `ffmpeg -i src -f rawvideo -pix_fmt bgr24`.
fn cli_hashes(src: &Path, width: usize, height: usize) -> Vec<String> {
    let raw = ffmpeg(&[
        "-i",
        src.to_str().expect("utf8"),
        "-map",
        "0:v:0",
        "-vsync",
        "passthrough",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "bgr24",
        "-",
    ]);
    let size = width * height * 3;
    assert_eq!(raw.len() % size, 0);
    raw.chunks(size)
        .map(|f| hex::encode(Sha256::digest(f)))
        .collect()
}

fn units(src: &Path) -> (Codec, u32, u32, Vec<AccessUnit>) {
    let mut d = Demuxer::open(src, Policy::Passthrough).expect("open");
    let Stored::Video(codec) = d.info().stored else {
        panic!("not video")
    };
    let (w, h) = (d.info().width, d.info().height);
    let mut out = Vec::new();
    while let Some(u) = d.next_unit() {
        out.push(u.expect("unit"));
    }
    (codec, w, h, out)
}

fn groups(codec: Codec, units: Vec<AccessUnit>) -> Vec<Vec<AccessUnit>> {
    let mut out: Vec<Vec<AccessUnit>> = Vec::new();
    for u in units {
        if starts_group(codec, &u.data) || out.is_empty() {
            out.push(Vec::new());
        }
        out.last_mut().expect("a group").push(u);
    }
    out
}

fn decoded_hashes(
    codec: Codec,
    units: &[AccessUnit],
    threads: usize,
) -> Vec<Result<String, String>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    let mut out = Vec::new();
    video::decode_gops(
        codec,
        groups(codec, units.to_vec()),
        &pool,
        2 * threads,
        |frames| {
            out.extend(
                frames
                    .into_iter()
                    .map(|f| f.bgr.map(|b| hex::encode(Sha256::digest(&b)))),
            );
            Ok(())
        },
    )
    .expect("decode");
    out
}

fn check_against_cli(src: &Path) {
    let (codec, w, h, units) = units(src);
    let expected = cli_hashes(src, w as usize, h as usize);
    let one = decoded_hashes(codec, &units, 1);
    let two = decoded_hashes(codec, &units, 2);
    assert_eq!(one, two, "the same pictures at 1 and 2 threads");
    assert_eq!(one.len(), expected.len(), "frame count against ffmpeg");
    for (i, (ours, cli)) in one.iter().zip(&expected).enumerate() {
        assert_eq!(
            ours.as_ref().expect("decodes"),
            cli,
            "frame {i} differs from ffmpeg's decode"
        );
    }
}

fn clip(dir: &Path, name: &str, codec_args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=320x240:rate=25",
        "-frames:v",
        "60",
    ];
    args.extend_from_slice(codec_args);
    args.push(out.to_str().expect("utf8"));
    ffmpeg(&args);
    out
}

#[test]
#[ignore = "needs ../shared/data"]
fn the_site_clip_decodes_exactly_as_ffmpeg_does_at_any_thread_count() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/construction/ppe_yolo/tests/videos/test.mp4");
    assert!(
        src.is_file(),
        "{} is absent: this test needs ../shared/data",
        src.display()
    );
    check_against_cli(&src);
}

#[test]
fn h264_and_h265_with_b_frames_decode_exactly_as_ffmpeg_does() {
    let tmp = tempfile::tempdir().expect("tmp");
    check_against_cli(&clip(
        tmp.path(),
        "a.mp4",
        &[
            "-c:v", "libx264", "-g", "10", "-bf", "3", "-pix_fmt", "yuv420p",
        ],
    ));
    check_against_cli(&clip(
        tmp.path(),
        "b.mkv",
        &[
            "-c:v",
            "libx265",
            "-x265-params",
            "keyint=12:bframes=3:open-gop=0:log-level=error",
            "-pix_fmt",
            "yuv420p",
        ],
    ));
}

#[test]
fn a_corrupt_nal_unit_fails_its_frame_by_name_and_nothing_panics() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = clip(
        tmp.path(),
        "c.mp4",
        &[
            "-c:v", "libx264", "-g", "30", "-bf", "0", "-pix_fmt", "yuv420p",
        ],
    );
    let (codec, _, _, mut units) = units(&src);
    // Overwrite the slice data of frame 5 (a P picture) past its header with garbage.
    let data = &mut units[5].data;
    let keep = 8.min(data.len());
    for (i, b) in data.iter_mut().enumerate().skip(keep) {
        *b = (i as u8).wrapping_mul(37) | 0x80;
    }
    let decoded = decoded_hashes(codec, &units, 2);
    assert_eq!(decoded.len(), units.len(), "every frame is accounted for");
    let failed: Vec<usize> = decoded
        .iter()
        .enumerate()
        .filter(|(_, d)| d.is_err())
        .map(|(i, _)| i)
        .collect();
    assert!(
        failed.contains(&5),
        "frame 5 is recorded as failed: {failed:?}"
    );
    assert!(
        decoded[..5].iter().all(|d| d.is_ok()),
        "the frames before it decode"
    );
    // A group of nothing but garbage: every frame fails, none is skipped.
    let junk = vec![AccessUnit {
        index: 0,
        pts_ns: 0,
        keyframe: true,
        data: vec![0, 0, 1, 0x65, 0xff, 0x13],
    }];
    let out = video::decode_gop(codec, &junk).expect("decode");
    assert_eq!(out.len(), 1);
    assert!(out[0].bgr.is_err());
}

/// Every picture of a stream pushed unit by unit, as a live camera delivers it.
fn streamed(codec: Codec, units: &[AccessUnit]) -> Vec<(u64, Result<String, String>)> {
    let mut d = video::StreamDecoder::new(codec);
    let mut out = Vec::new();
    let hash = |f: video::DecodedFrame| (f.pts_ns, f.bgr.map(|b| hex::encode(Sha256::digest(&b))));
    for u in units {
        out.extend(
            d.push(u.pts_ns, &u.data)
                .expect("push")
                .into_iter()
                .map(hash),
        );
    }
    out.extend(d.finish().into_iter().map(hash));
    out
}

#[test]
fn a_stream_decoded_unit_by_unit_gives_the_gop_decode_s_pictures_with_b_frames() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = clip(
        tmp.path(),
        "s.mp4",
        &[
            "-c:v", "libx264", "-threads", "1", "-g", "12", "-bf", "2", "-pix_fmt", "yuv420p",
        ],
    );
    let (codec, w, h, units) = units(&src);
    let live = streamed(codec, &units);
    let offline = decoded_hashes(codec, &units, 2);
    assert_eq!(live.len(), units.len(), "every unit gives one picture");
    let live_pixels: Vec<_> = live.iter().map(|(_, p)| p.clone()).collect();
    assert_eq!(live_pixels, offline, "the same pictures as the GOP decode");
    let times: Vec<u64> = live.iter().map(|(t, _)| *t).collect();
    assert!(
        times.windows(2).all(|p| p[0] < p[1]),
        "in presentation order"
    );
    // B-frames reorder: some unit's pictures come out after later units are pushed.
    assert!(
        units.windows(2).any(|p| p[1].pts_ns < p[0].pts_ns),
        "the clip has B-frames"
    );
    let cli: Vec<Result<String, String>> = cli_hashes(&src, w as usize, h as usize)
        .into_iter()
        .map(Ok)
        .collect();
    assert_eq!(live_pixels, cli, "and the ffmpeg CLI's");
}

#[test]
fn a_pushed_picture_comes_out_before_the_group_ends() {
    let tmp = tempfile::tempdir().expect("tmp");
    let src = clip(
        tmp.path(),
        "p.mp4",
        &[
            "-c:v", "libx264", "-g", "60", "-bf", "2", "-pix_fmt", "yuv420p",
        ],
    );
    let (codec, _, _, units) = units(&src);
    let mut d = video::StreamDecoder::new(codec);
    let mut before_end = 0;
    for u in &units {
        before_end += d.push(u.pts_ns, &u.data).expect("push").len();
    }
    // One group of 60: all but the decoder's reorder delay come out live.
    assert!(
        before_end >= units.len() - 4,
        "{before_end} of {} live",
        units.len()
    );
    assert_eq!(before_end + d.finish().len(), units.len());
}
