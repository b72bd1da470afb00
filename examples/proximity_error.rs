//! Decomposes the proximity error of a run (MADE, seed eq. 2.8) against its truth: for every
//! true worker–machine pair the run also has, the distance measured five ways, each through
//! the truth's homography of the frame unless named otherwise, and their MADE and mean signed
//! error per machine class (docs/decisions.md, issue #18).
//!
//! The last two ways place machines as `ground_point = "footprint-centre"` does (the class
//! sizes of examples/pipeline-v3.toml, frames of 1280 × 720).
//!
//! `cargo run --release --example proximity_error -- RUN.mcap GT.mcap`

use annotate::{Annotations, FrameAnnotations};
use replay::footprint::{self, Camera};
use schemas::geometry::map_point;
use schemas::proto::{Box2D, DetectedObject};
use std::collections::BTreeMap;
use std::process::ExitCode;

const WAYS: [&str; N] = [
    "true boxes, bottom centres (ground point and extent)",
    "true boxes, machine at its box centre",
    "detected boxes, bottom centres (adds box error)",
    "detected boxes, machine at its box centre",
    "the run's own distance (adds rectification, filter)",
    "true boxes, machine at its fitted footprint centre",
    "detected boxes, machine at its fitted footprint centre",
];
const N: usize = 7;
const IMAGE: (f64, f64) = (1280.0, 720.0);

fn size_of(class: &str) -> Option<[f64; 3]> {
    Some(match class {
        "excavator" => [5.5, 3.0, 3.1],
        "wheel loader" => [7.0, 2.6, 3.3],
        "truck" => [7.7, 2.5, 3.0],
        "robot" => [1.0, 0.8, 0.9],
        _ => return None,
    })
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [run, gt] = &args[..] else {
        eprintln!("usage: proximity_error RUN.mcap GT.mcap");
        return ExitCode::from(2);
    };
    match decompose(run, gt) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("proximity_error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn bottom(b: &Box2D) -> (f64, f64) {
    (b.x + b.width / 2.0, b.y + b.height)
}

fn centre(b: &Box2D) -> (f64, f64) {
    (b.x + b.width / 2.0, b.y + b.height / 2.0)
}

fn boxed(f: &FrameAnnotations, track: u32) -> Option<&Box2D> {
    f.objects
        .iter()
        .find(|o: &&DetectedObject| o.track_id == track)
        .and_then(|o| o.r#box.as_ref())
}

/// Sums of |error| and error per (class, way), and counts per class.
type Sums = BTreeMap<String, (u64, [f64; N], [f64; N])>;

fn decompose(run_path: &str, gt_path: &str) -> Result<(), Box<dyn std::error::Error>> {
    let run = Annotations::read(run_path.as_ref())?;
    let gt = Annotations::read(gt_path.as_ref())?;
    let mut sums = Sums::new();
    for (key, g) in &gt.frames {
        let (Some(r), Some(h)) = (run.frames.get(key), gt.rectifications.get(key)) else {
            continue;
        };
        let Some(h) = h
            .image_to_ground
            .as_ref()
            .and_then(|h| <[f64; 9]>::try_from(h.h.as_slice()).ok())
        else {
            continue;
        };
        let r = scoring::join::in_truth_ids(g, r);
        let ground = |p: (f64, f64)| map_point(&h, p.0, p.1);
        let camera = Camera::focal_of(&h, IMAGE.0, IMAGE.1)
            .and_then(|f| Camera::from_homography(&h, IMAGE.0, IMAGE.1, f));
        let fitted = |b: &Box2D, class: &str| {
            let bb = [b.x, b.y, b.width, b.height];
            let start = ground(bottom(b))?;
            match (camera.as_ref(), size_of(class)) {
                (Some(cam), Some(size)) => footprint::ground_centre(cam, size, &bb, IMAGE, start),
                _ => Some(start),
            }
        };
        let dist = |a: Option<(f64, f64)>, b: Option<(f64, f64)>| {
            let (a, b) = (a?, b?);
            Some(((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt())
        };
        for p in g.proximities.iter().filter(|p| p.distance_m > 0.0) {
            let (w, m) = (p.worker_track_id, p.machine_track_id);
            let Some(own) = r
                .proximities
                .iter()
                .find(|q| q.worker_track_id == w && q.machine_track_id == m)
            else {
                continue;
            };
            let (Some(gw), Some(gm), Some(rw), Some(rm)) =
                (boxed(g, w), boxed(g, m), boxed(&r, w), boxed(&r, m))
            else {
                continue;
            };
            let ways = [
                dist(ground(bottom(gw)), ground(bottom(gm))),
                dist(ground(bottom(gw)), ground(centre(gm))),
                dist(ground(bottom(rw)), ground(bottom(rm))),
                dist(ground(bottom(rw)), ground(centre(rm))),
                Some(own.distance_m),
                dist(ground(bottom(gw)), fitted(gm, &p.machine_class)),
                dist(ground(bottom(rw)), fitted(rm, &p.machine_class)),
            ];
            let Some(ways) = ways.into_iter().collect::<Option<Vec<f64>>>() else {
                continue;
            };
            for class in [p.machine_class.as_str(), "all machines"] {
                let e = sums.entry(class.to_string()).or_default();
                e.0 += 1;
                for (i, d) in ways.iter().enumerate() {
                    e.1[i] += (d - p.distance_m).abs();
                    e.2[i] += d - p.distance_m;
                }
            }
        }
    }
    println!("MADE (m) / mean signed error run - truth (m), per machine class, pairs n");
    for (i, way) in WAYS.iter().enumerate() {
        print!("{way:<55}");
        for (class, (n, abs, signed)) in &sums {
            let n = *n as f64;
            print!(" | {class} {:.2}/{:+.2}", abs[i] / n, signed[i] / n);
        }
        println!();
    }
    for (class, (n, _, _)) in &sums {
        println!("{class}: {n} pairs");
    }
    Ok(())
}
