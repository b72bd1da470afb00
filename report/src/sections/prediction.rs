//! Trajectory prediction: ADE and FDE against the prediction horizon, per run, from
//! `trajectory_steps.parquet` where the replay stages wrote one.

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::MetricsDir;
use crate::svg::color;
use crate::svg::line::{line_plot, LinePlot, Series};
use crate::tables::TRAJECTORY_FILE;

pub const NONE: &str = "no trajectory predictions in these runs";

pub fn render(m: &MetricsDir) -> String {
    let with: Vec<_> = m
        .runs
        .iter()
        .enumerate()
        .filter_map(|(i, r)| r.trajectory.as_ref().map(|t| (i, r, t)))
        .filter(|(_, _, t)| !t.is_empty())
        .collect();
    if with.is_empty() {
        return html::para(NONE);
    }
    let mut series = Vec::new();
    let mut rows = Vec::new();
    for (i, run, steps) in &with {
        let ade = steps.iter().map(|s| (s.horizon_s, Some(s.ade_m)));
        let fde = steps.iter().map(|s| (s.horizon_s, s.fde_m));
        series.push(Series::from_optional(
            format!("ADE · {}", run.label),
            color(*i),
            false,
            ade,
        ));
        series.push(Series::from_optional(
            format!("FDE · {}", run.label),
            color(*i),
            true,
            fde,
        ));
        rows.extend(steps.iter().map(|s| {
            vec![
                Cell::text(&run.label),
                Cell::num(format::num(s.horizon_s)),
                Cell::num(format::num(s.ade_m)),
                Cell::num(format::opt(s.fde_m)),
            ]
        }));
    }
    let mut out = line_plot(&LinePlot {
        title: "Displacement error against prediction horizon".into(),
        x_label: "horizon (s)".into(),
        y_label: "error (m)".into(),
        series,
        x_domain: None,
        y_domain: None,
        y_from_zero: true,
        markers: true,
        width: 760.0,
        height: 320.0,
    });
    out.push_str(&html::table(
        "trajectory",
        &["run", "horizon (s)", "ADE (m)", "FDE (m)"],
        &rows,
    ));
    for run in m
        .runs
        .iter()
        .filter(|r| r.trajectory.as_ref().is_none_or(Vec::is_empty))
    {
        out.push_str(&html::note(&format!("{}: no {TRAJECTORY_FILE}", run.label)));
    }
    out
}
