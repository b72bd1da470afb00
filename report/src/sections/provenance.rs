//! Provenance: what the numbers were computed from. The manifests list every input
//! (sessions, annotations, models, configurations) and output with its hash, and the
//! binary that wrote them; the Parquet provenance columns are shown as well, since they
//! are all there is where a directory has no manifest.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{join, CompareDir, MetricsDir};
use crate::manifest::{Manifest, FORMAT, MANIFEST_FILE};
use std::collections::BTreeSet;

fn bytes(n: Option<u64>) -> String {
    n.map(|b| b.to_string())
        .unwrap_or_else(|| format::MISSING.to_string())
}

fn header(m: &Manifest) -> String {
    let format_note = if m.format == FORMAT {
        m.format.clone()
    } else {
        format!(
            "{} (not {FORMAT}: fields may be missing)",
            format::opt_str(Some(&m.format))
        )
    };
    let kv = |k: &str, v: String| vec![Cell::text(k), Cell::code(v)];
    let rows = vec![
        kv("format", format_note),
        kv("kind", format::opt_str(Some(&m.kind)).to_string()),
        kv(
            "sitecap version",
            format::opt_str(Some(&m.sitecap_version)).to_string(),
        ),
        kv(
            "git commit",
            format::opt_str(Some(&m.git_commit)).to_string(),
        ),
        kv(
            "binary sha256",
            format::opt_str(Some(&m.binary_sha256)).to_string(),
        ),
        kv("command", format::opt_str(Some(&m.command)).to_string()),
        kv(
            "public key",
            format::opt_str(m.public_key.as_deref()).to_string(),
        ),
    ];
    html::table("manifest", &["field", "value"], &rows)
}

fn inputs(m: &Manifest) -> String {
    if m.inputs.is_empty() {
        return html::note("the manifest lists no inputs");
    }
    let rows: Vec<Vec<Cell>> = m
        .inputs
        .iter()
        .map(|i| {
            vec![
                Cell::text(&i.role),
                Cell::code(&i.path),
                Cell::code(&i.sha256),
                Cell::num(bytes(i.bytes)),
                Cell::text(i.note.clone().unwrap_or_default()),
            ]
        })
        .collect();
    html::table(
        "manifest-inputs",
        &["role", "path", "sha256", "bytes", "note"],
        &rows,
    )
}

fn outputs(m: &Manifest) -> String {
    if m.outputs.is_empty() {
        return html::note("the manifest lists no outputs");
    }
    let rows: Vec<Vec<Cell>> = m
        .outputs
        .iter()
        .map(|o| {
            vec![
                Cell::code(&o.path),
                Cell::code(&o.sha256),
                Cell::num(bytes(o.bytes)),
            ]
        })
        .collect();
    html::table("manifest-outputs", &["path", "sha256", "bytes"], &rows)
}

fn manifest(dir: &std::path::Path, m: Option<&Manifest>) -> String {
    match m {
        None => html::para(&format!(
            "{} has no {MANIFEST_FILE}: the provenance below is only what the Parquet tables record.",
            dir.display()
        )),
        Some(m) => {
            header(m) + &html::h3("Inputs") + &inputs(m) + &html::h3("Outputs") + &outputs(m)
        }
    }
}

fn parquet_columns(m: &MetricsDir) -> String {
    let rows: Vec<Vec<Cell>> = m
        .runs
        .iter()
        .map(|r| {
            vec![
                Cell::code(&r.dir),
                Cell::code(&r.run_id),
                Cell::code(join(&r.sessions)),
                Cell::text(format::opt_str(Some(&r.model()))),
            ]
        })
        .collect();
    html::table(
        "parquet-provenance",
        &["directory", "run id", "session ids", "model versions"],
        &rows,
    )
}

fn compare(c: &CompareDir) -> String {
    let versions = |f: fn(&crate::tables::CompareRow) -> &String| {
        join(
            &c.summary
                .iter()
                .map(f)
                .filter(|s| !s.is_empty())
                .cloned()
                .collect::<BTreeSet<_>>(),
        )
    };
    let rows = vec![
        vec![
            Cell::text("A"),
            Cell::text(format::opt_str(Some(&versions(|r| &r.a_model_version)))),
        ],
        vec![
            Cell::text("B"),
            Cell::text(format::opt_str(Some(&versions(|r| &r.b_model_version)))),
        ],
    ];
    html::h3(&format!("Compare directory {}", c.path.display()))
        + &manifest(&c.path, c.manifest.as_ref())
        + &html::h3("Model versions (from compare_summary.parquet)")
        + &html::table("compare-provenance", &["side", "model version"], &rows)
}

pub fn render(m: &MetricsDir, cmp: Option<&CompareDir>) -> String {
    let mut out = html::h3(&format!("Metrics directory {}", m.path.display()));
    out.push_str(&manifest(&m.path, m.manifest.as_ref()));
    out.push_str(&html::h3("Runs (from the Parquet provenance columns)"));
    out.push_str(&parquet_columns(m));
    if let Some(c) = cmp {
        out.push_str(&compare(c));
    }
    out
}
