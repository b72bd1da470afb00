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
    let text = serde_json::to_string_pretty(&summary_json(c, a, b)?)?;
    std::fs::write(dir.join("compare.json"), text + "\n").map_err(|source| Error::Write {
        dir: dir.display().to_string(),
        source,
    })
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
