//! `sitecap archive` end to end, with the real binary: real sessions, runs, metrics and a
//! signed report pushed into a local store and into a real S3 server (moto's, started
//! here), catalog queries and lineage, concurrent pushes from several processes, a push
//! killed midway, a changed object.

mod common;
#[path = "../archive/tests/support/mod.rs"]
mod support;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Stdio;

/// `sitecap archive ...` with its own catalog file.
fn archive(catalog: &Path, env: &[(String, String)], args: &[&str]) -> std::process::Output {
    let mut c = sitecap();
    c.arg("archive").args(args).env("SITECAP_CATALOG", catalog);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("sitecap runs")
}

fn archive_ok(catalog: &Path, env: &[(String, String)], args: &[&str]) -> String {
    let o = archive(catalog, env, args);
    assert!(
        o.status.success(),
        "sitecap archive {args:?} failed:\n{}",
        stderr(&o)
    );
    stdout(&o)
}

/// `sitecap archive push --archive STORE PATHS...`'s stdout.
fn push(cat: &Path, store: &str, paths: &[&Path]) -> String {
    let mut args = vec!["push", "--archive", store];
    args.extend(paths.iter().map(|p| s(p)));
    archive_ok(cat, &[], &args)
}

/// `sitecap archive ls --archive STORE --json`, parsed.
fn ls_json(cat: &Path, env: &[(String, String)], store: &str) -> serde_json::Value {
    let out = archive_ok(cat, env, &["ls", "--archive", store, "--json"]);
    serde_json::from_str(&out).expect("ls --json")
}

struct Chain {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
    session: PathBuf,
    gt: PathBuf,
    run: PathBuf,
    metrics: PathBuf,
    report_dir: PathBuf,
}

/// simulate, replay with detector v1, signed metrics, signed report.
fn chain() -> Chain {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().to_path_buf();
    let (session, gt) = simulate("lab", 1, &dir.join("sim"));
    let run = replay_with(&session, "v1", &dir.join("runs"));
    let key = dir.join("keys/k");
    ok(&["keygen", "--out", s(&key)]);
    let metrics = dir.join("metrics");
    metrics_into(&run, &gt, &metrics, &["--sign-key", s(&key)]);
    let report_dir = dir.join("report");
    ok(&[
        "report",
        "--metrics",
        s(&metrics),
        "--out",
        s(&report_dir.join("report.html")),
        "--sign-key",
        s(&key),
    ]);
    Chain {
        _tmp: tmp,
        dir,
        session,
        gt,
        run,
        metrics,
        report_dir,
    }
}

fn sha_of_manifest(dir: &Path) -> String {
    sha256(&dir.join("manifest.json"))
}

#[test]
fn a_whole_chain_in_a_local_store_lineage_both_ways() {
    require_models(&["detector/v1"]);
    let c = chain();
    let store = c.dir.join("store");
    let cat = c.dir.join("catalog.sqlite");
    archive_ok(&cat, &[], &["init", s(&store)]);
    let pushed = push(
        &cat,
        s(&store),
        &[&c.session, &c.gt, &c.run, &c.metrics, &c.report_dir],
    );
    assert_eq!(
        pushed.lines().filter(|l| l.contains(" pushed ")).count(),
        5,
        "{pushed}"
    );
    let again = push(&cat, s(&store), &[&c.session, &c.report_dir]);
    assert_eq!(
        again
            .lines()
            .filter(|l| l.contains("already in the store"))
            .count(),
        2,
        "{again}"
    );

    let session_id = sha256(&c.session);
    let ls = ls_json(&cat, &[], s(&store));
    assert_eq!(ls[0]["id"], session_id.as_str());
    let none = archive_ok(
        &cat,
        &[],
        &["ls", "--archive", s(&store), "--site", "no-such-site"],
    );
    assert!(none.contains("0 session(s)"), "{none}");

    let report = sha_of_manifest(&c.report_dir);
    let metrics = sha_of_manifest(&c.metrics);
    let run_sha = sha256(&c.run);
    let show: serde_json::Value = serde_json::from_str(&archive_ok(
        &cat,
        &[],
        &["show", "--archive", s(&store), &report, "--json"],
    ))
    .unwrap();
    let inputs = show["inputs"].as_array().unwrap();
    let has = |sha: &str| inputs.iter().find(|n| n["sha256"] == sha).cloned();
    assert_eq!(
        has(&metrics).expect("the metrics directory")["in_store"],
        true
    );
    assert_eq!(has(&run_sha).expect("the run")["in_store"], true);
    assert_eq!(has(&session_id).expect("the session")["in_store"], true);
    let model = inputs
        .iter()
        .find(|n| n["role"] == "model")
        .expect("a model");
    assert_eq!(model["in_store"], false, "models are named, not stored");
    assert!(model["note"].as_str().unwrap().contains("detector@v1"));

    let down = archive_ok(&cat, &[], &["show", "--archive", s(&store), &session_id]);
    for kind in ["annotations", "run", "metrics", "report"] {
        assert!(
            down.lines().any(|l| l.trim_start().starts_with(kind)),
            "{kind} in:\n{down}"
        );
    }
    let covers = archive_ok(
        &cat,
        &[],
        &["find", "--archive", s(&store), "--covers", &run_sha],
    );
    assert!(covers.contains(&report), "{covers}");
    let runs = archive_ok(
        &cat,
        &[],
        &["find", "--archive", s(&store), "--model", "detector@v1"],
    );
    assert!(
        runs.contains(&run_sha) && runs.contains("1 found"),
        "{runs}"
    );
    let gts = archive_ok(
        &cat,
        &[],
        &["find", "--archive", s(&store), "--annotations", &session_id],
    );
    assert!(gts.contains(&sha256(&c.gt)), "{gts}");

    // The catalog rebuilt from the store alone gives the same answers.
    let before = archive_ok(
        &cat,
        &[],
        &["show", "--archive", s(&store), &report, "--json"],
    );
    std::fs::remove_file(&cat).unwrap();
    archive_ok(&cat, &[], &["reindex", "--archive", s(&store)]);
    assert_eq!(
        archive_ok(
            &cat,
            &[],
            &["show", "--archive", s(&store), &report, "--json"]
        ),
        before
    );

    // Pull everything back; the report directory verifies with its key.
    let back = c.dir.join("back");
    let pulled = archive_ok(
        &cat,
        &[],
        &[
            "pull",
            "--archive",
            s(&store),
            &session_id,
            &report,
            "--to",
            s(&back),
        ],
    );
    let mut lines = pulled.lines();
    let session_back = PathBuf::from(lines.next().unwrap());
    assert_eq!(sha256(&session_back), session_id);
    let report_back = PathBuf::from(lines.next().unwrap());
    assert_eq!(
        std::fs::read(report_back.join("report.html")).unwrap(),
        std::fs::read(c.report_dir.join("report.html")).unwrap()
    );
    ok(&[
        "verify-report",
        s(&report_back),
        "--pub",
        s(&c.dir.join("keys/k.pub")),
    ]);

    let verified = archive_ok(&cat, &[], &["verify", "--archive", s(&store), "--deep"]);
    assert!(
        verified.contains("0 problem(s), 0 missing input(s)"),
        "{verified}"
    );

    // A changed byte in a stored report file: verify names it and fails, pull refuses it.
    let html_sha = sha256(&c.report_dir.join("report.html"));
    let blob = store.join("blobs").join(&html_sha);
    let mut bytes = std::fs::read(&blob).unwrap();
    bytes[10] ^= 1;
    std::fs::write(&blob, bytes).unwrap();
    let o = archive(&cat, &[], &["verify", "--archive", s(&store), "--deep"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stdout(&o).contains(&format!("blobs/{html_sha}")),
        "{}",
        stdout(&o)
    );
    let o = archive(
        &cat,
        &[],
        &[
            "pull",
            "--archive",
            s(&store),
            &report,
            "--to",
            s(&c.dir.join("again")),
        ],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("damaged"), "{}", stderr(&o));
    assert!(!c
        .dir
        .join("again")
        .join(format!("report-{}", &report[..12]))
        .exists());
}

#[test]
fn inspect_and_read_in_place_from_s3_count_the_bytes() {
    let _env = support::ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let s3 = support::S3Server::start();
    let env = s3.env(&s3.endpoint);
    let cat = tmp.path().join("c.sqlite");
    let session = support::write_session_per_camera_chunks(
        &tmp.path().join("in"),
        &["cam1", "cam2", "cam3"],
        60,
        5,
        40_000,
    );
    let size = std::fs::metadata(&session).unwrap().len();
    let uri = s3.uri("site");
    archive_ok(&cat, &env, &["init", &uri]);
    archive_ok(&cat, &env, &["push", "--archive", &uri, s(&session)]);
    let sha = sha256(&session);
    let j: serde_json::Value = serde_json::from_str(&archive_ok(
        &cat,
        &env,
        &["inspect", "--archive", &uri, &sha[..12], "--json"],
    ))
    .unwrap();
    assert_eq!(j["layer"], "session");
    assert_eq!(j["topics"].as_array().unwrap().len(), 4);
    let fetched = j["fetched"]["bytes"].as_u64().unwrap();
    assert!(fetched < size / 10, "inspect fetched {fetched} of {size}");
    let cache = tmp.path().join("cache");
    let mut env_cache = env.clone();
    env_cache.push(("SITECAP_CACHE_DIR".into(), cache.display().to_string()));
    let read = |env: &[(String, String)]| -> serde_json::Value {
        serde_json::from_str(&archive_ok(
            &cat,
            env,
            &[
                "read",
                "--archive",
                &uri,
                &sha,
                "--topic",
                "/cam/cam3/image",
                "--json",
            ],
        ))
        .unwrap()
    };
    let cold = read(&env_cache);
    assert_eq!(cold["messages"], 60);
    let cold_bytes = cold["fetched"]["bytes"].as_u64().unwrap();
    assert!(
        cold_bytes < size / 2,
        "one camera of three fetched {cold_bytes} of {size}"
    );
    let warm = read(&env_cache);
    assert!(
        warm["fetched"]["bytes"].as_u64().unwrap() < cold_bytes / 4,
        "the chunk cache answered: {warm}"
    );
}

#[test]
fn concurrent_pushes_from_several_processes() {
    let _env = support::ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let s3 = support::S3Server::start();
    let env = s3.env(&s3.endpoint);
    let dir = tmp.path().join("in");
    let sessions: Vec<PathBuf> = (0..3)
        .map(|i| {
            support::write_session(
                &dir,
                support::Spec {
                    site: "north",
                    cameras: &[("cam", "cctv")],
                    start_ns: 1_000 + i,
                    frames: 40,
                    payload: 500_000,
                    chunk: 4 << 20,
                },
            )
        })
        .collect();
    for uri in [
        tmp.path().join("local").display().to_string(),
        s3.uri("many"),
    ] {
        let cat0 = tmp.path().join(format!("c0-{}.sqlite", uri.len()));
        archive_ok(&cat0, &env, &["init", &uri]);
        // Six processes at once: two pushing each session (the same object twice, and
        // different objects side by side), each with its own catalog.
        let children: Vec<_> = (0..6)
            .map(|i| {
                let mut c = sitecap();
                c.args(["archive", "push", "--archive", &uri, s(&sessions[i % 3])])
                    .env(
                        "SITECAP_CATALOG",
                        tmp.path().join(format!("c{i}-{}.sqlite", uri.len())),
                    )
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped());
                for (k, v) in &env {
                    c.env(k, v);
                }
                c.spawn().expect("spawn a push")
            })
            .collect();
        for child in children {
            let o = child.wait_with_output().unwrap();
            assert!(
                o.status.success(),
                "{uri}: a concurrent push failed:\n{}",
                stderr(&o)
            );
        }
        let ls = ls_json(&cat0, &env, &uri);
        assert_eq!(ls.as_array().unwrap().len(), 3, "{uri}: {ls}");
        let verified = archive_ok(&cat0, &env, &["verify", "--archive", &uri, "--deep"]);
        assert!(
            verified.contains("3 objects") && verified.contains("0 problem(s)"),
            "{uri}: {verified}"
        );
    }
}

#[test]
fn a_push_killed_midway_leaves_nothing_visible() {
    let tmp = tempfile::tempdir().unwrap();
    let store = tmp.path().join("store");
    let cat = tmp.path().join("c.sqlite");
    archive_ok(&cat, &[], &["init", s(&store)]);
    let big = support::write_session(
        &tmp.path().join("in"),
        support::Spec {
            cameras: &[("cam", "cctv")],
            start_ns: 5,
            frames: 200,
            payload: 1_000_000,
            chunk: 8 << 20,
            ..support::Spec::default()
        },
    );
    let mut child = sitecap()
        .args(["archive", "push", "--archive", s(&store), s(&big)])
        .env("SITECAP_CATALOG", &cat)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it once its upload has started writing under staging/.
    let start = std::time::Instant::now();
    while !store.join("staging").is_dir() && start.elapsed().as_secs() < 30 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    std::thread::sleep(std::time::Duration::from_millis(50));
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(!status.success(), "the push was killed before it finished");
    let ls = archive_ok(&cat, &[], &["ls", "--archive", s(&store)]);
    assert!(ls.contains("0 session(s)"), "{ls}");
    assert!(!store
        .join("sessions")
        .join(big.file_name().unwrap())
        .exists());
    push(&cat, s(&store), &[&big]);
    let ls = archive_ok(&cat, &[], &["ls", "--archive", s(&store)]);
    assert!(ls.contains("1 session(s)"), "{ls}");
}

#[test]
fn bad_store_uris_and_ids_get_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let cat = tmp.path().join("c.sqlite");
    let o = archive(
        &cat,
        &[],
        &["ls", "--archive", s(&tmp.path().join("nothing"))],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("archive init"), "{}", stderr(&o));
    let o = archive(&cat, &[], &["init", "gs://bucket/x"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("unknown scheme"), "{}", stderr(&o));
    let store = tmp.path().join("store");
    archive_ok(&cat, &[], &["init", s(&store)]);
    let o = archive(
        &cat,
        &[],
        &["show", "--archive", s(&store), "deadbeefdeadbeef"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no such object"), "{}", stderr(&o));
}
