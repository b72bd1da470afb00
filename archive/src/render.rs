//! The text `sitecap archive` prints of each result (its `--json` is the result itself).
//! Every function returns whole lines, each ending in a newline.

use crate::catalog::{Lineage, LineageNode, SessionRow, Synced};
use crate::check::Checked;
use crate::inplace::{ReadReport, RemoteReport};
use crate::layout::Kind;
use crate::ops::{short, Archive, Found};
use crate::remote::Fetched;
use crate::store::Pushed;
use crate::utc::format_time;
use std::fmt::Write;

/// One line per object pushed (directory files left out).
pub fn pushed(all: &[Pushed]) -> String {
    let mut out = String::new();
    for p in all.iter().filter(|p| p.kind != Kind::Blob) {
        let what = if p.existed {
            "already in the store"
        } else {
            "pushed"
        };
        let _ = writeln!(
            out,
            "{}  {}  {}  {} ({} bytes)",
            p.sha256,
            p.kind.as_str(),
            what,
            p.path.display(),
            p.bytes
        );
    }
    out
}

/// The sessions' table, with a count.
pub fn sessions(rows: &[SessionRow]) -> String {
    let mut out = format!(
        "{:<64}  {:<12}  {:<20}  {:>9}  {:<16}  {:>12}\n",
        "session", "site", "start (UTC)", "duration", "cameras", "bytes"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:<64}  {:<12}  {:<20}  {:>8.1}s  {:<16}  {:>12}",
            r.id,
            r.site_id,
            format_time(r.start_ns),
            r.duration_s,
            r.cameras.join(","),
            r.bytes
        );
    }
    let _ = writeln!(out, "{} session(s)", rows.len());
    out
}

/// One line per row found, with a count.
pub fn found(found: &Found) -> String {
    let lines: Vec<String> = match found {
        Found::Annotations(rows) => rows
            .iter()
            .map(|r| {
                format!(
                    "{}  {}  {}  session {}",
                    r.sha256, r.name, r.source_format, r.session_id
                )
            })
            .collect(),
        Found::Reports(rows) => rows
            .iter()
            .map(|d| {
                let signed = if d.signed { "signed" } else { "unsigned" };
                format!("{}  {}  {signed}", d.sha256, d.kind)
            })
            .collect(),
        Found::Runs(rows) => rows
            .iter()
            .map(|r| {
                format!(
                    "{}  run {}  session {}  pipeline {}  {}",
                    r.sha256,
                    r.run_id,
                    short(&r.session_id),
                    short(&r.pipeline_sha256),
                    r.models.join(" ")
                )
            })
            .collect(),
    };
    let mut out = String::new();
    for l in &lines {
        let _ = writeln!(out, "{l}");
    }
    let _ = writeln!(out, "{} found", lines.len());
    out
}

/// What an object was made from and what was made from it, indented by depth.
pub fn lineage(l: &Lineage) -> String {
    let mut out = format!("{} {} {}\n", l.kind, l.sha256, l.note);
    lineage_section(&mut out, "made from", &l.inputs);
    lineage_section(&mut out, "used by", &l.dependents);
    out
}

fn lineage_section(out: &mut String, title: &str, nodes: &[LineageNode]) {
    let _ = writeln!(out, "{title}:");
    if nodes.is_empty() {
        out.push_str("  (none)\n");
    }
    for n in nodes {
        let there = if n.in_store {
            "in store"
        } else {
            "NOT in store"
        };
        let note = if n.note.is_empty() {
            String::new()
        } else {
            format!("  {}", n.note)
        };
        let indent = "  ".repeat(n.depth);
        let _ = writeln!(out, "{indent}{:<12} {}  {there}{note}", n.kind, n.sha256);
    }
}

/// Every problem and missing input, then the counts.
pub fn checked(store_uri: &str, c: &Checked, deep: bool) -> String {
    let mut out = String::new();
    for p in &c.problems {
        let _ = writeln!(out, "problem: {p}");
    }
    for m in &c.missing_inputs {
        let _ = writeln!(out, "missing: {m}");
    }
    let hashed = if deep {
        format!(", {} bytes re-hashed", c.bytes_hashed)
    } else {
        String::new()
    };
    let _ = writeln!(
        out,
        "{store_uri}: {} objects, {} directory files, {} signatures checked{hashed}; {} problem(s), {} missing input(s)",
        c.objects,
        c.files,
        c.signatures,
        c.problems.len(),
        c.missing_inputs.len()
    );
    out
}

pub fn reindexed(archive: &Archive, synced: &Synced) -> String {
    format!(
        "{}: {} objects indexed from {}\n",
        archive.catalog.path().display(),
        synced.added,
        archive.store.uri()
    )
}

pub fn read(r: &ReadReport) -> String {
    format!(
        "{} messages ({} bytes)\n{}",
        r.messages,
        r.message_bytes,
        fetched(&r.fetched)
    )
}

/// A stored object's summary: its layer, counts, topics, metadata and attachments.
pub fn remote(r: &RemoteReport) -> String {
    let mut out = format!(
        "{} {}\n  layer {}  sha256 {}\n  {} bytes, {} messages, {} chunks, {} .. {} ({:.1} s)\n  topics:\n",
        r.store,
        r.key,
        r.layer.as_deref().unwrap_or("foreign"),
        r.sha256,
        r.file_bytes,
        r.message_count,
        r.chunk_count,
        format_time(r.start_ns),
        format_time(r.end_ns),
        r.end_ns.saturating_sub(r.start_ns) as f64 / 1e9
    );
    for t in &r.topics {
        let _ = writeln!(
            out,
            "    {:<32} {:<32} {:<10} {:>8}",
            t.topic, t.schema, t.encoding, t.message_count
        );
    }
    if !r.metadata.is_empty() {
        let _ = writeln!(out, "  metadata: {}", r.metadata.join(", "));
    }
    if !r.attachments.is_empty() {
        let _ = writeln!(out, "  attachments: {}", r.attachments.join(", "));
    }
    out.push_str(&fetched(&r.fetched));
    out
}

/// The bytes-fetched line every read in place prints.
pub fn fetched(f: &Fetched) -> String {
    let pct = if f.object_bytes == 0 {
        0.0
    } else {
        100.0 * f.bytes as f64 / f.object_bytes as f64
    };
    format!(
        "  fetched {} of {} bytes ({pct:.3}%) in {} requests, {} cache hits\n",
        f.bytes, f.object_bytes, f.requests, f.cache_hits
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalog::{DirRow, RunRow};

    #[test]
    fn found_rows_are_counted() {
        let runs = Found::Runs(vec![RunRow {
            sha256: "f".repeat(64),
            run_id: "r1".into(),
            session_id: "a".repeat(64),
            pipeline_sha256: "b".repeat(64),
            models: vec!["detect:yolo@1".into(), "track:sort@1".into()],
        }]);
        let want = format!(
            "{}  run r1  session {}  pipeline {}  detect:yolo@1 track:sort@1\n1 found\n",
            "f".repeat(64),
            "a".repeat(12),
            "b".repeat(12)
        );
        assert_eq!(found(&runs), want);
        let reports = Found::Reports(vec![DirRow {
            sha256: "c".into(),
            kind: "report".into(),
            signed: false,
        }]);
        assert_eq!(found(&reports), "c  report  unsigned\n1 found\n");
        assert_eq!(found(&Found::Annotations(vec![])), "0 found\n");
    }

    #[test]
    fn found_serializes_as_its_rows() {
        let reports = Found::Reports(vec![DirRow {
            sha256: "c".into(),
            kind: "metrics".into(),
            signed: true,
        }]);
        let json = serde_json::to_string(&reports).unwrap();
        assert_eq!(json, r#"[{"sha256":"c","kind":"metrics","signed":true}]"#);
    }

    #[test]
    fn lineage_indents_by_depth() {
        let node = |depth, in_store, note: &str| LineageNode {
            sha256: "s".into(),
            kind: "session".into(),
            role: "session".into(),
            note: note.into(),
            in_store,
            depth,
        };
        let l = Lineage {
            sha256: "r".into(),
            kind: "run".into(),
            note: "run x".into(),
            inputs: vec![node(1, true, ""), node(2, false, "lost")],
            dependents: vec![],
        };
        assert_eq!(
            lineage(&l),
            "run r run x\nmade from:\n  session      s  in store\n    session      s  NOT in store  lost\nused by:\n  (none)\n"
        );
    }

    #[test]
    fn fetched_says_the_share_of_the_object() {
        let f = Fetched {
            bytes: 1,
            requests: 2,
            cache_hits: 3,
            object_bytes: 1000,
        };
        assert_eq!(
            fetched(&f),
            "  fetched 1 of 1000 bytes (0.100%) in 2 requests, 3 cache hits\n"
        );
    }
}
