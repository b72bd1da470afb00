//! End-to-end tests of the audit jobs: `compare` of two detector versions, the HTML `report`
//! rendered in headless Chromium, signed manifests and `verify-report` (a changed byte, a
//! missing or extra file, a wrong key), `verify` of a run from its provenance, and the
//! refusals (mismatched sessions or annotations, a model gone from the registry, an existing
//! output directory).

mod common;
use common::*;
use std::path::{Path, PathBuf};

/// A simulated session, its truth, and runs of detector v1 and v2.
struct Fixture {
    _tmp: tempfile::TempDir,
    dir: PathBuf,
    session: PathBuf,
    gt: PathBuf,
    v1: PathBuf,
    v2: PathBuf,
}

fn fixture(scenario: &str, seed: u32) -> Fixture {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().to_path_buf();
    let (session, gt) = simulate(scenario, seed, &dir.join("sim"));
    let v1 = replay_with(&session, "v1", &dir.join("runs"));
    let v2 = replay_with(&session, "v2", &dir.join("runs"));
    Fixture {
        session,
        gt,
        v1,
        v2,
        dir,
        _tmp: tmp,
    }
}

fn keygen(dir: &Path) -> (PathBuf, PathBuf) {
    let key = dir.join("keys/auditor");
    let public = ok(&["keygen", "--out", s(&key)]);
    (key, PathBuf::from(public.trim()))
}

#[test]
fn compare_report_sign_and_verify() {
    require_models(&["detector/v1", "detector/v2"]);
    let f = fixture("busy-site", 3);
    let (key, public) = keygen(&f.dir);
    let metrics = f.dir.join("metrics");
    ok(&[
        "metrics",
        "--run",
        s(&f.v1),
        s(&f.v2),
        "--gt",
        s(&f.gt),
        "--out",
        s(&metrics),
        "--sign-key",
        s(&key),
    ]);
    let cmp = f.dir.join("compare");
    let mut args = compare_args(s(&f.v1), s(&f.v2), &[s(&f.gt)], s(&cmp));
    args.extend([
        "--resamples",
        "200",
        "--seed",
        "11",
        "--sign-key",
        s(&key),
        "--json",
    ]);
    let out = ok(&args);
    let json_text = out
        .rsplit_once("\n}")
        .map(|(a, _)| format!("{a}\n}}"))
        .expect("json");
    let j: serde_json::Value = serde_json::from_str(&json_text).expect("compare --json");
    assert_eq!(
        (j["sessions"].as_u64(), j["frames"].as_u64()),
        (Some(1), Some(300))
    );
    assert_eq!(j["seed"], 11);
    let ap = j["metrics"]
        .as_array()
        .expect("metrics")
        .iter()
        .find(|m| m["family"] == "coco" && m["metric"] == "AP")
        .expect("coco AP")
        .clone();
    let (a, b, d) = (
        ap["a"].as_f64().expect("a"),
        ap["b"].as_f64().expect("b"),
        ap["delta"].as_f64().expect("delta"),
    );
    assert!((b - a - d).abs() < 1e-12, "{ap}");
    let (lo, hi) = (
        ap["ci_low"].as_f64().expect("lo"),
        ap["ci_high"].as_f64().expect("hi"),
    );
    assert!(
        lo <= d && d <= hi,
        "the interval holds the point delta: {ap}"
    );
    assert!(
        b > a && ap["significant"] == true && ap["better"] == "b",
        "v2 is the better detector: {ap}"
    );
    // The same seed gives the same comparison.
    let again = ok(&[
        "compare",
        "--a",
        s(&f.v1),
        "--b",
        s(&f.v2),
        "--gt",
        s(&f.gt),
        "--out",
        s(&f.dir.join("compare2")),
        "--resamples",
        "200",
        "--seed",
        "11",
        "--json",
    ]);
    assert_eq!(out.lines().next(), again.lines().next());
    assert_eq!(
        sha256(&cmp.join("compare_summary.parquet")),
        sha256(&f.dir.join("compare2/compare_summary.parquet"))
    );
    check_tables(&cmp);

    let html = f.dir.join("report/report.html");
    ok(&[
        "report",
        "--metrics",
        s(&metrics),
        "--compare",
        s(&cmp),
        "--out",
        s(&html),
        "--sign-key",
        s(&key),
    ]);
    check_in_chromium(&html);
    for d in [&metrics, &cmp, &html.parent().expect("dir").to_path_buf()] {
        let v = ok(&["verify-report", s(d), "--pub", s(&public)]);
        assert!(v.contains("signature valid"), "{v}");
    }
    tampering_is_detected(&f.dir, &metrics, &public);
    refusals(&f, &cmp);
}

/// The comparison's tables, read back by pyarrow.
fn check_tables(cmp: &Path) {
    let Some(py) = python() else { return };
    let script = "import sys, pyarrow.parquet as pq\n\
s = pq.read_table(sys.argv[1]).to_pydict()\n\
assert len(s['metric']) == 9 and set(s['seed']) == {11} and set(s['resamples']) == {200}, s\n\
assert set(s['a_model_version']) == {'detector@v1'} and set(s['b_model_version']) == {'detector@v2'}\n\
r = pq.read_table(sys.argv[2]).to_pydict()\n\
kinds = set(r['kind'])\n\
assert kinds <= {'missed_by_b', 'found_by_b', 'new_false_positive_b', 'fixed_false_positive_b', 'verdict_changed'}, kinds\n\
assert len(r['kind']) > 0\n\
print(len(r['kind']))\n";
    let o = std::process::Command::new(py)
        .args([
            "-c",
            script,
            s(&cmp.join("compare_summary.parquet")),
            s(&cmp.join("regressions.parquet")),
        ])
        .output()
        .expect("python");
    assert!(o.status.success(), "{}", stderr(&o));
}

/// The report renders in headless Chromium with every section and its plots; the
/// screenshot is kept under target/test-artifacts/.
fn check_in_chromium(html: &Path) {
    let chromium = Path::new("/usr/bin/chromium");
    if !chromium.is_file() {
        assert!(
            !strict(),
            "chromium is missing: the set-up step installs it"
        );
        eprintln!("skipping the Chromium check: /usr/bin/chromium is not installed");
        return;
    }
    let url = format!("file://{}", s(html));
    let flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--no-first-run",
    ];
    let dom = std::process::Command::new(chromium)
        .args(flags)
        .args(["--dump-dom", &url])
        .output()
        .expect("chromium runs");
    assert!(dom.status.success(), "{}", stderr(&dom));
    let dom = stdout(&dom);
    for id in [
        "summary",
        "ap-bars",
        "pr-curves",
        "proximity",
        "prediction",
        "verdicts",
        "ab-deltas",
        "provenance",
    ] {
        assert!(
            dom.contains(&format!("id=\"{id}\"")),
            "section {id} rendered"
        );
    }
    assert!(dom.matches("<svg").count() >= 5, "plots rendered as SVG");
    assert!(dom.contains("detector@v1") && dom.contains("detector@v2"));
    let shots = root().join("target/test-artifacts");
    std::fs::create_dir_all(&shots).expect("mkdir");
    let shot = shots.join("audit-report.png");
    let o = std::process::Command::new(chromium)
        .args(flags)
        .args([
            &format!("--screenshot={}", s(&shot)),
            "--window-size=1280,4000",
            &url,
        ])
        .output()
        .expect("chromium runs");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(std::fs::metadata(&shot)
        .map(|m| m.len() > 10_000)
        .unwrap_or(false));
}

fn tampering_is_detected(dir: &Path, metrics: &Path, public: &Path) {
    let copy = |name: &str| {
        let to = dir.join(name);
        copy_tree(metrics, &to);
        to
    };
    let run_dir = std::fs::read_dir(metrics)
        .expect("metrics")
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.is_dir())
        .expect("a run's folder");
    let table = PathBuf::from(run_dir.file_name().expect("name")).join("detection_summary.parquet");
    let changed = copy("changed");
    let mut bytes = std::fs::read(changed.join(&table)).expect("read");
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    std::fs::write(changed.join(&table), bytes).expect("write");
    fails(
        &["verify-report", s(&changed), "--pub", s(public)],
        &["changed file", "detection_summary.parquet"],
    );
    let missing = copy("missing");
    std::fs::remove_file(missing.join(&table)).expect("rm");
    fails(
        &["verify-report", s(&missing), "--pub", s(public)],
        &["missing file"],
    );
    let extra = copy("extra");
    std::fs::write(extra.join("note.txt"), "added later").expect("write");
    fails(
        &["verify-report", s(&extra), "--pub", s(public)],
        &["extra file note.txt"],
    );
    let (_, other) = keygen(&dir.join("other"));
    fails(
        &["verify-report", s(metrics), "--pub", s(&other)],
        &["does not verify", "wrong key"],
    );
    let manifest = copy("edited");
    let m = manifest.join("manifest.json");
    let text = std::fs::read_to_string(&m).expect("read");
    std::fs::write(
        &m,
        text.replacen("\"kind\": \"metrics\"", "\"kind\": \"metricz\"", 1),
    )
    .expect("write");
    fails(
        &["verify-report", s(&manifest), "--pub", s(public)],
        &["manifest was altered"],
    );
}

/// `sitecap compare --a A --b B --gt GT... --out DIR`.
fn compare_args<'a>(a: &'a str, b: &'a str, gts: &[&'a str], out: &'a str) -> Vec<&'a str> {
    let mut v = vec!["compare", "--a", a, "--b", b, "--gt"];
    v.extend_from_slice(gts);
    v.extend(["--out", out]);
    v
}

fn refusals(f: &Fixture, cmp: &Path) {
    // An output directory is never overwritten.
    let before = sha256(&cmp.join("compare_summary.parquet"));
    fails(
        &compare_args(s(&f.v1), s(&f.v2), &[s(&f.gt)], s(cmp)),
        &["not empty", "never overwrites"],
    );
    assert_eq!(before, sha256(&cmp.join("compare_summary.parquet")));
    // B over another session than A.
    let (lab_session, lab_gt) = simulate("lab", 1, &f.dir.join("lab"));
    let lab_run = replay_with(&lab_session, "v2", &f.dir.join("lab-runs"));
    let lab_run = s(&lab_run);
    let bad = f.dir.join("bad");
    fails(
        &compare_args(s(&f.v1), lab_run, &[s(&f.gt)], s(&bad)),
        &["same sessions", "only in A", "only in B"],
    );
    // Annotations of another session only.
    fails(
        &compare_args(s(&f.v1), s(&f.v2), &[s(&lab_gt)], s(&bad)),
        &["no --gt annotation layer is of session"],
    );
    // Two annotation layers of one session: A and B would not be scored alike.
    let gt_copy = f.dir.join("gt-copy.gt.mcap");
    std::fs::copy(&f.gt, &gt_copy).expect("copy");
    fails(
        &compare_args(s(&f.v1), s(&f.v2), &[s(&f.gt), s(&gt_copy)], s(&bad)),
        &["two annotation layers"],
    );
    assert!(!bad.exists(), "nothing written by a refused comparison");
}

#[test]
fn verify_reproduces_a_run_or_names_what_stops_it() {
    require_models(&["detector/v1", "detector/v2"]);
    let f = fixture("lab", 2);
    let o = ok(&["verify", s(&f.v1)]);
    assert!(o.contains("reproduced bit for bit"), "{o}");
    let o = ok(&["verify", s(&f.v2), "--session", s(&f.session)]);
    assert!(o.contains("reproduced bit for bit"), "{o}");
    // A registry without v2: verify names the model and stops.
    let registry = f.dir.join("registry");
    copy_tree(
        &root().join("models/detector/v1"),
        &registry.join("detector/v1"),
    );
    fails(
        &["verify", s(&f.v2), "--models", s(&registry)],
        &["detector@v2", "cannot reproduce the run, stopping"],
    );
    // A run away from its session: the session is named, with the option that gives it.
    let lone = f.dir.join("lone/deeper/run.mcap");
    std::fs::create_dir_all(lone.parent().expect("parent")).expect("mkdir");
    std::fs::copy(&f.v1, &lone).expect("copy");
    fails(
        &["verify", s(&lone)],
        &["is not beside the run or in its parent directories; give it with --session"],
    );
    // A layer given for a role the run did not read from a layer.
    fails(
        &["verify", s(&f.v1), "--tracks-from", s(&f.gt)],
        &["--tracks-from is given, but the run read no tracks from an annotation layer"],
    );
    // A run whose bytes were altered after the fact: the first differing message is named.
    let tampered = f.dir.join("runs/tampered.mcap");
    tamper_one_message(&f.v1, &tampered);
    fails(
        &["verify", s(&tampered)],
        &["not reproduced", "message", "contents differ"],
    );
}

/// Copies a run, rewriting one objects message's score (a real, valid MCAP file).
fn tamper_one_message(from: &Path, to: &Path) {
    let bytes = std::fs::read(from).expect("read");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(to).expect("create"),
    ))
    .expect("writer");
    let summary = mcap::Summary::read(&bytes)
        .expect("summary")
        .expect("has a summary");
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(&bytes, idx).expect("metadata");
        w.write_metadata(&m).expect("metadata");
    }
    let mut done = false;
    for m in mcap::MessageStream::new(&bytes).expect("stream") {
        let mut m = m.expect("message");
        if !done && m.channel.topic.ends_with("/objects") {
            use prost::Message;
            let mut f = schemas::proto::FrameObjects::decode(&m.data[..]).expect("decode");
            if let Some(o) = f.objects.first_mut() {
                o.score *= 0.5;
                m.data = std::borrow::Cow::Owned(f.encode_to_vec());
                done = true;
            }
        }
        w.write(&m).expect("write");
    }
    w.finish().expect("finish");
    assert!(done, "the run has a detection to alter");
}

#[test]
fn make_demo_runs_end_to_end() {
    require_models(&["detector/v1", "detector/v2"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("demo");
    let o = std::process::Command::new("bash")
        .arg(root().join("scripts/demo.sh"))
        .env("SITECAP_DEMO_OUT", &out)
        .env("CARGO_TARGET_DIR", target_dir())
        .output()
        .expect("bash runs");
    let err = stderr(&o);
    assert!(o.status.success(), "demo failed:\n{err}");
    for step in [
        "simulate busy-site",
        "replay with detector v2",
        "replay the full roadmap",
        "replay with reference-v3",
        "compare v2 with v3",
        "report (HTML, signed)",
        "verify-report report",
    ] {
        assert!(err.contains(step), "the demo times {step:?}:\n{err}");
    }
    assert!(
        err.contains("reproduced bit for bit") && err.contains("signature valid"),
        "{err}"
    );
    assert!(
        err.contains("Foxglove"),
        "the demo says how to open the files in Foxglove"
    );
    let report = PathBuf::from(stdout(&o).trim());
    assert!(
        report.is_file() && report.starts_with(&out),
        "{}",
        report.display()
    );
    // A folder the demo did not make is never deleted.
    let precious = tmp.path().join("precious");
    std::fs::create_dir_all(&precious).expect("mkdir");
    std::fs::write(precious.join("keep.txt"), "mine").expect("write");
    let o = std::process::Command::new("bash")
        .arg(root().join("scripts/demo.sh"))
        .env("SITECAP_DEMO_OUT", &precious)
        .env("CARGO_TARGET_DIR", target_dir())
        .output()
        .expect("bash runs");
    assert!(!o.status.success() && precious.join("keep.txt").is_file());
}

/// The target directory this test binary was built in (the demo uses its sitecap).
fn target_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_sitecap"))
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .expect("target dir")
}
