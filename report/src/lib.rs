//! `report`: one self-contained HTML page (inline CSS and SVG, no scripts, no network)
//! auditing a metrics directory written by `sitecap metrics --out`, and optionally a
//! compare directory written by `sitecap compare`. The page is a pure function of the
//! input files: no clock, no environment, maps iterated in key order, so the same inputs
//! always give the same bytes and a report can itself be hashed into a manifest.
//!
//! Sections, by id: `summary`, `ap-bars`, `pr-curves`, `localization`, `proximity`,
//! `prediction`, `verdicts`, `ab-deltas`, `provenance` (see [`SECTION_IDS`]).

mod error;
mod format;
mod html;
mod inputs;
mod manifest;
mod read;
mod sections;
mod svg;
mod tables;

pub use error::ReportError;

use std::path::Path;

/// The ids of the page's sections, in order (the contract with readers and tests).
pub const SECTION_IDS: [&str; 10] = {
    let mut ids = [""; 10];
    let mut i = 0;
    while i < ids.len() {
        ids[i] = sections::SECTIONS[i].0;
        i += 1;
    }
    ids
};

/// Renders the report of a metrics directory (and optionally a compare directory) as one HTML page.
pub fn render(metrics_dir: &Path, compare_dir: Option<&Path>) -> Result<String, ReportError> {
    let metrics = inputs::load_metrics(metrics_dir)?;
    let compare = compare_dir.map(inputs::load_compare).transpose()?;
    let body = sections::body(&metrics, compare.as_ref());
    let nav: Vec<(&str, &str)> = sections::SECTIONS.to_vec();
    Ok(html::page("sitecap audit report", &nav, &body))
}
