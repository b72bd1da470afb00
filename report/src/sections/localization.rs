//! Localization: ALE as the seed's eq. 2.3 defines it (SF times the pixel distance of the
//! true and the estimated box centre), per run and class, and the ground-frame position
//! error beside it only where a run has one (a run rectified from a reference object puts
//! positions in that object's frame, where the position error means nothing).

use crate::format;
use crate::html::{self, Cell};
use crate::inputs::{MetricsDir, Run};
use std::collections::BTreeMap;

const ALE: &str = "ALE_m";
const POSITION: &str = "position_error_m";

/// A run's localization values by class (`None`: every class), for one metric.
fn values<'a>(run: &'a Run, metric: &'a str) -> BTreeMap<Option<&'a str>, f64> {
    run.rows("localization", metric)
        .filter_map(|r| Some((r.category_name.as_deref(), r.value?)))
        .collect()
}

/// One row per run and class with an ALE; the position error column only when some run has
/// one, and its cell left empty (not a dash) where the run's positions are in another frame.
fn rows(m: &MetricsDir) -> (bool, Vec<Vec<Cell>>) {
    let with_position = m.runs.iter().any(|r| !values(r, POSITION).is_empty());
    let mut out = Vec::new();
    for run in &m.runs {
        let (ale, position) = (values(run, ALE), values(run, POSITION));
        for (class, v) in &ale {
            let mut row = vec![
                Cell::text(&run.label),
                Cell::text(class.unwrap_or("all classes")),
                Cell::num(format::num(*v)),
            ];
            if with_position {
                let p = position.get(class).map(|p| format::num(*p));
                row.push(Cell::num(p.unwrap_or_default()));
            }
            out.push(row);
        }
    }
    (with_position, out)
}

pub fn render(m: &MetricsDir) -> String {
    let (with_position, rows) = rows(m);
    if rows.is_empty() {
        return html::para("no localization rows in these runs (ALE needs matched boxes and a homography of their frames)");
    }
    let mut head = vec!["run", "class", "ALE (m, eq. 2.3)"];
    if with_position {
        head.push("position error (m)");
    }
    let mut out = html::para(
        "ALE: the scale coefficient SF (metres per pixel of the ground at the true ground point) times the pixel distance between the true and the estimated box centre, averaged over every matched object and frame.",
    );
    if with_position {
        out.push_str(&html::para(
            "Position error: the ground distance between the true and the estimated position, only for runs whose positions are in the truth's ground frame (calibrated cameras, true tracks); blank for a run rectified from a reference object.",
        ));
    }
    out.push_str(&html::table("localization", &head, &rows));
    out
}
