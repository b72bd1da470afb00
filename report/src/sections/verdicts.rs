//! Verdicts: the safe / cautious / hazardous confusion matrix of every run (truth rows,
//! predicted columns) and its rates: missed hazards, false alarms, warning lead time.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{MetricsDir, Run};
use crate::svg::heat::{heat_table, HeatTable};

pub const LEVELS: [&str; 3] = ["safe", "cautious", "hazardous"];

/// `confusion[truth][predicted]`, or `None` if the run has no confusion rows at all.
fn confusion(run: &Run) -> Option<Vec<Vec<Option<f64>>>> {
    let m: Vec<Vec<Option<f64>>> = LEVELS
        .iter()
        .map(|t| {
            LEVELS
                .iter()
                .map(|p| run.overall("verdict", &format!("confusion_{t}_as_{p}")))
                .collect()
        })
        .collect();
    m.iter().flatten().any(Option::is_some).then_some(m)
}

fn rates_row(run: &Run, matrix: &[Vec<Option<f64>>]) -> Vec<Cell> {
    let frames: f64 = matrix.iter().flatten().flatten().sum();
    vec![
        Cell::text(&run.label),
        Cell::num(format::num(frames)),
        Cell::num(format::opt(run.overall("verdict", "missed_hazard_rate"))),
        Cell::num(format::opt(run.overall("verdict", "false_alarm_rate"))),
        Cell::num(format::opt(run.overall("verdict", "mean_lead_time_s"))),
    ]
}

pub fn render(m: &MetricsDir) -> String {
    let mut svgs = Vec::new();
    let mut rows = Vec::new();
    let mut notes = String::new();
    for run in &m.runs {
        let Some(matrix) = confusion(run) else {
            notes.push_str(&html::note(&format!("{}: no verdict rows", run.label)));
            continue;
        };
        rows.push(rates_row(run, &matrix));
        svgs.push(heat_table(&HeatTable {
            title: format!("Verdict confusion · {}", run.label),
            row_axis: "truth".into(),
            col_axis: "predicted".into(),
            rows: LEVELS.map(String::from).to_vec(),
            cols: LEVELS.map(String::from).to_vec(),
            values: matrix,
        }));
    }
    if rows.is_empty() {
        return html::para("no verdict rows in these runs");
    }
    let table = html::table(
        "verdict-rates",
        &[
            "run",
            "frames",
            "missed-hazard rate",
            "false-alarm rate",
            "mean lead time (s)",
        ],
        &rows,
    );
    html::plots(&svgs) + &table + &notes
}
