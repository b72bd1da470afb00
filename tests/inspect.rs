//! `sitecap inspect` over the MCAP conformance suite (every writer variant) and over
//! damaged files: exact counts for the first, a named offset and record for the second,
//! and never a panic.

mod common;
use common::*;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

#[derive(Debug, Default, PartialEq)]
struct Counts {
    messages: u64,
    schemas: usize,
    channels: usize,
    attachments: usize,
    metadata: usize,
}

fn field<'a>(rec: &'a Value, name: &str) -> Option<&'a Value> {
    rec["fields"]
        .as_array()?
        .iter()
        .find(|f| f[0] == name)
        .map(|f| &f[1])
}

/// Counts from the expected-records JSON beside each conformance file. Schemas and
/// channels repeat in the summary section, so they are counted by id.
fn expected(json: &Path) -> Counts {
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(json).expect("read json")).expect("json");
    let mut c = Counts::default();
    let (mut schemas, mut channels) = (BTreeSet::new(), BTreeSet::new());
    for rec in v["records"].as_array().expect("records") {
        match rec["type"].as_str().unwrap_or("") {
            "Message" => c.messages += 1,
            "Schema" => {
                schemas.insert(field(rec, "id").map(|v| v.to_string()));
            }
            "Channel" => {
                channels.insert(field(rec, "id").map(|v| v.to_string()));
            }
            "Attachment" => c.attachments += 1,
            "Metadata" => c.metadata += 1,
            _ => {}
        }
    }
    c.schemas = schemas.len();
    c.channels = channels.len();
    c
}

fn conformance_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for group in std::fs::read_dir(dir)
        .expect("read dir")
        .filter_map(|e| e.ok())
    {
        if let Ok(rd) = std::fs::read_dir(group.path()) {
            out.extend(
                rd.filter_map(|e| e.ok())
                    .map(|e| e.path())
                    .filter(|p| p.extension().is_some_and(|x| x == "mcap")),
            );
        }
    }
    out.sort();
    out
}

#[test]
#[ignore = "needs ../shared/data"]
fn every_conformance_file_is_read_with_exact_counts() {
    let dir = shared_data("mcap_conformance");
    let files = conformance_files(&dir);
    assert_eq!(files.len(), 416, "the suite has 416 files");
    // Two workers: each check is a separate process start.
    let (a, b) = files.split_at(files.len() / 2);
    std::thread::scope(|s| {
        s.spawn(|| check_conformance(a));
        s.spawn(|| check_conformance(b));
    });
}

fn check_conformance(files: &[PathBuf]) {
    for f in files {
        let want = expected(&f.with_extension("json"));
        let r = inspect(f);
        let got = Counts {
            messages: r["message_count"].as_u64().expect("count"),
            schemas: r["schema_count"].as_u64().expect("count") as usize,
            channels: r["channel_count"].as_u64().expect("count") as usize,
            attachments: r["attachment_count"].as_u64().expect("count") as usize,
            metadata: r["metadata_count"].as_u64().expect("count") as usize,
        };
        assert_eq!(got, want, "{}", f.display());
        let per_topic: u64 = r["topics"]
            .as_array()
            .expect("topics")
            .iter()
            .map(|t| t["message_count"].as_u64().unwrap_or(0))
            .sum();
        assert_eq!(per_topic, want.messages, "{}", f.display());
        for key in ["layer", "session_id", "topics"] {
            assert!(r.get(key).is_some(), "{key} missing for {}", f.display());
        }
    }
}

fn sample_session(dir: &Path) -> PathBuf {
    let frames = dir.join("frames");
    make_frames(&frames, 40, 320, 240, "jpg");
    let out = ok(&[
        "ingest",
        "--site",
        site_file().to_str().expect("utf8"),
        "--out",
        dir.join("s").to_str().expect("utf8"),
        "--fps",
        "10",
        frames.to_str().expect("utf8"),
    ]);
    PathBuf::from(out.lines().last().expect("path"))
}

#[test]
fn truncated_and_corrupt_files_name_the_offset_and_record_and_never_panic() {
    let tmp = tempfile::tempdir().expect("tmp");
    let session = sample_session(tmp.path());
    let bytes = std::fs::read(&session).expect("read");
    let bad = tmp.path().join("bad.mcap");

    // Truncated at many points: each names an offset and a record (or the end of the file).
    for cut in (0..bytes.len())
        .step_by(bytes.len() / 23)
        .chain([1, 8, 9, 17, bytes.len() - 1])
    {
        std::fs::write(&bad, &bytes[..cut]).expect("write");
        let err = fails(
            &["inspect", bad.to_str().expect("utf8")],
            &["bad.mcap", "at byte offset"],
        );
        assert!(
            err.contains("truncated") || err.contains("without a footer"),
            "cut {cut}: {err}"
        );
    }
    // Flipped bytes across the file: an error or a readable file, but never a panic.
    let mut errors = 0;
    for at in (8..bytes.len()).step_by(bytes.len() / 31) {
        let mut b = bytes.clone();
        b[at] ^= 0xA5;
        std::fs::write(&bad, &b).expect("write");
        let o = run(&["inspect", bad.to_str().expect("utf8")]);
        assert!(
            o.status.code() == Some(0) || o.status.code() == Some(1),
            "flip at {at}: {}",
            stderr(&o)
        );
        if o.status.code() == Some(1) {
            errors += 1;
            assert!(
                stderr(&o).contains("at byte offset"),
                "flip at {at}: {}",
                stderr(&o)
            );
        }
    }
    assert!(
        errors > 0,
        "some flipped bytes must be detected (chunk CRCs)"
    );
    // A byte flipped inside the first chunk's compressed frames is a CRC or decompression error
    // naming the chunk.
    let first_chunk = find_first_chunk(&bytes);
    let mut b = bytes.clone();
    b[first_chunk + 200] ^= 0xFF;
    std::fs::write(&bad, &b).expect("write");
    let err = fails(
        &["inspect", bad.to_str().expect("utf8")],
        &[&format!("at byte offset {first_chunk} (Chunk)")],
    );
    assert!(err.contains("CRC") || err.contains("decompress"), "{err}");
    // Not an MCAP file at all; a missing file.
    std::fs::write(&bad, b"PK\x03\x04 a zip, not an mcap").expect("write");
    fails(&["inspect", bad.to_str().expect("utf8")], &["bad magic"]);
    fails(&["inspect", "/no/such/file.mcap"], &["/no/such/file.mcap"]);
}

/// Offset of the first Chunk record (opcode 0x06) by walking the top-level records.
fn find_first_chunk(b: &[u8]) -> usize {
    let mut at = 8;
    while at + 9 <= b.len() {
        let len = u64::from_le_bytes(b[at + 1..at + 9].try_into().expect("8 bytes")) as usize;
        if b[at] == 0x06 {
            return at;
        }
        at += 9 + len;
    }
    panic!("no chunk");
}

#[test]
fn a_renamed_or_altered_session_is_flagged() {
    let tmp = tempfile::tempdir().expect("tmp");
    let session = sample_session(tmp.path());
    let renamed = tmp.path().join("renamed.mcap");
    std::fs::copy(&session, &renamed).expect("copy");
    let r = inspect(&renamed);
    let warnings = r["warnings"].as_array().expect("warnings");
    assert!(
        warnings
            .iter()
            .any(|w| w.as_str().unwrap_or("").contains("named by their sha256")),
        "{warnings:?}"
    );
    assert!(inspect(&session)["warnings"]
        .as_array()
        .expect("warnings")
        .is_empty());
}
