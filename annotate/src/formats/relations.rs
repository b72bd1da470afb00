//! Relation labels, CSV: `frame,subject,object,relation` (a header line is allowed), frame
//! a zero-based frame index, subject and object track ids, relation one of guiding,
//! adjusting, filling or not-co-working.

use super::{each_line, ImportContext};
use crate::{Annotations, Problem};
use schemas::proto::Relation;
use std::path::Path;

pub const RELATIONS: &[&str] = &["guiding", "adjusting", "filling", "not-co-working"];

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    each_line(file, Some("frame"), problems, |_, line| {
        record(ctx, line, out)
    });
}

fn record(ctx: &ImportContext<'_>, line: &str, out: &mut Annotations) -> Result<(), String> {
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    let [frame, subject, object, relation] = f.as_slice() else {
        return Err(format!(
            "{} fields; relation lines are frame,subject,object,relation",
            f.len()
        ));
    };
    let int = |s: &str, what: &str| {
        s.parse::<u32>()
            .map_err(|_| format!("{what} {s:?} is not a non-negative integer"))
    };
    let (frame, subject, object) = (
        int(frame, "frame")?,
        int(subject, "subject")?,
        int(object, "object")?,
    );
    if !RELATIONS.contains(relation) {
        return Err(format!(
            "relation {relation:?} is not one of {}",
            RELATIONS.join(", ")
        ));
    }
    let (cam, ts, idx) = ctx.frame_at(frame as i64)?;
    let classes: Vec<String> = RELATIONS.iter().map(|s| s.to_string()).collect();
    out.frame(&cam, ts, idx).relations.push(Relation {
        subject_track_id: subject,
        object_track_id: object,
        relation: relation.to_string(),
        p_coworking: if *relation == "not-co-working" {
            0.0
        } else {
            1.0
        },
        scores: classes
            .iter()
            .map(|c| if c == relation { 1.0 } else { 0.0 })
            .collect(),
        relation_classes: classes,
    });
    Ok(())
}
