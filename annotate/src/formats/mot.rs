//! MOT Challenge `gt.txt`: `frame, id, x, y, w, h, conf, class, visibility` (the last three
//! optional), frames numbered from 1. `conf` 0 marks a box to ignore. Classes are numbers
//! (map them to names with the class map, e.g. `"6" = "truck"`) or names.

use super::{each_line, ImportContext};
use crate::{Annotations, Problem};
use std::path::Path;

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    each_line(file, None, problems, |_, line| record(ctx, line, out));
}

fn record(ctx: &ImportContext<'_>, line: &str, out: &mut Annotations) -> Result<(), String> {
    let fields: Vec<&str> = line.split(',').map(str::trim).collect();
    // The class column (8th) may be a number (MOT) or a name; the others are numbers.
    let v: Vec<f64> = fields
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != 7)
        .map(|(_, t)| {
            t.parse::<f64>().map_err(|_| {
                format!("{t:?} is not a number (expected frame,id,x,y,w,h[,conf,class,visibility])")
            })
        })
        .collect::<Result<_, _>>()?;
    if v.len() < 6 {
        return Err(format!(
            "{} fields; MOT lines have frame,id,x,y,w,h[,conf,class,visibility]",
            v.len()
        ));
    }
    let frame = v[0] as i64;
    if frame < 1 || v[0].fract() != 0.0 {
        return Err(format!("frame {} must be an integer >= 1", v[0]));
    }
    let ignore = v.get(6).is_some_and(|c| *c == 0.0);
    let class = match fields.get(7) {
        Some(c) => match c.parse::<f64>() {
            Ok(n) if n.fract() == 0.0 => format!("{}", n as i64),
            _ => c.to_string(),
        },
        None => ctx.default_class.clone(),
    };
    let (cam, ts, idx) = ctx.frame_at(frame - 1)?;
    let obj = ctx.object_from_box([v[2], v[3], v[4], v[5]], &class, v[1] as i64, ignore)?;
    out.frame(&cam, ts, idx).objects.push(obj);
    Ok(())
}
