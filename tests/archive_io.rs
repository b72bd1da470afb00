//! The top-level commands and the archive: `--archive URI` on ingest, replay, metrics,
//! compare and report (outputs pushed into a store, nothing written when the store is
//! unreachable or refuses the credentials), and stored objects as inputs of inspect,
//! replay, metrics and verify (fetched whole and verified into the object cache), against
//! a local store and a real S3 server (moto's, started here).

mod common;
#[path = "../archive/tests/support/mod.rs"]
mod support;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Output;

/// A sitecap command with its own catalog and cache, in `env`.
struct Env {
    vars: Vec<(String, String)>,
}

impl Env {
    fn new(tmp: &Path, mut vars: Vec<(String, String)>) -> Env {
        vars.push(("SITECAP_CATALOG".into(), s(&tmp.join("c.sqlite")).into()));
        vars.push(("SITECAP_CACHE_DIR".into(), s(&tmp.join("cache")).into()));
        Env { vars }
    }

    fn run(&self, args: &[&str]) -> Output {
        let mut c = sitecap();
        c.args(args);
        for (k, v) in &self.vars {
            c.env(k, v);
        }
        c.output().expect("sitecap runs")
    }

    fn ok(&self, args: &[&str]) -> Output {
        let o = self.run(args);
        assert!(
            o.status.success(),
            "sitecap {args:?} failed:\n{}",
            stderr(&o)
        );
        o
    }

    fn last_line(&self, args: &[&str]) -> String {
        let o = self.ok(args);
        stdout(&o).lines().last().expect("a last line").to_string()
    }

    /// The ids of the sessions `archive ls` lists.
    fn session_ids(&self, uri: &str) -> Vec<String> {
        let o = self.ok(&["archive", "ls", "--archive", uri, "--json"]);
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("ls json");
        v.as_array()
            .expect("rows")
            .iter()
            .map(|r| r["id"].as_str().expect("id").to_string())
            .collect()
    }
}

fn pipeline(name: &str) -> PathBuf {
    root().join(format!("examples/pipeline-{name}.toml"))
}

/// Every output command with `--archive`, then stored objects as inputs.
fn outputs_and_inputs(env: &Env, uri: &str, dir: &Path) {
    env.ok(&["archive", "init", uri]);
    // ingest
    let frames = dir.join("frames");
    make_frames(&frames, 6, 160, 120, "jpg");
    let site = site_file();
    let ingested = PathBuf::from(env.last_line(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&dir.join("ing")),
        "--fps",
        "5",
        "--archive",
        uri,
        s(&frames),
    ]));
    let ingested_id = sha256(&ingested);
    assert!(env.session_ids(uri).contains(&ingested_id));
    // replay, metrics, compare, report
    let (session, gt) = simulate("lab", 1, &dir.join("sim"));
    let sid = sha256(&session);
    env.ok(&["archive", "push", "--archive", uri, s(&session), s(&gt)]);
    let run = PathBuf::from(env.last_line(&[
        "replay",
        "--session",
        s(&session),
        "--pipeline",
        s(&pipeline("v1")),
        "--out",
        s(&dir.join("runs")),
        "--archive",
        uri,
    ]));
    let run_sha = sha256(&run);
    let metrics = dir.join("metrics");
    env.ok(&[
        "metrics",
        "--run",
        s(&run),
        "--gt",
        s(&gt),
        "--out",
        s(&metrics),
        "--archive",
        uri,
    ]);
    let cmp = dir.join("compare");
    env.ok(&[
        "compare",
        "--a",
        s(&run),
        "--b",
        s(&run),
        "--gt",
        s(&gt),
        "--out",
        s(&cmp),
        "--resamples",
        "50",
        "--archive",
        uri,
    ]);
    let report = dir.join("report");
    let pushed = env.ok(&[
        "report",
        "--metrics",
        s(&metrics),
        "--compare",
        s(&cmp),
        "--out",
        s(&report.join("report.html")),
        "--archive",
        uri,
    ]);
    assert!(stderr(&pushed).contains("pushed to"), "{}", stderr(&pushed));
    let report_sha = sha256(&report.join("manifest.json"));
    let show = stdout(&env.ok(&["archive", "show", "--archive", uri, &report_sha]));
    for (what, sha) in [("session", &sid), ("run", &run_sha)] {
        assert!(
            show.contains(sha.as_str()),
            "the report's lineage names its {what}:\n{show}"
        );
    }
    for d in [&metrics, &cmp] {
        let sha = sha256(&d.join("manifest.json"));
        assert!(
            show.contains(&sha),
            "the report's lineage names {}:\n{show}",
            d.display()
        );
    }
    env.ok(&["archive", "verify", "--archive", uri]);

    // Stored objects as inputs: inspect by key, replay by id prefix, verify, metrics.
    let by_key = format!("{uri}/sessions/{sid}.mcap");
    let o = env.ok(&["inspect", &by_key, "--json"]);
    let j: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("inspect json");
    assert_eq!(j["file_sha256"], sid.as_str());
    assert!(stderr(&o).contains("fetched"), "{}", stderr(&o));
    let again = env.ok(&["inspect", &by_key]);
    assert!(
        stderr(&again).contains("in the object cache"),
        "{}",
        stderr(&again)
    );
    let rerun = PathBuf::from(env.last_line(&[
        "replay",
        "--session",
        &format!("{uri}/{}", &sid[..12]),
        "--pipeline",
        s(&pipeline("v1")),
        "--out",
        s(&dir.join("runs2")),
    ]));
    assert_eq!(
        sha256(&rerun),
        run_sha,
        "a replay of the stored session is the same run"
    );
    let stored_run = format!("{uri}/runs/{run_sha}.mcap");
    let v = env.ok(&["verify", &stored_run, "--session", &by_key]);
    assert!(
        stdout(&v).contains("reproduced bit for bit"),
        "{}",
        stdout(&v)
    );
    let gt_sha = sha256(&gt);
    env.ok(&[
        "metrics",
        "--run",
        &stored_run,
        "--gt",
        &format!("{uri}/annotations/{gt_sha}.mcap"),
        "--out",
        s(&dir.join("metrics2")),
    ]);
    let run_dir = run_dir_name(&metrics);
    let tables = listing(&metrics.join(&run_dir));
    assert!(!tables.is_empty());
    for t in &tables {
        assert_eq!(
            sha256(&metrics.join(&run_dir).join(t)),
            sha256(&dir.join("metrics2").join(&run_dir).join(t)),
            "{t}: the same scores from the stored run and annotations"
        );
    }
    let missing = env.run(&[
        "inspect",
        &format!("{uri}/sessions/{}.mcap", "0".repeat(64)),
    ]);
    assert!(!missing.status.success());
    assert!(
        stderr(&missing).contains("no such object"),
        "{}",
        stderr(&missing)
    );
}

/// The one run folder of a metrics directory.
fn run_dir_name(metrics: &Path) -> String {
    std::fs::read_dir(metrics)
        .expect("metrics dir")
        .filter_map(|e| e.ok())
        .find(|e| e.path().is_dir())
        .expect("a run folder")
        .file_name()
        .to_string_lossy()
        .into_owned()
}

/// Inputs of the commands that are refused: made without any store.
struct Inputs {
    frames: PathBuf,
    session: PathBuf,
    gt: PathBuf,
    run: PathBuf,
    metrics: PathBuf,
}

fn inputs(dir: &Path) -> Inputs {
    let (session, gt) = simulate("lab", 2, &dir.join("sim-bad"));
    let frames = dir.join("frames-bad");
    make_frames(&frames, 3, 160, 120, "jpg");
    let run = replay_with(&session, "v1", &dir.join("runs-bad"));
    let metrics = dir.join("metrics-bad");
    ok(&[
        "metrics",
        "--run",
        s(&run),
        "--gt",
        s(&gt),
        "--out",
        s(&metrics),
    ]);
    Inputs {
        frames,
        session,
        gt,
        run,
        metrics,
    }
}

/// Each output command against a store it cannot use: a clear error naming `--archive`,
/// exit code non-zero, and neither `--out` nor anything in the store written.
fn refused(env: &Env, uri: &str, i: &Inputs, dir: &Path, needle: &str) {
    let Inputs {
        frames,
        session,
        gt,
        run,
        metrics,
    } = i;
    let site = site_file();
    let out = |n: &str| dir.join(format!("refused-{n}"));
    let cases: Vec<(&str, Vec<String>)> = vec![
        (
            "ingest",
            vec![
                "ingest".into(),
                "--site".into(),
                s(&site).into(),
                "--out".into(),
                s(&out("ingest")).into(),
                "--fps".into(),
                "5".into(),
                s(frames).into(),
            ],
        ),
        (
            "replay",
            vec![
                "replay".into(),
                "--session".into(),
                s(session).into(),
                "--pipeline".into(),
                s(&pipeline("v1")).into(),
                "--out".into(),
                s(&out("replay")).into(),
            ],
        ),
        (
            "metrics",
            vec![
                "metrics".into(),
                "--run".into(),
                s(run).into(),
                "--gt".into(),
                s(gt).into(),
                "--out".into(),
                s(&out("metrics")).into(),
            ],
        ),
        (
            "compare",
            vec![
                "compare".into(),
                "--a".into(),
                s(run).into(),
                "--b".into(),
                s(run).into(),
                "--gt".into(),
                s(gt).into(),
                "--out".into(),
                s(&out("compare")).into(),
                "--resamples".into(),
                "20".into(),
            ],
        ),
        (
            "report",
            vec![
                "report".into(),
                "--metrics".into(),
                s(metrics).into(),
                "--out".into(),
                s(&out("report").join("report.html")).into(),
            ],
        ),
    ];
    for (name, mut args) in cases {
        args.extend(["--archive".to_string(), uri.to_string()]);
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = env.run(&args);
        let err = stderr(&o);
        assert!(!o.status.success(), "{name} with a bad store succeeded");
        assert!(
            err.contains("--archive")
                && err.contains(needle)
                && err.contains("nothing was written"),
            "{name}: the error names the store and what is wrong:\n{err}"
        );
        assert!(
            !out(name).exists(),
            "{name} wrote {} anyway",
            out(name).display()
        );
    }
}

#[test]
fn outputs_into_a_local_store_and_inputs_from_it() {
    let tmp = tempfile::tempdir().expect("tmp");
    let env = Env::new(tmp.path(), Vec::new());
    // file:// marks the URI forms of stored objects (a plain path is a local file).
    let store = format!("file://{}", s(&tmp.path().join("store")));
    outputs_and_inputs(&env, &store, tmp.path());
    // A directory that is no store: refused before any work.
    let not_a_store = tmp.path().join("not-a-store");
    std::fs::create_dir_all(&not_a_store).expect("dir");
    let i = inputs(tmp.path());
    refused(
        &env,
        s(&not_a_store),
        &i,
        &tmp.path().join("r1"),
        "not a sitecap store",
    );
    assert_eq!(
        std::fs::read_dir(&not_a_store).expect("dir").count(),
        0,
        "nothing written into the directory"
    );
}

#[test]
fn outputs_into_s3_and_inputs_from_it() {
    let tmp = tempfile::tempdir().expect("tmp");
    let s3 = support::S3Server::start();
    let env = Env::new(tmp.path(), s3.env(&s3.endpoint));
    let uri = s3.uri("io");
    outputs_and_inputs(&env, &uri, tmp.path());
    let before = env.session_ids(&uri);
    // The wrong secret key: the server refuses the signature.
    let mut wrong = s3.env(&s3.endpoint);
    wrong.retain(|(k, _)| k != "AWS_SECRET_ACCESS_KEY");
    wrong.push(("AWS_SECRET_ACCESS_KEY".into(), "not-the-secret".into()));
    let bad = Env::new(&tmp.path().join("bad"), wrong);
    let i = inputs(tmp.path());
    refused(
        &bad,
        &uri,
        &i,
        &tmp.path().join("r1"),
        "refused the credentials",
    );
    // A server that is not there.
    let gone = format!("http://127.0.0.1:{}", support::free_port());
    let unreachable = Env::new(&tmp.path().join("gone"), s3.env(&gone));
    refused(
        &unreachable,
        &uri,
        &i,
        &tmp.path().join("r2"),
        "error sending request",
    );
    assert_eq!(env.session_ids(&uri), before, "nothing new in the store");
}
