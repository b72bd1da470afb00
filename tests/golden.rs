//! Golden outputs: the shipped scenarios simulated, replayed with the shipped pipelines,
//! scored and compared, every output checked against hashes recorded before the
//! "engine and scoring as libraries" redesign (issue #14). A redesign keeps behaviour, so
//! any difference here is a change of behaviour that must be named and justified.
//!
//! What is hashed:
//! - sessions and annotation layers: the whole file (their id is their sha256);
//! - runs: every record an independent reader (the `mcap` crate) finds, in file order,
//!   except the index and summary records, whose offsets move with the compressed sizes;
//!   the git commit the binary was built from is masked out of the records, since run
//!   provenance names it (the one byte change the redesign allows);
//! - metrics and compare directories: every Parquet table, byte for byte, and the `--json`
//!   report with the output directory's path masked. The relation family (its table and its
//!   `relation` keys) is new with the redesign and left out.
//!
//! `tests/data/golden.txt` holds the expected hashes. It was written by this test with
//! `SITECAP_GOLDEN_RECORD=1` from the code before the redesign; re-record it only for a
//! deliberate change of output, and name that change in the commit.

mod common;
use common::*;
use mcap::records::Record;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Hex sha256 of `bytes`.
fn hex_sha(bytes: &[u8]) -> String {
    hex::encode(Sha256::digest(bytes))
}

/// `data` with every occurrence of `needle` replaced by as many '0' bytes.
fn masked(data: &[u8], needle: &[u8]) -> Vec<u8> {
    let mut out = data.to_vec();
    if needle.is_empty() || data.len() < needle.len() {
        return out;
    }
    let mut i = 0;
    while i + needle.len() <= out.len() {
        if &out[i..i + needle.len()] == needle {
            out[i..i + needle.len()].fill(b'0');
            i += needle.len();
        } else {
            i += 1;
        }
    }
    out
}

/// The run's provenance names the commit as metadata `git_commit`; "" when the binary was
/// built outside git.
fn recorded_commit(records: &[Record<'_>]) -> String {
    records
        .iter()
        .find_map(|r| match r {
            Record::Metadata(m) => m.metadata.get("git_commit").cloned(),
            _ => None,
        })
        .unwrap_or_default()
}

/// A digest of every content record of an MCAP file, with `commit` masked.
fn content_digest(path: &Path) -> String {
    let bytes = std::fs::read(path).expect("read run");
    let records: Vec<Record<'_>> = mcap::read::ChunkFlattener::new(&bytes)
        .expect("an MCAP file")
        .map(|r| r.expect("a valid record"))
        .collect();
    let commit = recorded_commit(&records);
    let mut h = Sha256::new();
    let mut put = |tag: &str, parts: &[&[u8]]| {
        h.update(tag.as_bytes());
        for p in parts {
            h.update((p.len() as u64).to_le_bytes());
            h.update(p);
        }
    };
    let m = |d: &[u8]| masked(d, commit.as_bytes());
    for r in &records {
        match r {
            Record::Header(x) => put("header", &[x.profile.as_bytes(), x.library.as_bytes()]),
            Record::Schema { header, data } => put(
                "schema",
                &[
                    &header.id.to_le_bytes(),
                    header.name.as_bytes(),
                    header.encoding.as_bytes(),
                    data,
                ],
            ),
            Record::Channel(c) => {
                let meta = format!("{:?}", c.metadata);
                put(
                    "channel",
                    &[
                        &c.id.to_le_bytes(),
                        &c.schema_id.to_le_bytes(),
                        c.topic.as_bytes(),
                        c.message_encoding.as_bytes(),
                        meta.as_bytes(),
                    ],
                )
            }
            Record::Message { header, data } => put(
                "message",
                &[
                    &header.channel_id.to_le_bytes(),
                    &header.sequence.to_le_bytes(),
                    &header.log_time.to_le_bytes(),
                    &header.publish_time.to_le_bytes(),
                    &m(data),
                ],
            ),
            Record::Attachment { header, data, .. } => put(
                "attachment",
                &[
                    header.name.as_bytes(),
                    header.media_type.as_bytes(),
                    &header.log_time.to_le_bytes(),
                    &m(data),
                ],
            ),
            Record::Metadata(x) => {
                let meta = format!("{:?}", x.metadata);
                put("metadata", &[x.name.as_bytes(), &m(meta.as_bytes())])
            }
            _ => {}
        }
    }
    hex::encode(h.finalize())
}

/// Every Parquet table under `dir` (per-run folders included) with its hash, whole
/// (manifests carry the tool's commit, so they are left out), except the new relation
/// table.
fn parquet_hashes(label: &str, dir: &Path, into: &mut BTreeMap<String, String>) {
    let mut tables = Vec::new();
    parquet_files(dir, &mut tables);
    tables.sort();
    assert!(!tables.is_empty(), "{} has no Parquet table", dir.display());
    for p in tables {
        let rel = p
            .strip_prefix(dir)
            .expect("under dir")
            .to_string_lossy()
            .into_owned();
        let bytes = std::fs::read(&p).expect("read table");
        into.insert(format!("{label}/{rel}"), hex_sha(&bytes));
    }
}

fn parquet_files(dir: &Path, into: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read output dir") {
        let p = e.expect("entry").path();
        let name = p.file_name().expect("name").to_string_lossy().into_owned();
        if p.is_dir() {
            parquet_files(&p, into);
        } else if name.ends_with(".parquet") && !name.starts_with("relation") {
            // The relation family's table is a new output of the redesign.
            into.push(p);
        }
    }
}

/// A `--json` report with the test's temporary folder masked (it names its inputs and
/// outputs by path), and without the relation family
/// (a new output of the redesign: `relation` keys are left out wherever they appear).
fn json_hash(stdout: &str, tmp: &Path) -> String {
    let text = stdout.replace(s(tmp), "<TMP>");
    // The JSON, then any plain lines after it (compare prints its folder last).
    let mut canonical = String::new();
    let mut values = serde_json::Deserializer::from_str(&text).into_iter::<serde_json::Value>();
    while let Some(Ok(mut v)) = values.next() {
        drop_relation(&mut v);
        canonical.push_str(&v.to_string());
        canonical.push('\n');
    }
    assert!(!canonical.is_empty(), "--json prints JSON:\n{text}");
    canonical.push_str(&text[values.byte_offset()..]);
    hex_sha(canonical.as_bytes())
}

fn drop_relation(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.remove("relation");
            m.values_mut().for_each(drop_relation);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(drop_relation),
        _ => {}
    }
}

/// `sitecap replay` of `session` with `examples/pipeline-NAME.toml` and extra arguments.
fn replay(session: &Path, pipeline: &str, out: &Path, extra: &[&str]) -> PathBuf {
    let p = root().join(format!("examples/pipeline-{pipeline}.toml"));
    let args = replay_args(s(session), s(&p), s(out), extra);
    let o = ok(&args);
    PathBuf::from(o.lines().last().expect("the run's path"))
}

/// Records one run: its file name (the run id) and content digest.
fn note_run(label: &str, run: &Path, into: &mut BTreeMap<String, String>) {
    let name = run.file_name().expect("run name").to_string_lossy();
    into.insert(
        format!("{label}/run-id"),
        name.trim_end_matches(".mcap").into(),
    );
    into.insert(format!("{label}/content"), content_digest(run));
}

/// Records a session and its annotation layer.
fn note_session(label: &str, session: &Path, gt: &Path, into: &mut BTreeMap<String, String>) {
    into.insert(format!("{label}/session"), sha256(session));
    into.insert(format!("{label}/annotations"), sha256(gt));
}

/// busy-site seed 1, as `make demo` runs it: three runs, metrics of all three, compare.
fn busy_site(tmp: &Path, got: &mut BTreeMap<String, String>) {
    let (session, gt) = simulate("busy-site", 1, &tmp.join("sim"));
    note_session("busy-site-1", &session, &gt, got);
    let runs = tmp.join("runs");
    let v1 = replay(&session, "v1", &runs, &[]);
    let v2 = replay(&session, "v2", &runs, &[]);
    let full = replay(&session, "full", &runs, &["--keypoints-from", s(&gt)]);
    let predict = replay(&session, "predict", &runs, &[]);
    let roadmap = replay(&session, "roadmap", &runs, &[]);
    for (label, run) in [
        ("v1", &v1),
        ("v2", &v2),
        ("full", &full),
        ("predict", &predict),
        ("roadmap", &roadmap),
    ] {
        note_run(&format!("busy-site-1/{label}"), run, got);
    }
    let metrics = tmp.join("metrics");
    let all = [s(&v1), s(&v2), s(&full), s(&predict), s(&roadmap)];
    let mut args = vec!["metrics", "--run"];
    args.extend(all);
    args.extend(["--gt", s(&gt), "--out", s(&metrics), "--json"]);
    let out = ok(&args);
    got.insert("busy-site-1/metrics.json".into(), json_hash(&out, tmp));
    parquet_hashes("busy-site-1/metrics", &metrics, got);
    let compare = tmp.join("compare");
    let out = ok(&[
        "compare",
        "--a",
        s(&v1),
        "--b",
        s(&v2),
        "--gt",
        s(&gt),
        "--out",
        s(&compare),
        "--json",
    ]);
    got.insert("busy-site-1/compare.json".into(), json_hash(&out, tmp));
    parquet_hashes("busy-site-1/compare", &compare, got);
}

/// Another scenario with one pipeline (and the annotation layers that pipeline reads),
/// scored.
fn scenario(
    tmp: &Path,
    name: &str,
    seed: u32,
    pipeline: &str,
    with_gt: &[&str],
    got: &mut BTreeMap<String, String>,
) {
    let label = format!("{name}-{seed}");
    let (session, gt) = simulate(name, seed, &tmp.join(format!("sim-{label}")));
    note_session(&label, &session, &gt, got);
    let extra: Vec<&str> = with_gt.iter().flat_map(|flag| [*flag, s(&gt)]).collect();
    let run = replay(
        &session,
        pipeline,
        &tmp.join(format!("runs-{label}")),
        &extra,
    );
    note_run(&format!("{label}/{pipeline}"), &run, got);
    let metrics = tmp.join(format!("metrics-{label}"));
    let out = metrics_into(&run, &gt, &metrics, &["--json"]);
    got.insert(format!("{label}/metrics.json"), json_hash(&out, tmp));
    parquet_hashes(&format!("{label}/metrics"), &metrics, got);
}

fn golden_file() -> PathBuf {
    root().join("tests/data/golden.txt")
}

fn read_golden() -> BTreeMap<String, String> {
    let text = std::fs::read_to_string(golden_file()).expect("tests/data/golden.txt");
    text.lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (k, v) = l.split_once(' ').expect("`name hash` lines");
            (k.to_string(), v.trim().to_string())
        })
        .collect()
}

#[test]
fn shipped_scenarios_replay_score_and_compare_to_the_recorded_bytes() {
    for m in [
        "detector/v1",
        "detector/v2",
        "trajectory/v1",
        "relation/v2",
        "pose/v1",
    ] {
        let card = root().join(format!("models/{m}/card.toml"));
        assert!(
            card.is_file(),
            "{} is missing from the checkout",
            card.display()
        );
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let mut got = BTreeMap::new();
    busy_site(tmp.path(), &mut got);
    scenario(tmp.path(), "lab", 1, "v1", &[], &mut got);
    scenario(tmp.path(), "patterns", 1, "v2", &[], &mut got);
    scenario(
        tmp.path(),
        "cobot",
        1,
        "full",
        &["--tracks-from", "--keypoints-from"],
        &mut got,
    );
    if std::env::var_os("SITECAP_GOLDEN_RECORD").is_some_and(|v| v == "1") {
        let mut text = String::from(
            "# Golden output hashes (tests/golden.rs). Recorded before the redesign of issue #14.\n",
        );
        for (k, v) in &got {
            text.push_str(&format!("{k} {v}\n"));
        }
        std::fs::write(golden_file(), text).expect("write golden file");
        return;
    }
    let want = read_golden();
    let mut diffs = Vec::new();
    for (k, v) in &want {
        match got.get(k) {
            Some(g) if g == v => {}
            Some(g) => diffs.push(format!("{k}: recorded {v}, now {g}")),
            None => diffs.push(format!("{k}: recorded {v}, now absent")),
        }
    }
    for k in got.keys().filter(|k| !want.contains_key(*k)) {
        diffs.push(format!("{k}: new output, not recorded"));
    }
    assert!(
        diffs.is_empty(),
        "outputs differ from the recorded ones:\n{}",
        diffs.join("\n")
    );
    assert_eq!(
        got["busy-site-1/session"],
        "5e682ae6d087fa0b98483ed707ea794716dfdf809437da41fb1eeb58697d5b5c",
        "make demo's session id"
    );
}
