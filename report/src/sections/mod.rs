//! The report's sections, in page order. Each is a `<section>` whose id is the contract
//! that readers and the headless-browser test rely on; a section is always present, and
//! says in words when its inputs are absent, so a missing table is never a silent gap.

mod compare;
mod detection;
mod localization;
mod pose;
mod prediction;
mod provenance;
mod proximity;
mod summary;
mod verdicts;

use crate::html;
use crate::inputs::{CompareDir, MetricsDir};

/// Section ids and headings, in page order.
pub const SECTIONS: [(&str, &str); 10] = [
    ("summary", "Summary"),
    ("ap-bars", "Average precision per class"),
    ("pr-curves", "Precision–recall curves"),
    ("localization", "Localization against ground truth"),
    ("proximity", "Proximity against ground truth"),
    ("prediction", "Prediction error against horizon"),
    ("pose", "Pose against ground truth"),
    ("verdicts", "Verdicts"),
    ("ab-deltas", "A/B comparison"),
    ("provenance", "Provenance"),
];

fn content(id: &str, m: &MetricsDir, cmp: Option<&CompareDir>) -> String {
    match id {
        "summary" => summary::render(m, cmp),
        "ap-bars" => detection::ap_bars(m),
        "pr-curves" => detection::pr_curves(m),
        "localization" => localization::render(m),
        "proximity" => proximity::render(m),
        "prediction" => prediction::render(m),
        "pose" => pose::render(m),
        "verdicts" => verdicts::render(m),
        "ab-deltas" => compare::render(cmp),
        _ => provenance::render(m, cmp),
    }
}

/// Every section of the page, in order.
pub fn body(m: &MetricsDir, cmp: Option<&CompareDir>) -> String {
    SECTIONS
        .iter()
        .map(|(id, heading)| html::section(id, heading, &content(id, m, cmp)))
        .collect()
}
