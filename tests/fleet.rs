//! `sitecap fleet` on a real local Ray cluster (started by the driver, two worker CPUs)
//! against a real S3 server (moto's, behind a proxy that can refuse connections): 20 short
//! simulated sessions and a poison one. Checks that every run equals a local `sitecap
//! replay` byte for byte, that merged metrics and the comparison equal local ones, and the
//! faults: the store unreachable at start (retried with backoff), the driver killed
//! mid-job (a rerun does only the missing work), workers killed mid-task (Ray retries),
//! and the poison session (named, the rest complete, exit 1).

mod common;
#[path = "../archive/tests/support/mod.rs"]
mod support;

use common::*;
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const SESSIONS: u32 = 20;
const SITE: &str = "--site sim-busy-site";

/// The set-up's Python with Ray, or None (a failure under SITECAP_STRICT).
fn ray_python() -> Option<PathBuf> {
    let py = python()?;
    let has_ray = Command::new(&py)
        .args(["-c", "import ray"])
        .status()
        .is_ok_and(|s| s.success());
    if !has_ray {
        assert!(
            !strict(),
            "ray is missing from {}: run `make setup`",
            py.display()
        );
        eprintln!(
            "skipped: ray is not installed in {} (make setup)",
            py.display()
        );
        return None;
    }
    Some(py)
}

struct Fleet {
    py: PathBuf,
    env: Vec<(String, String)>,
}

impl Fleet {
    fn command(&self, args: &[&str]) -> Command {
        let mut c = Command::new(&self.py);
        c.args(["-m", "sitecap.fleet"]).args(args);
        c.env("PYTHONPATH", root().join("python"));
        c.env("SITECAP_BIN", env!("CARGO_BIN_EXE_sitecap"));
        c.env("RAY_local_fs_capacity_threshold", "0.999");
        c.envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
        c
    }

    fn run(&self, args: &[&str]) -> Output {
        self.command(args).output().expect("the fleet driver runs")
    }

    fn sitecap(&self, args: &[&str]) -> String {
        let mut c = sitecap();
        c.args(args)
            .envs(self.env.iter().map(|(k, v)| (k.as_str(), v.as_str())));
        let o = c.output().expect("sitecap runs");
        assert!(o.status.success(), "sitecap {args:?}: {}", stderr(&o));
        stdout(&o)
    }

    /// Session id -> run file sha256 of the pipeline in the store.
    fn stored_runs(&self, uri: &str, pipeline_sha: &str) -> BTreeMap<String, String> {
        let out = self.sitecap(&[
            "archive",
            "find",
            "--archive",
            uri,
            "--pipeline",
            pipeline_sha,
            "--json",
        ]);
        let rows: Vec<serde_json::Value> = serde_json::from_str(&out).expect("find json");
        rows.iter()
            .map(|r| {
                (
                    r["session_id"].as_str().unwrap().into(),
                    r["sha256"].as_str().unwrap().into(),
                )
            })
            .collect()
    }
}

/// A session whose sha256 names it but one of whose chunks is damaged.
fn poison(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("tests/data/fleet-short.toml")).unwrap();
    let scenario = dir.join("poison.toml");
    std::fs::write(
        &scenario,
        text.replace("name = \"busy-site\"", "name = \"poison-site\""),
    )
    .unwrap();
    let (session, _) = simulate(s(&scenario), 1, &dir.join("p"));
    let mut bytes = std::fs::read(&session).unwrap();
    let at = bytes.len() * 6 / 10;
    bytes[at..at + 64].fill(0);
    let id = hex::encode(<sha2::Sha256 as sha2::Digest>::digest(&bytes));
    let path = dir.join(format!("{id}.mcap"));
    std::fs::write(&path, bytes).unwrap();
    path
}

fn pipeline_sha(p: &Path) -> String {
    sha256(p)
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "{what} within {limit:?}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// What a metrics or compare directory holds: its manifest's outputs (every file's path and
/// sha256) and inputs less their paths (the fleet's name store objects, the local ones
/// local files).
fn dir_contents(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("manifest.json")).expect("a manifest");
    let m: serde_json::Value = serde_json::from_str(&text).expect("manifest json");
    let mut inputs = m["inputs"].clone();
    for i in inputs.as_array_mut().expect("inputs") {
        i.as_object_mut().expect("an input").remove("path");
    }
    assert!(!m["outputs"].as_array().expect("outputs").is_empty());
    serde_json::json!({"inputs": inputs, "outputs": m["outputs"]})
}

#[test]
fn fleet_runs_equal_local_runs_through_faults() {
    let Some(py) = ray_python() else { return };
    require_models(&["detector/v1"]);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let server = support::S3Server::start();
    let proxy = support::CuttingProxy::start(server.port);
    let mut env = server.env(&proxy.endpoint());
    env.push(("SITECAP_CATALOG".into(), s(&dir.join("c.sqlite")).into()));
    env.push(("SITECAP_CACHE_DIR".into(), s(&dir.join("cache")).into()));
    let fleet = Fleet { py, env };
    let uri = server.uri("fleet");

    // Sessions, local runs (one process) and local metrics, in session-id order.
    let scenario = root().join("tests/data/fleet-short.toml");
    let mut local = BTreeMap::new();
    for seed in 1..=SESSIONS {
        let (session, gt) = simulate(s(&scenario), seed, &dir.join("sim"));
        local.insert(sha256(&session), (session, gt));
    }
    let bad = poison(dir);
    let p = root().join("examples/pipeline-v1.toml");
    let models = root().join("models");
    let mut args = vec!["replay".to_string()];
    for (session, _) in local.values() {
        args.extend(["--session".into(), s(session).into()]);
    }
    args.extend(
        [
            "--pipeline",
            s(&p),
            "--out",
            s(&dir.join("local")),
            "--models",
            s(&models),
        ]
        .map(String::from),
    );
    let runs: Vec<String> = ok(&args.iter().map(String::as_str).collect::<Vec<_>>())
        .lines()
        .last()
        .unwrap()
        .split(' ')
        .map(String::from)
        .collect();
    let mut margs = vec!["metrics".to_string()];
    for r in &runs {
        margs.extend(["--run".into(), r.clone()]);
    }
    for (_, gt) in local.values() {
        margs.extend(["--gt".into(), s(gt).into()]);
    }
    margs.extend(["--out".into(), s(&dir.join("local-m")).into()]);
    ok(&margs.iter().map(String::as_str).collect::<Vec<_>>());
    let local_runs: BTreeMap<String, String> = runs
        .iter()
        .map(|r| sha256(Path::new(r)))
        .map(|h| (h, String::new()))
        .collect();

    // The store: every session and annotation layer, and the poison session.
    fleet.sitecap(&["archive", "init", &uri]);
    let mut push = vec!["archive", "push", "--archive", &uri, s(&bad)];
    for (session, gt) in local.values() {
        push.extend([s(session), s(gt)]);
    }
    fleet.sitecap(&push);

    // 1. The store unreachable when the job starts, back after 3 s: the driver's queries
    //    retry with backoff. Then the driver is killed once 5 runs are in.
    let job = [
        "replay",
        "--archive",
        &uri,
        "--pipeline",
        s(&p),
        "--models",
        s(&models),
        "--workers",
        "2",
        "--json",
    ];
    proxy.go_down();
    let direct = server.env(&server.endpoint);
    let catalog = vec![("SITECAP_CATALOG".into(), s(&dir.join("c2.sqlite")).into())];
    let check = Fleet {
        py: fleet.py.clone(),
        env: [direct, catalog].concat(),
    };
    let mut driver = fleet.command(&job);
    driver
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    let mut child = driver.spawn().expect("start the driver");
    std::thread::sleep(Duration::from_secs(3));
    proxy.restore();
    let psha = pipeline_sha(&p);
    wait_for("5 runs in the store", Duration::from_secs(240), || {
        check.stored_runs(&uri, &psha).len() >= 5
    });
    // The driver's whole process group: the driver and its local Ray.
    let _ = Command::new("kill")
        .args(["-KILL", &format!("-{}", child.id())])
        .status();
    let _ = child.wait();
    let before = check.stored_runs(&uri, &psha);

    // 2. The rerun: only the missing work, two workers killed mid-task (retried), the
    //    poison session named, exit 1.
    let kills = dir.join("kills");
    std::fs::create_dir_all(&kills).unwrap();
    let missing: Vec<&String> = local.keys().filter(|k| !before.contains_key(*k)).collect();
    for id in missing.iter().take(2) {
        std::fs::write(kills.join(format!("{id}.kill")), "").unwrap();
    }
    let mut rerun = fleet.command(&job);
    rerun.env("SITECAP_FLEET_KILL_ONCE", &kills);
    let o = rerun.output().expect("rerun");
    let (out, err) = (stdout(&o), stderr(&o));
    assert_eq!(o.status.code(), Some(1), "{out}\n{err}");
    let bad_id = bad.file_stem().unwrap().to_string_lossy().to_string();
    assert!(
        err.contains(&format!("failed: session {bad_id}: ")) && err.contains("CRC mismatch"),
        "{err}"
    );
    let summary: serde_json::Value = serde_json::from_str(&out).expect("summary json");
    assert_eq!(summary["skipped"], before.len(), "{out}");
    assert_eq!(
        summary["replayed"],
        SESSIONS as usize - before.len(),
        "{out}"
    );
    assert_eq!(summary["failed"], serde_json::json!([bad_id]));
    for id in missing.iter().take(2) {
        assert!(
            kills.join(format!("{id}.killed")).exists(),
            "the worker of {id} was killed"
        );
    }

    // 3. Every stored run is the local run, byte for byte.
    let stored = check.stored_runs(&uri, &psha);
    assert_eq!(stored.len(), SESSIONS as usize);
    let stored_shas: BTreeMap<String, String> = stored
        .values()
        .map(|h| (h.clone(), String::new()))
        .collect();
    assert_eq!(stored_shas, local_runs);

    // 4. Merged metrics equal local metrics; the report reads them; compare likewise.
    let m = dir.join("fleet-m");
    let o = fleet.run(&[
        "metrics",
        "--archive",
        &uri,
        "--select",
        SITE,
        "--pipeline",
        s(&p),
        "--workers",
        "2",
        "--out",
        s(&m),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(dir_contents(&m), dir_contents(&dir.join("local-m")));
    ok(&[
        "report",
        "--metrics",
        s(&m),
        "--out",
        s(&dir.join("report/r.html")),
    ]);
    let c = dir.join("fleet-c");
    let o = fleet.run(&[
        "compare",
        "--archive",
        &uri,
        "--select",
        SITE,
        "--a",
        s(&p),
        "--b",
        s(&p),
        "--resamples",
        "50",
        "--out",
        s(&c),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut cargs = vec!["compare".to_string(), "--a".into()];
    cargs.extend(runs.iter().cloned());
    cargs.push("--b".into());
    cargs.extend(runs.iter().cloned());
    cargs.push("--gt".into());
    cargs.extend(local.values().map(|(_, gt)| s(gt).to_string()));
    cargs.extend(["--resamples", "50", "--out", s(&dir.join("local-c"))].map(String::from));
    ok(&cargs.iter().map(String::as_str).collect::<Vec<_>>());
    // Every output, compare.json included (it names runs by id, not by path), and the
    // inputs by sha256.
    assert_eq!(dir_contents(&c), dir_contents(&dir.join("local-c")));
    let names = |d: &Path| -> Vec<String> {
        let v = dir_contents(d);
        let outs = v["outputs"].as_array().unwrap().iter();
        outs.map(|o| o["path"].as_str().unwrap().to_string())
            .collect()
    };
    assert_eq!(
        names(&c),
        [
            "compare.json",
            "compare_summary.parquet",
            "regressions.parquet"
        ]
    );
}
