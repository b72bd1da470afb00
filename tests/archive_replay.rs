//! A one-camera replay of a stored session read in place (`replay --session s3://… --camera
//! C`): it fetches the summary (one suffix read) and only the chunks that hold that camera or
//! no camera at all (`/session/info`, telemetry), and its run is the same byte for byte as a
//! local `--camera C` replay of the same file; against a real S3 server (moto's, started
//! here).

mod common;
#[path = "../archive/tests/support/mod.rs"]
mod support;

use common::*;
use std::path::{Path, PathBuf};

/// A site file with three cameras: the example's cctv1, uav1 and uav2.
fn three_camera_site(dir: &Path) -> PathBuf {
    let camera = |name: &str| {
        format!("[[cameras]]\nname = \"{name}\"\nkind = \"uav\"\nintrinsics = {{ fx = 800.0, fy = 800.0, cx = 320.0, cy = 240.0 }}\n\n")
    };
    let text = std::fs::read_to_string(site_file())
        .expect("example site")
        .replace(
            "[[reference_objects]]",
            &format!("{}{}[[reference_objects]]", camera("uav1"), camera("uav2")),
        );
    let p = dir.join("three.toml");
    std::fs::write(&p, text).expect("write site");
    p
}

/// `n` JPEG frames of noise (they do not compress, as camera frames hardly do) in `dir`,
/// so the file is many times the 256 KiB suffix read.
fn noisy_frames(dir: &Path, n: usize, seed: u64) {
    use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
    use opencv::prelude::MatTraitManual;
    std::fs::create_dir_all(dir).expect("mkdir");
    let mut state = seed | 1;
    for i in 1..=n {
        let mut img =
            Mat::new_rows_cols_with_default(240, 320, CV_8UC3, Scalar::all(0.0)).expect("mat");
        for b in img.data_bytes_mut().expect("bytes") {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            *b = state as u8;
        }
        let p = dir.join(format!("frame{i}.jpg"));
        opencv::imgcodecs::imwrite(s(&p), &img, &Vector::new()).expect("imwrite");
    }
}

/// `sitecap` with the environment `env` (store credentials, cache, catalog).
fn run_env(env: &[(String, String)], args: &[&str]) -> std::process::Output {
    let mut c = sitecap();
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().expect("sitecap runs");
    assert!(o.status.success(), "sitecap {args:?}:\n{}", stderr(&o));
    o
}

/// A one-camera replay of `session` (a path or a store URI) into `out`: the run's path and
/// its `--json` line.
fn replay_camera(
    env: &[(String, String)],
    session: &str,
    camera: &str,
    out: &Path,
) -> (PathBuf, serde_json::Value) {
    let pipeline = root().join("examples/pipeline-v1.toml");
    let o = run_env(
        env,
        &replay_args(
            session,
            s(&pipeline),
            s(out),
            &["--camera", camera, "--json"],
        ),
    );
    let text = stdout(&o);
    let mut lines = text.lines();
    let json = serde_json::from_str(lines.next().expect("a json line")).expect("json");
    let path = PathBuf::from(lines.last().expect("the run's path").trim());
    (path, json)
}

/// The bytes a one-camera read in place may fetch, from the file's own chunk index: its
/// suffix read (footer and summary) and every chunk holding `camera` or no camera; and the
/// bytes of the chunks holding other cameras.
fn bound(session: &Path, camera: &str) -> (u64, u64) {
    let bytes = std::fs::read(session).expect("read session");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("a summary");
    let topic = |id: &u16| summary.channels[id].topic.clone();
    let (mut wanted, mut others) = (0, 0);
    for chunk in &summary.chunk_indexes {
        let cameras: Vec<String> = chunk
            .message_index_offsets
            .keys()
            .filter_map(|id| schemas::topics::camera_of(&topic(id)).map(str::to_string))
            .collect();
        if cameras.is_empty() || cameras.iter().any(|c| c == camera) {
            wanted += chunk.chunk_length;
        } else {
            others += chunk.chunk_length;
        }
    }
    let suffix = archive::remote::SUFFIX_BYTES.min(bytes.len() as u64);
    (suffix + wanted, others)
}

/// Whether every chunk of `session` holds one camera at most.
fn one_camera_per_chunk(session: &Path) -> bool {
    let bytes = std::fs::read(session).expect("read session");
    let summary = mcap::Summary::read(&bytes).expect("summary").expect("one");
    summary.chunk_indexes.iter().all(|chunk| {
        let mut cameras: Vec<&str> = chunk
            .message_index_offsets
            .keys()
            .filter_map(|id| schemas::topics::camera_of(&summary.channels[id].topic))
            .collect();
        cameras.dedup();
        cameras.len() <= 1
    })
}

#[test]
fn a_one_camera_replay_in_place_fetches_only_its_chunks_and_equals_the_local_one() {
    let _env = support::ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path();
    let site = three_camera_site(dir);
    let inputs: Vec<String> = ["cctv1", "uav1", "uav2"]
        .iter()
        .zip(1u64..)
        .map(|(c, seed)| {
            let frames = dir.join(c);
            noisy_frames(&frames, 30, seed);
            format!("{c}={}", s(&frames))
        })
        .collect();
    let ingest = |out: &str, extra: &[&str]| -> PathBuf {
        let mut args = vec!["ingest", "--site", s(&site), "--out", out, "--fps", "5"];
        args.extend_from_slice(extra);
        args.extend(inputs.iter().map(String::as_str));
        PathBuf::from(ok(&args).lines().last().expect("path").trim())
    };
    let per_camera = ingest(s(&dir.join("per-camera")), &["--chunk-per-camera"]);
    let mixed = ingest(s(&dir.join("mixed")), &[]);
    assert!(one_camera_per_chunk(&per_camera));
    assert!(
        !one_camera_per_chunk(&mixed),
        "the default layout mixes them"
    );

    let s3 = support::S3Server::start();
    let mut env = s3.env(&s3.endpoint);
    env.push(("SITECAP_CATALOG".into(), s(&dir.join("c.sqlite")).into()));
    env.push(("SITECAP_CACHE_DIR".into(), s(&dir.join("cache")).into()));
    let uri = s3.uri("replay");
    run_env(&env, &["archive", "init", &uri]);
    run_env(
        &env,
        &[
            "archive",
            "push",
            "--archive",
            &uri,
            s(&per_camera),
            s(&mixed),
        ],
    );

    for (session, one_per_chunk) in [(&per_camera, true), (&mixed, false)] {
        let sha = sha256(session);
        let local_out = dir.join(format!("local-{}", &sha[..8]));
        let (local, local_json) = replay_camera(&env, s(session), "uav1", &local_out);
        assert_eq!(local_json["frames"], 30, "{local_json}");
        assert!(local_json.get("fetched").is_none(), "a local file is read");
        let stored = format!("{uri}/sessions/{sha}.mcap");
        let remote_out = dir.join(format!("remote-{}", &sha[..8]));
        let (remote, j) = replay_camera(&env, &stored, "uav1", &remote_out);
        assert_eq!(
            sha256(&remote),
            sha256(&local),
            "the run read in place is the local run, byte for byte"
        );
        let fetched = j["fetched"]["bytes"].as_u64().expect("fetched bytes");
        let size = std::fs::metadata(session).expect("size").len();
        let (allowed, others) = bound(session, "uav1");
        if one_per_chunk {
            assert!(
                fetched <= allowed,
                "fetched {fetched}, more than the summary and uav1's chunks ({allowed})"
            );
            assert!(
                fetched + others <= size + archive::remote::SUFFIX_BYTES,
                "the other cameras' {others} bytes of chunks were not fetched"
            );
            assert!(fetched < size * 2 / 3, "fetched {fetched} of {size}");
            // Again: the chunk cache answers, only the suffix read is fetched.
            let (again, j) = replay_camera(&env, &stored, "uav1", &dir.join("again"));
            assert_eq!(sha256(&again), sha256(&local));
            assert!(
                j["fetched"]["cache_hits"].as_u64().expect("hits") > 0,
                "{j}"
            );
            assert!(
                j["fetched"]["bytes"].as_u64().expect("bytes")
                    <= archive::remote::SUFFIX_BYTES.min(size),
                "{j}"
            );
        } else {
            // Chunks that mix cameras are fetched whole: more, but the same run.
            assert!(fetched > allowed - archive::remote::SUFFIX_BYTES, "{j}");
        }
    }
}

#[test]
fn a_one_camera_run_names_its_camera_and_verify_reruns_it() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path();
    let site = three_camera_site(dir);
    let mut args: Vec<String> = ["ingest", "--site", s(&site), "--out", s(&dir.join("s"))]
        .iter()
        .map(|a| a.to_string())
        .collect();
    args.extend(["--fps".into(), "5".into(), "--chunk-per-camera".into()]);
    for c in ["cctv1", "uav1", "uav2"] {
        make_frames(&dir.join(c), 4, 160, 120, "jpg");
        args.push(format!("{c}={}", s(&dir.join(c))));
    }
    let argv: Vec<&str> = args.iter().map(String::as_str).collect();
    let session = PathBuf::from(ok(&argv).lines().last().expect("path").trim());
    let (one, j) = replay_camera(&[], s(&session), "uav2", &dir.join("one"));
    assert_eq!(j["frames"], 4);
    let all = replay_with(&session, "v1", &dir.join("all"));
    assert_ne!(one.file_name(), all.file_name(), "another run id");
    let shown = inspect(&one).to_string();
    assert!(shown.contains("uav2"), "{shown}");
    ok(&["verify", s(&one), "--session", s(&session)]);
}
