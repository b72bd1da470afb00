//! The source's sha256 hashed from the bytes libavformat reads (`Demuxer::open_hashing`)
//! equals the file's sha256 whatever order libavformat reads it in: MP4 with `moov` first
//! and last (read head, index, then data), Matroska, MPEG-TS, each with an audio track
//! interleaved, and a truncated MP4 whose demux stops early; and a large `moov`-last MP4
//! is read once, its index alone twice. Clips are made by the ffmpeg CLI (installed by the
//! set-up step).

mod support;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use support::ffmpeg;
use video::{Demuxer, Policy};

/// 4 s of 320x240 H.264 (B-frames) with AAC audio, in `name`'s container.
fn clip(dir: &Path, name: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec![
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=320x240:rate=25:duration=4",
        "-f",
        "lavfi",
        "-i",
        "sine=frequency=440:duration=4",
        "-c:v",
        "libx264",
        "-bf",
        "2",
        "-g",
        "25",
        "-pix_fmt",
        "yuv420p",
        "-c:a",
        "aac",
        "-threads",
        "1",
    ];
    args.extend_from_slice(extra);
    args.push(out.to_str().expect("utf8"));
    ffmpeg(&args);
    out
}

fn sha256_of(path: &Path) -> String {
    hex::encode(Sha256::digest(std::fs::read(path).expect("read")))
}

/// (sha256 from the demuxer's reads, bytes it read twice, units) after demuxing all of `path`.
fn demuxed_hash(path: &Path) -> (String, u64, usize) {
    let mut d = Demuxer::open_hashing(path, Policy::Passthrough).expect("open");
    let mut n = 0;
    while let Some(u) = d.next_unit() {
        u.expect("unit");
        n += 1;
    }
    let hash = d.sha256().expect("hash").expect("opened hashing");
    (hash, d.reread_bytes(), n)
}

fn top_level_box_offset(path: &Path, name: &[u8; 4]) -> Option<u64> {
    let bytes = std::fs::read(path).expect("read");
    let mut at = 0usize;
    while at + 8 <= bytes.len() {
        let size = u32::from_be_bytes(bytes[at..at + 4].try_into().expect("4 bytes")) as usize;
        if &bytes[at + 4..at + 8] == name {
            return Some(at as u64);
        }
        if size < 8 {
            return None;
        }
        at += size;
    }
    None
}

#[test]
fn the_hash_of_what_libavformat_reads_equals_sha256sum_in_every_container() {
    let tmp = tempfile::tempdir().expect("tmp");
    let last = clip(tmp.path(), "moov-last.mp4", &[]);
    let first = clip(tmp.path(), "moov-first.mp4", &["-movflags", "+faststart"]);
    let mkv = clip(tmp.path(), "clip.mkv", &[]);
    let ts = clip(tmp.path(), "clip.ts", &[]);
    let mdat = top_level_box_offset(&last, b"mdat").expect("mdat");
    let moov = top_level_box_offset(&last, b"moov").expect("moov");
    assert!(moov > mdat, "ffmpeg writes moov last without +faststart");
    assert!(
        top_level_box_offset(&first, b"moov") < top_level_box_offset(&first, b"mdat"),
        "+faststart puts moov first"
    );
    for path in [&last, &first, &mkv, &ts] {
        let (hash, _, units) = demuxed_hash(path);
        assert_eq!(hash, sha256_of(path), "{}", path.display());
        assert_eq!(units, 100, "{}", path.display());
    }
}

#[test]
fn a_large_mp4_with_moov_last_is_read_once_and_only_its_index_twice() {
    // Lossless noise: 150 frames of about 165 kB, far more than libavformat's buffer and
    // the gap the reader fills itself, so the jump to the trailing moov is a real one.
    let tmp = tempfile::tempdir().expect("tmp");
    let path = tmp.path().join("large.mp4");
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        "testsrc2=size=320x240:rate=25:duration=6",
        "-vf",
        "noise=alls=100:allf=t",
        "-c:v",
        "libx264",
        "-preset",
        "ultrafast",
        "-qp",
        "0",
        "-threads",
        "1",
        path.to_str().expect("utf8"),
    ]);
    let size = std::fs::metadata(&path).expect("meta").len();
    assert!(size > 12 << 20, "the clip is large: {size} bytes");
    let moov = top_level_box_offset(&path, b"moov").expect("moov");
    assert!(moov > size / 2, "moov last");
    let (hash, reread, units) = demuxed_hash(&path);
    assert_eq!(hash, sha256_of(&path));
    assert_eq!(units, 150);
    assert!(
        reread <= size - moov,
        "only the index is read twice: {reread} bytes, the moov box is {}",
        size - moov
    );
}

#[test]
fn a_demux_that_stops_early_still_hashes_the_whole_file() {
    let tmp = tempfile::tempdir().expect("tmp");
    let full = clip(tmp.path(), "full.mp4", &["-movflags", "+faststart"]);
    let bytes = std::fs::read(&full).expect("read");
    let cut = tmp.path().join("cut.mp4");
    // moov first, the data cut at two thirds: the demuxer stops at the first short sample.
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let mut d = Demuxer::open_hashing(&cut, Policy::Passthrough).expect("open");
    while let Some(u) = d.next_unit() {
        u.expect("unit");
    }
    assert!(
        d.truncation().is_some(),
        "the cut file is reported truncated"
    );
    assert_eq!(d.sha256().expect("hash"), Some(sha256_of(&cut)));
}

#[test]
fn a_demuxer_opened_without_hashing_gives_no_hash() {
    let tmp = tempfile::tempdir().expect("tmp");
    let path = clip(tmp.path(), "clip.mp4", &[]);
    let mut d = Demuxer::open(&path, Policy::Passthrough).expect("open");
    while let Some(u) = d.next_unit() {
        u.expect("unit");
    }
    assert_eq!(d.sha256().expect("no read error"), None);
    assert_eq!(d.reread_bytes(), 0);
}
