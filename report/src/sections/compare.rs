//! A/B comparison: every metric of `compare_summary.parquet` with its bootstrap interval,
//! a forest plot of the deltas, and the frame-level regressions of `regressions.parquet`.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{join, CompareDir};
use crate::svg::forest::{forest_plot, ForestRow, Tone};
use crate::tables::{CompareRow, Regression, REGRESSIONS_FILE};
use std::collections::{BTreeMap, BTreeSet};

/// Regression rows listed in full; the counts cover all of them.
pub const MAX_REGRESSIONS: usize = 50;

/// The kinds `sitecap compare` writes, in the order a reader asks about them.
const KINDS: [&str; 5] = [
    "missed_by_b",
    "found_by_b",
    "new_false_positive_b",
    "fixed_false_positive_b",
    "verdict_changed",
];

fn tone(r: &CompareRow) -> Tone {
    match r.better.as_str() {
        "b" => Tone::Better,
        "a" => Tone::Worse,
        _ => Tone::Neutral,
    }
}

fn ci(r: &CompareRow) -> String {
    match (r.ci_low, r.ci_high) {
        (None, None) => format::MISSING.to_string(),
        (lo, hi) => format!("[{}, {}]", format::opt(lo), format::opt(hi)),
    }
}

fn metric_row(r: &CompareRow) -> Vec<Cell> {
    vec![
        Cell::text(&r.family),
        Cell::text(&r.metric),
        Cell::num(format::opt(r.a_value)),
        Cell::num(format::opt(r.b_value)),
        Cell::num(format::opt(r.delta)),
        Cell::num(ci(r)),
        Cell::text(format::yes_no(r.significant)),
        Cell::text(format::opt_str(Some(&r.better))),
        Cell::text(format::yes_no(r.higher_is_better)),
    ]
}

fn forest_row(r: &CompareRow) -> ForestRow {
    ForestRow {
        label: format!("{} {}", r.family, r.metric),
        delta: r.delta,
        lo: r.ci_low,
        hi: r.ci_high,
        tone: tone(r),
        note: format!("Δ {} {}", format::opt(r.delta), ci(r)),
    }
}

fn header(rows: &[CompareRow]) -> String {
    let set = |f: fn(&CompareRow) -> String| -> String {
        join(
            &rows
                .iter()
                .map(f)
                .filter(|s| !s.is_empty())
                .collect::<BTreeSet<_>>(),
        )
    };
    let a = set(|r| r.a_model_version.clone());
    let b = set(|r| r.b_model_version.clone());
    let resamples = set(|r| r.resamples.map(|n| n.to_string()).unwrap_or_default());
    let seed = set(|r| r.seed.map(|n| n.to_string()).unwrap_or_default());
    html::para(&format!(
        "A = {}, B = {}; Δ = B − A; 95 % bootstrap intervals from {} resamples (seed {}). \
         Green: B better, red: A better, grey: neither.",
        format::opt_str(Some(&a)),
        format::opt_str(Some(&b)),
        format::opt_str(Some(&resamples)),
        format::opt_str(Some(&seed)),
    ))
}

fn kind_counts(regs: &[Regression]) -> String {
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for r in regs {
        *counts.entry(r.kind.as_str()).or_default() += 1;
    }
    let known = KINDS
        .iter()
        .map(|k| (*k, counts.get(k).copied().unwrap_or(0)));
    let other = counts
        .iter()
        .filter(|(k, _)| !KINDS.contains(k))
        .map(|(k, n)| (*k, *n));
    let rows: Vec<Vec<Cell>> = known
        .chain(other)
        .map(|(k, n)| vec![Cell::text(k), Cell::num(n.to_string())])
        .collect();
    html::table("regression-counts", &["kind", "count"], &rows)
}

fn regression_row(r: &Regression) -> Vec<Cell> {
    let bbox: Vec<String> = r.bbox.iter().map(|v| format::opt(*v)).collect();
    vec![
        Cell::Short(r.session_id.clone()),
        Cell::text(&r.camera),
        Cell::num(format::opt_int(r.timestamp_ns)),
        Cell::num(format::opt_int(r.frame_index)),
        Cell::text(&r.kind),
        Cell::text(format::opt_str(r.class_name.as_deref())),
        Cell::num(format::opt_int(r.gt_track_id)),
        Cell::text(format::opt_str(r.a_level.as_deref())),
        Cell::text(format::opt_str(r.b_level.as_deref())),
        Cell::num(bbox.join(", ")),
        Cell::num(format::opt(r.score)),
    ]
}

fn regressions(c: &CompareDir) -> String {
    let Some(regs) = &c.regressions else {
        return html::note(&format!("the compare directory has no {REGRESSIONS_FILE}"));
    };
    let shown = regs.len().min(MAX_REGRESSIONS);
    let rows: Vec<Vec<Cell>> = regs.iter().take(shown).map(regression_row).collect();
    let head = [
        "session",
        "camera",
        "timestamp (ns)",
        "frame",
        "kind",
        "class",
        "gt track",
        "A level",
        "B level",
        "box x, y, w, h",
        "score",
    ];
    html::h3(&format!(
        "Regressions: {} frame-level differences",
        regs.len()
    )) + &kind_counts(regs)
        + &html::para(&format!(
            "The first {shown} of {} in file order:",
            regs.len()
        ))
        + &html::table("regressions", &head, &rows)
}

pub fn render(cmp: Option<&CompareDir>) -> String {
    let Some(c) = cmp else {
        return html::para(
            "no comparison was given (render with a compare directory to see A/B deltas)",
        );
    };
    let mut out = header(&c.summary);
    let rows: Vec<Vec<Cell>> = c.summary.iter().map(metric_row).collect();
    out.push_str(&html::table(
        "deltas",
        &[
            "family",
            "metric",
            "A",
            "B",
            "Δ",
            "95 % CI",
            "significant",
            "better",
            "higher is better",
        ],
        &rows,
    ));
    if !c.summary.is_empty() {
        let forest: Vec<ForestRow> = c.summary.iter().map(forest_row).collect();
        out.push_str(&forest_plot(
            "Deltas with 95 % confidence intervals",
            &forest,
        ));
    }
    out + &regressions(c)
}
