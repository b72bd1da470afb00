//! What a compare directory holds beside its manifest (`compare_summary.parquet`,
//! `regressions.parquet`, `compare.json`), and what it was made from.

use crate::compare::{Comparison, Layers, Side};
use crate::error::{Error, Result};
use metrics::report::{self, CompareMeta};
use std::path::Path;

/// `compare.json` and `--json`: the summary with its keys sorted (as a JSON value keeps
/// them), so the file reads the same whatever order the struct has.
pub fn summary_json(c: &Comparison, a: &Side, b: &Side) -> Result<serde_json::Value> {
    Ok(serde_json::to_value(c.summary(a, b))?)
}

/// Writes the comparison's tables and `compare.json` into `dir`.
pub fn write(dir: &Path, c: &Comparison, a: &Side, b: &Side) -> Result<()> {
    let meta = CompareMeta {
        resamples: c.resamples,
        seed: c.seed,
        a_model_version: a.model_version.clone(),
        b_model_version: b.model_version.clone(),
    };
    report::write_compare(&dir.join(report::COMPARE_FILE), &meta, &c.deltas)?;
    report::write_regressions(&dir.join(report::REGRESSIONS_FILE), &c.regressions)?;
    let text = serde_json::to_string_pretty(&file_json(summary_json(c, a, b)?))?;
    std::fs::write(dir.join("compare.json"), text + "\n").map_err(|source| Error::Write {
        dir: dir.display().to_string(),
        source,
    })
}

/// `compare.json` is the summary less each run's path: its runs are named by run id (which
/// hashes session, pipeline, models and version), so the file's bytes, listed in the
/// manifest, do not depend on where the runs were read from (a local directory, a store's
/// object cache under `sitecap fleet compare`). The paths stay in `--json` and in the
/// manifest's inputs, beside each input's sha256.
fn file_json(mut summary: serde_json::Value) -> serde_json::Value {
    for side in ["a", "b"] {
        if let Some(runs) = summary[side]["runs"].as_array_mut() {
            for r in runs.iter_mut().filter_map(|r| r.as_object_mut()) {
                r.remove("path");
            }
        }
    }
    summary
}

/// What a comparison was made from: every run of A, then of B, then every annotation
/// layer, hashed.
pub fn inputs(a: &Side, b: &Side, gt: &Layers) -> Result<Vec<audit::InputEntry>> {
    let mut v = Vec::new();
    for side in [a, b] {
        for (p, r) in side.runs.values() {
            let note = format!("side {}: {}", side.name, r.provenance_note());
            v.push(audit::InputEntry::of("run", Path::new(p), &note)?);
        }
    }
    for (s, (p, _)) in gt {
        let note = format!("annotations of session {s}");
        v.push(audit::InputEntry::of("gt", Path::new(p), &note)?);
    }
    Ok(v)
}
