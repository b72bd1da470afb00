//! 3D poses, CSV: `frame,track_id,joint,x,y,z` (a header line is allowed), joint 0-16 in
//! Human3.6M order, metres in the camera frame. Every (frame, track) needs all 17 joints.

use super::{at, each_line, ImportContext};
use crate::{Annotations, Problem};
use schemas::proto::{Point3, Pose};
use std::collections::BTreeMap;
use std::path::Path;

/// The joints of one (frame, track) gathered so far, and the line it was first seen on.
type PartialPose = ([Option<[f64; 3]>; 17], usize);

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    let mut poses: BTreeMap<(u32, u32), PartialPose> = BTreeMap::new();
    each_line(file, Some("frame"), problems, |n, line| {
        let (frame, track, joint, p) = record(line)?;
        let e = poses.entry((frame, track)).or_insert(([None; 17], n));
        match e.0[joint].replace(p) {
            Some(_) => Err(format!(
                "joint {joint} of track {track} in frame {frame} is given twice"
            )),
            None => Ok(()),
        }
    });
    for ((frame, track), (joints, line)) in poses {
        if let Some(missing) = joints.iter().position(Option::is_none) {
            problems.push(at(
                file,
                line,
                format!("track {track} in frame {frame} lacks joint {missing} (all 17 are needed)"),
            ));
            continue;
        }
        match ctx.frame_at(frame as i64) {
            Ok((cam, ts, idx)) => out.frame(&cam, ts, idx).poses.push(Pose {
                track_id: track,
                joints_3d: joints
                    .iter()
                    .flatten()
                    .map(|p| Point3 {
                        x: p[0],
                        y: p[1],
                        z: p[2],
                    })
                    .collect(),
                ..Default::default()
            }),
            Err(m) => problems.push(at(file, line, m)),
        }
    }
}

fn record(line: &str) -> Result<(u32, u32, usize, [f64; 3]), String> {
    let f: Vec<&str> = line.split(',').map(str::trim).collect();
    if f.len() != 6 {
        return Err(format!(
            "{} fields; pose lines are frame,track_id,joint,x,y,z",
            f.len()
        ));
    }
    let int = |s: &str| {
        s.parse::<u32>()
            .map_err(|_| format!("{s:?} is not a non-negative integer"))
    };
    let joint = int(f[2])? as usize;
    if joint >= 17 {
        return Err(format!("joint {joint} is not 0-16 (Human3.6M order)"));
    }
    let v: Vec<f64> = f[3..]
        .iter()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| format!("{t:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    if !v.iter().all(|x| x.is_finite()) {
        return Err("coordinates must be finite".into());
    }
    Ok((int(f[0])?, int(f[1])?, joint, [v[0], v[1], v[2]]))
}
