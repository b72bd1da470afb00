//! ETH/UCY trajectories: the 4-column form (`frame id x y`, metres, as Social GAN and
//! Trajectron++ ship them) and the 8-column `obsmat.txt` (`frame id x z y vx vz vy`).
//! With `--homography` the positions are pixels (e.g. `obsmat_px.txt`) and are mapped to
//! metres through it; the pixel is kept as the ground point. Also CSV with a header naming
//! `frame,id,x,y` and optionally `type` (the CITR drone tracks), where `type` is the class.
//! Frame numbers are frames of the session's video, or times at `--fps` without a session.

use super::{each_line, map, ImportContext};
use crate::{Annotations, Problem};
use schemas::proto::{DetectedObject, Point2, Point3};
use std::path::Path;

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    // A first line naming the columns makes it CSV (the CITR form).
    let mut header: Option<Vec<String>> = None;
    each_line(file, None, problems, |n, line| {
        if n == 1 && line.starts_with("frame,") {
            header = Some(line.split(',').map(|c| c.trim().to_string()).collect());
            return Ok(());
        }
        match &header {
            Some(h) => csv_record(ctx, h, line, out),
            None => record(ctx, line, out),
        }
    });
}

fn csv_record(
    ctx: &ImportContext<'_>,
    header: &[String],
    line: &str,
    out: &mut Annotations,
) -> Result<(), String> {
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    if f.len() != header.len() {
        return Err(format!(
            "{} fields; the header names {}",
            f.len(),
            header.len()
        ));
    }
    let col = |name: &str| header.iter().position(|h| h == name).map(|i| f[i]);
    let num = |name: &str| -> Result<f64, String> {
        let v = col(name).ok_or_else(|| format!("the header has no {name} column"))?;
        v.parse::<f64>()
            .map_err(|_| format!("{name} {v:?} is not a number"))
    };
    let (frame, id, x, y) = (num("frame")?, num("id")?, num("x")?, num("y")?);
    let class = col("type").unwrap_or(&ctx.default_class).to_string();
    push(ctx, frame, id, (x, y), &class, out)
}

fn record(ctx: &ImportContext<'_>, line: &str, out: &mut Annotations) -> Result<(), String> {
    let v: Vec<f64> = line
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| format!("{t:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let (x, y) = match v.len() {
        4 => (v[2], v[3]),
        8 => (v[2], v[4]),
        n => return Err(format!("{n} fields; ETH/UCY lines have 4 (frame id x y) or 8 (obsmat: frame id x z y vx vz vy)")),
    };
    if !v.iter().all(|t| t.is_finite()) {
        return Err("values must be finite".into());
    }
    push(ctx, v[0], v[1], (x, y), &ctx.default_class, out)
}

fn push(
    ctx: &ImportContext<'_>,
    frame: f64,
    id: f64,
    (x, y): (f64, f64),
    class: &str,
    out: &mut Annotations,
) -> Result<(), String> {
    if !(x.is_finite() && y.is_finite()) {
        return Err("positions must be finite".into());
    }
    if frame < 0.0 || frame.fract() != 0.0 || id < 0.0 || id.fract() != 0.0 {
        return Err(format!(
            "frame {frame} and id {id} must be non-negative integers"
        ));
    }
    let (ground, world) = match ctx.homography {
        Some(h) => (Some((x, y)), map(&h, x, y)),
        None => (None, (x, y)),
    };
    let (class_name, class_id) = ctx.class(class)?;
    let (cam, ts, idx) = ctx.frame_at(frame as i64)?;
    out.frame(&cam, ts, idx).objects.push(DetectedObject {
        r#box: None,
        class_name,
        class_id,
        score: 1.0,
        track_id: id as u32,
        ground_point: ground.map(|(x, y)| Point2 { x, y }),
        world_position: Some(Point3 {
            x: world.0,
            y: world.1,
            z: 0.0,
        }),
        has_world_position: true,
        ignore: false,
    });
    Ok(())
}
