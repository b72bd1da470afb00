//! Detection: per-class AP as grouped bars (VOC 11-point, and COCO's AP@.50:.95 where
//! present) and the precision–recall curves of `pr_curves.parquet`.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{MetricsDir, Run};
use crate::svg::bar::{bar_chart, BarChart};
use crate::svg::line::{line_plot, LinePlot, Series};
use crate::svg::{self, color};
use crate::tables::{SummaryRow, PR_FILE};
use std::collections::{BTreeMap, BTreeSet};

/// More classes than this per chart make bars too thin to read; the rest go in the next.
const CLASSES_PER_CHART: usize = 20;

/// The name a per-class row is shown under; `None` for a dataset-wide row.
fn class_of(r: &SummaryRow) -> Option<String> {
    match (&r.category_name, r.category_id) {
        (Some(n), _) => Some(n.clone()),
        (None, Some(id)) => Some(format!("class {id}")),
        (None, None) => None,
    }
}

/// Classes (in name order) and `values[class][run]` of a per-class metric.
fn per_class(runs: &[Run], family: &str, metric: &str) -> (Vec<String>, Vec<Vec<Option<f64>>>) {
    let mut table: BTreeMap<String, Vec<Option<f64>>> = BTreeMap::new();
    for (i, run) in runs.iter().enumerate() {
        for r in run.rows(family, metric) {
            if let Some(class) = class_of(r) {
                table.entry(class).or_insert_with(|| vec![None; runs.len()])[i] = r.value;
            }
        }
    }
    table.into_iter().unzip()
}

fn run_series(runs: &[Run]) -> Vec<(String, String)> {
    runs.iter()
        .enumerate()
        .map(|(i, r)| (r.label.clone(), color(i).to_string()))
        .collect()
}

/// Bar charts of one per-class metric (in chunks of classes) and the table of its values.
fn class_bars(m: &MetricsDir, family: &str, metric: &str, what: &str) -> Option<String> {
    let (classes, values) = per_class(&m.runs, family, metric);
    if classes.is_empty() {
        return None;
    }
    let chunks = classes.len().div_ceil(CLASSES_PER_CHART);
    let mut svgs = Vec::new();
    for k in 0..chunks {
        let range = k * CLASSES_PER_CHART..((k + 1) * CLASSES_PER_CHART).min(classes.len());
        let part = if chunks > 1 {
            format!(
                " (classes {}–{} of {})",
                range.start + 1,
                range.end,
                classes.len()
            )
        } else {
            String::new()
        };
        svgs.push(bar_chart(&BarChart {
            title: format!("{what} per class{part}"),
            y_label: "AP".into(),
            groups: classes[range.clone()].to_vec(),
            series: run_series(&m.runs),
            values: values[range].to_vec(),
            y_domain: Some((0.0, 1.0)),
        }));
    }
    let mut head = vec!["class"];
    head.extend(m.runs.iter().map(|r| r.label.as_str()));
    let rows: Vec<Vec<Cell>> = classes
        .iter()
        .zip(&values)
        .map(|(c, vs)| {
            let mut row = vec![Cell::text(c)];
            row.extend(vs.iter().map(|v| Cell::num(format::opt(*v))));
            row
        })
        .collect();
    let class = format!("ap-{family}");
    Some(html::h3(what) + &svgs.concat() + &html::table(&class, &head, &rows))
}

pub fn ap_bars(m: &MetricsDir) -> String {
    let voc = class_bars(m, "voc11", "AP", "VOC 11-point AP (IoU 0.5)");
    let coco = class_bars(m, "coco", "AP", "COCO AP (IoU .50:.05:.95)");
    match (voc, coco) {
        (None, None) => html::para("no per-class AP in these runs"),
        (voc, coco) => {
            let missing = html::note("no per-class VOC 11-point AP in these runs");
            voc.unwrap_or(missing) + &coco.unwrap_or_default()
        }
    }
}

/// One run's curves: a line per class, coloured by the class's place among all classes.
fn pr_plot(run: &Run, points: &[crate::tables::PrPoint], classes: &[String]) -> String {
    let mut by_class: BTreeMap<&str, Vec<(f64, Option<f64>)>> = BTreeMap::new();
    for p in points {
        by_class
            .entry(p.category_name.as_str())
            .or_default()
            .push((p.recall, Some(p.precision)));
    }
    let series = by_class
        .into_iter()
        .map(|(name, pts)| {
            let i = classes.iter().position(|c| c == name).unwrap_or(0);
            Series::from_optional(name.to_string(), color(i), i >= 10, pts)
        })
        .collect();
    line_plot(&LinePlot {
        title: format!("Precision–recall at IoU 0.5 · {}", run.label),
        x_label: "recall".into(),
        y_label: "precision".into(),
        series,
        x_domain: Some((0.0, 1.0)),
        y_domain: Some((0.0, 1.0)),
        y_from_zero: true,
        markers: false,
        width: 580.0,
        height: 340.0,
    })
}

pub fn pr_curves(m: &MetricsDir) -> String {
    let classes: Vec<String> = m
        .runs
        .iter()
        .flat_map(|r| r.pr.iter().flatten().map(|p| p.category_name.clone()))
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let mut svgs = Vec::new();
    let mut notes = String::new();
    for run in &m.runs {
        match &run.pr {
            None => notes.push_str(&html::note(&format!(
                "{}: no {PR_FILE} (written by newer sitecap metrics)",
                run.label
            ))),
            Some(p) if p.is_empty() => notes.push_str(&html::note(&format!(
                "{}: {PR_FILE} has no points",
                run.label
            ))),
            Some(p) => svgs.push(pr_plot(run, p, &classes)),
        }
    }
    if svgs.is_empty() {
        return html::para(&format!(
            "no precision–recall curves in these runs ({PR_FILE} is absent or empty)"
        )) + &notes;
    }
    let mut out = html::plots(&svgs) + &notes;
    if classes.len() > svg::PALETTE_LEN {
        out.push_str(&html::note(&format!(
            "Classes beyond the first {} colours are drawn dashed.",
            svg::PALETTE_LEN
        )));
    }
    out
}
