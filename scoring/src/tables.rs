//! The Parquet tables of scored runs (docs/reports.md): `DIR/<run-id>/` holds the summary,
//! the per-detection table, the pairs per frame, the precision–recall curves, and, when the
//! run has them, the prediction steps and the relation table.

use crate::error::{Error, Result};
use crate::results::RunScores;
use metrics::report::{self, Provenance};
use std::path::Path;

/// Writes each record's tables into `dir/<run-id>/`.
pub fn write_runs(dir: &Path, records: &[crate::RunRecord]) -> Result<()> {
    records.iter().try_for_each(|r| write_run(dir, &r.scores))
}

/// Writes one run's tables into `dir/<run-id>/` (made when missing).
pub fn write_run(dir: &Path, r: &RunScores) -> Result<()> {
    let d = dir.join(&r.run_id);
    std::fs::create_dir_all(&d).map_err(|source| Error::Io {
        dir: d.display().to_string(),
        source,
    })?;
    let prov = Provenance {
        run_id: r.run_id.clone(),
        session_id: r.session_id.clone(),
        model_version: r.model_version.clone(),
    };
    let t = &r.tables;
    report::write_summary(&d.join(report::SUMMARY_FILE), &prov, &t.summary)?;
    report::write_detections(&d.join(report::DETECTIONS_FILE), &prov, &t.coco)?;
    report::write_pairs(&d.join(report::PAIRS_FILE), &prov, &t.pairs)?;
    let name = |c: i64| t.categories.get(&c).cloned().unwrap_or_default();
    report::write_curves(&d.join(report::CURVES_FILE), &prov, &name, &t.curves)?;
    if let Some(steps) = &t.trajectory {
        report::write_trajectory_steps(&d.join(report::TRAJECTORY_FILE), &prov, steps)?;
    }
    if let Some(rows) = &t.relation {
        report::write_relations(&d.join(report::RELATION_FILE), &prov, rows)?;
    }
    Ok(())
}
