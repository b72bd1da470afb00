//! Crash safety: an ingest killed with SIGKILL at any moment leaves a file from which
//! `sitecap recover` writes a valid MCAP holding every message of every complete chunk.
//! The recovered files are validated by an independent reader (PyPI `mcap`), and their
//! messages must be a prefix of an uninterrupted ingest's.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A small deterministic generator, so the kill moments are the same on every run.
struct Lcg(u64);
impl Lcg {
    fn next_f64(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn ingest_args<'a>(video: &'a Path, out: &'a Path, site: &'a Path) -> Vec<&'a str> {
    vec![
        "ingest",
        "--site",
        site.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        video.to_str().expect("utf8"),
    ]
}

/// What the killed ingest left in `out`: its partial file, or the finished session if the
/// kill came too late.
fn left_behind(out: &Path) -> Option<PathBuf> {
    let names = listing(out);
    names
        .iter()
        .find(|n| n.ends_with(".partial"))
        .or_else(|| names.iter().find(|n| n.ends_with(".mcap")))
        .map(|n| out.join(n))
}

#[test]
fn ingest_killed_at_20_random_moments_is_recovered_every_time() {
    let Some(video) = vtest_avi() else { return };
    let py = python();
    let tmp = tempfile::tempdir().expect("tmp");
    let site = site_file();

    let started = Instant::now();
    let reference_out = tmp.path().join("reference");
    let reference = PathBuf::from(
        ok(&ingest_args(&video, &reference_out, &site))
            .lines()
            .last()
            .expect("path"),
    );
    let full_time = started.elapsed();
    let reference_bytes = std::fs::read(&reference).expect("read");
    let total_messages = inspect(&reference)["message_count"]
        .as_u64()
        .expect("count");

    let mut rng = Lcg(20261213);
    let mut kept_counts = Vec::new();
    for i in 0..20 {
        let out = tmp.path().join(format!("killed{i}"));
        std::fs::create_dir_all(&out).expect("mkdir");
        let mut child = sitecap()
            .args(ingest_args(&video, &out, &site))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("spawn");
        // Before its file exists a killed ingest leaves nothing to recover (and nothing
        // behind); the moments that matter are from the file's creation to the end.
        let spawned = Instant::now();
        while left_behind(&out).is_none() && spawned.elapsed() < full_time * 4 {
            std::thread::sleep(Duration::from_millis(1));
        }
        let remaining = full_time.saturating_sub(spawned.elapsed());
        let delay = remaining.mul_f64(rng.next_f64());
        std::thread::sleep(delay);
        child.kill().expect("SIGKILL");
        child.wait().expect("reaped");

        let Some(broken) = left_behind(&out) else {
            panic!("kill {i} after {delay:?}: ingest left no file at all");
        };
        // A deterministic writer cut short has written a prefix of the full file.
        let got = std::fs::read(&broken).expect("read");
        assert!(
            reference_bytes.starts_with(&got),
            "kill {i}: the partial file is not a prefix of the full ingest"
        );

        let fixed = tmp.path().join(format!("fixed{i}.mcap"));
        let report = ok(&[
            "recover",
            broken.to_str().expect("utf8"),
            "--out",
            fixed.to_str().expect("utf8"),
            "--json",
        ]);
        let report: serde_json::Value = serde_json::from_str(&report).expect("json");
        let kept = report["messages_kept"].as_u64().expect("kept");
        assert!(kept <= total_messages);
        assert_eq!(
            std::fs::read(&broken).expect("read"),
            got,
            "recover must not modify its input"
        );
        // sitecap's own reader agrees with the report.
        assert_eq!(
            inspect(&fixed)["message_count"].as_u64(),
            Some(kept),
            "kill {i}"
        );
        if let Some(py) = &py {
            let o = python_script(
                py,
                "check_recovered.py",
                &[
                    fixed.to_str().expect("utf8"),
                    reference.to_str().expect("utf8"),
                ],
            );
            assert!(
                o.status.success(),
                "kill {i}: independent reader rejects the recovered file: {}",
                stderr(&o)
            );
            assert_eq!(
                stdout(&o).trim().parse::<u64>().ok(),
                Some(kept),
                "kill {i}"
            );
        }
        kept_counts.push(kept);
    }
    // The kill moments spread over the ingest: not every recovery may be empty or complete.
    assert!(
        kept_counts.iter().any(|&k| k > 0 && k < total_messages),
        "kept: {kept_counts:?}"
    );
    eprintln!("messages kept per kill: {kept_counts:?} of {total_messages}");
}

#[test]
fn recover_reports_what_was_lost_and_never_overwrites() {
    let tmp = tempfile::tempdir().expect("tmp");
    let frames = tmp.path().join("frames");
    make_frames(&frames, 30, 320, 240, "jpg");
    let session = ok(&[
        "ingest",
        "--site",
        site_file().to_str().expect("utf8"),
        "--out",
        tmp.path().join("s").to_str().expect("utf8"),
        "--fps",
        "10",
        frames.to_str().expect("utf8"),
    ]);
    let session = PathBuf::from(session.lines().last().expect("path"));
    let bytes = std::fs::read(&session).expect("read");
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    let fixed = tmp.path().join("fixed.mcap");
    let o = run(&[
        "recover",
        cut.to_str().expect("utf8"),
        "--out",
        fixed.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("kept") && err.contains("lost the last"),
        "{err}"
    );
    assert!(
        err.contains("at byte offset"),
        "names where the damage starts: {err}"
    );
    // Never over an existing file.
    fails(
        &[
            "recover",
            cut.to_str().expect("utf8"),
            "--out",
            fixed.to_str().expect("utf8"),
        ],
        &["already exists"],
    );
    // A complete file recovers completely.
    let whole = tmp.path().join("whole.mcap");
    let r: serde_json::Value = serde_json::from_str(&ok(&[
        "recover",
        session.to_str().expect("utf8"),
        "--out",
        whole.to_str().expect("utf8"),
        "--json",
    ]))
    .expect("json");
    assert_eq!(r["messages_kept"], inspect(&session)["message_count"]);
    assert_eq!(r["bytes_lost"], 0);
    // Not an MCAP file: nothing to recover, and no output written.
    let junk = tmp.path().join("junk.bin");
    std::fs::write(&junk, vec![7u8; 4096]).expect("write");
    let nothing = tmp.path().join("nothing.mcap");
    fails(
        &[
            "recover",
            junk.to_str().expect("utf8"),
            "--out",
            nothing.to_str().expect("utf8"),
        ],
        &["junk.bin", "bad magic"],
    );
    assert!(!nothing.exists() && !tmp.path().join("nothing.mcap.partial").exists());
}
