//! Summary: what the report covers (directories, runs, model versions) and the headline
//! numbers of every run side by side.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{join, CompareDir, MetricsDir, Run};

/// The headline numbers: (column head, family, metric).
const HEADLINES: [(&str, &str, &str); 8] = [
    ("COCO AP", "coco", "AP"),
    ("AP50", "coco", "AP50"),
    ("VOC11 mAP", "voc11", "mAP"),
    ("ALE (m)", "localization", "ALE_m"),
    ("MADE (m)", "proximity", "MADE_m"),
    ("MAPE (%)", "proximity", "MAPE_pct"),
    ("missed-hazard rate", "verdict", "missed_hazard_rate"),
    ("false-alarm rate", "verdict", "false_alarm_rate"),
];

fn run_row(r: &Run) -> Vec<Cell> {
    let mut row = vec![
        Cell::text(&r.label),
        Cell::code(&r.run_id),
        Cell::code(join(&r.sessions)),
        Cell::text(format::opt_str(Some(&r.model()))),
    ];
    row.extend(
        HEADLINES
            .iter()
            .map(|(_, family, metric)| Cell::num(format::opt(r.overall(family, metric)))),
    );
    row
}

fn coverage(m: &MetricsDir) -> String {
    let models: std::collections::BTreeSet<String> = m
        .runs
        .iter()
        .flat_map(|r| r.models.iter().cloned())
        .collect();
    let sessions: std::collections::BTreeSet<String> = m
        .runs
        .iter()
        .flat_map(|r| r.sessions.iter().cloned())
        .collect();
    format!(
        "{} run{} of model version{} {} on {} session{}.",
        m.runs.len(),
        if m.runs.len() == 1 { "" } else { "s" },
        if models.len() == 1 { "" } else { "s" },
        format::opt_str(Some(&join(&models))),
        sessions.len(),
        if sessions.len() == 1 { "" } else { "s" },
    )
}

fn comparison(c: &CompareDir) -> String {
    let a: std::collections::BTreeSet<String> = c
        .summary
        .iter()
        .map(|r| r.a_model_version.clone())
        .collect();
    let b: std::collections::BTreeSet<String> = c
        .summary
        .iter()
        .map(|r| r.b_model_version.clone())
        .collect();
    let significant = c.summary.iter().filter(|r| r.significant == Some(true));
    let (mut in_b, mut in_a) = (0, 0);
    for r in significant {
        match r.better.as_str() {
            "b" => in_b += 1,
            "a" => in_a += 1,
            _ => {}
        }
    }
    format!(
        "Comparison A = {} against B = {}: {} metrics, {} significantly better in B, {} significantly better in A.",
        format::opt_str(Some(&join(&a))),
        format::opt_str(Some(&join(&b))),
        c.summary.len(),
        in_b,
        in_a
    )
}

pub fn render(m: &MetricsDir, cmp: Option<&CompareDir>) -> String {
    let mut out = html::para(&format!("Metrics directory: {}", m.path.display()));
    if let Some(c) = cmp {
        out.push_str(&html::para(&format!(
            "Compare directory: {}",
            c.path.display()
        )));
    }
    if let Some(man) = &m.manifest {
        out.push_str(&html::para(&format!(
            "Written by sitecap {} (commit {}).",
            format::opt_str(Some(&man.sitecap_version)),
            format::opt_str(Some(&man.git_commit))
        )));
    }
    out.push_str(&html::para(&coverage(m)));
    if let Some(c) = cmp {
        out.push_str(&html::para(&comparison(c)));
    }
    let mut head = vec!["run", "run id", "session", "model version"];
    head.extend(HEADLINES.iter().map(|h| h.0));
    let rows: Vec<Vec<Cell>> = m.runs.iter().map(run_row).collect();
    out.push_str(&html::table("headlines", &head, &rows));
    out
}
