//! Proximity: MADE / MAPE / accuracy per machine class, and for the worker–machine pairs
//! seen in the most frames the distance over time as the truth and the run measured it
//! (the seed's Fig. 2.12).

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{MetricsDir, Run};
use crate::svg::line::{line_plot, LinePlot, Series};
use crate::tables::{PairRow, PAIRS_FILE};
use std::collections::BTreeMap;

/// Plots per run: enough to see how the run tracks distance, few enough to scan.
pub const MAX_PAIRS: usize = 6;

const METRICS: [(&str, &str); 3] = [
    ("MADE (m)", "MADE_m"),
    ("MAPE (%)", "MAPE_pct"),
    ("accuracy (%)", "accuracy_pct"),
];

/// A pair is one worker and one machine seen by one camera.
type PairKey<'a> = (&'a str, i64, i64, &'a str);

fn stats_rows(m: &MetricsDir) -> Vec<Vec<Cell>> {
    let mut rows = Vec::new();
    for run in &m.runs {
        // The dataset-wide row (no class) first, then the classes in name order.
        let mut classes: BTreeMap<Option<&str>, [Option<f64>; 3]> = BTreeMap::new();
        for (k, (_, metric)) in METRICS.iter().enumerate() {
            for r in run.rows("proximity", metric) {
                classes.entry(r.category_name.as_deref()).or_default()[k] = r.value;
            }
        }
        for (class, values) in classes {
            let mut row = vec![
                Cell::text(&run.label),
                Cell::text(class.unwrap_or("all machines")),
            ];
            row.extend(values.iter().map(|v| Cell::num(format::opt(*v))));
            rows.push(row);
        }
    }
    rows
}

/// The pairs with the most frames (ties in key order), with their rows in time order.
fn busiest(pairs: &[PairRow]) -> (usize, Vec<(PairKey<'_>, Vec<&PairRow>)>) {
    let mut by_pair: BTreeMap<PairKey<'_>, Vec<&PairRow>> = BTreeMap::new();
    for p in pairs {
        let key = (
            p.camera.as_str(),
            p.worker_track_id,
            p.machine_track_id,
            p.machine_class.as_str(),
        );
        by_pair.entry(key).or_default().push(p);
    }
    let total = by_pair.len();
    let mut list: Vec<_> = by_pair.into_iter().collect();
    // Stable sort: equal counts keep the key order the map gave.
    list.sort_by_key(|(_, rows)| std::cmp::Reverse(rows.len()));
    list.truncate(MAX_PAIRS);
    for (_, rows) in &mut list {
        rows.sort_by_key(|r| r.timestamp_ns);
    }
    (total, list)
}

fn pair_plot(run: &Run, key: PairKey<'_>, rows: &[&PairRow], t0: i64) -> String {
    let t = |r: &PairRow| (r.timestamp_ns - t0) as f64 / 1e9;
    let gt = rows.iter().map(|r| (t(r), r.gt_distance_m));
    let est = rows.iter().map(|r| (t(r), r.run_distance_m));
    let (camera, worker, machine, class) = key;
    line_plot(&LinePlot {
        title: format!(
            "{camera} · worker {worker} ↔ {class} {machine} ({} frames) · {}",
            rows.len(),
            run.label
        ),
        x_label: "time since first frame (s)".into(),
        y_label: "distance (m)".into(),
        series: vec![
            Series::from_optional("ground truth".into(), "#333333", false, gt),
            Series::from_optional(format!("run {}", run.label), "#f28e2b", true, est),
        ],
        x_domain: None,
        y_domain: None,
        y_from_zero: true,
        markers: rows.len() <= 30,
        width: 580.0,
        height: 280.0,
    })
}

fn run_plots(run: &Run) -> String {
    let Some(pairs) = &run.pairs else {
        return html::note(&format!("{}: no {PAIRS_FILE}", run.label));
    };
    let Some(t0) = pairs.iter().map(|p| p.timestamp_ns).min() else {
        return html::note(&format!("{}: no worker–machine pairs", run.label));
    };
    let (total, list) = busiest(pairs);
    let svgs: Vec<String> = list
        .iter()
        .map(|(key, rows)| pair_plot(run, *key, rows, t0))
        .collect();
    html::h3(&format!(
        "{}: {} of {} pairs, most frames first",
        run.label,
        svgs.len(),
        total
    )) + &html::plots(&svgs)
}

pub fn render(m: &MetricsDir) -> String {
    let stats = stats_rows(m);
    let mut out = if stats.is_empty() {
        html::para("no proximity rows in these runs")
    } else {
        let mut head = vec!["run", "machine class"];
        head.extend(METRICS.iter().map(|m| m.0));
        html::table("proximity-stats", &head, &stats)
    };
    for run in &m.runs {
        out.push_str(&run_plots(run));
    }
    out
}
