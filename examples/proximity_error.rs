//! Decomposes the proximity error of a run (MADE, seed eq. 2.8) against its truth: for every
//! true worker–machine pair the run also has, the distance measured five ways, each through
//! the truth's homography of the frame unless named otherwise, and their MADE and mean signed
//! error per machine class (docs/decisions.md, issue #18).
//!
//! `cargo run --release --example proximity_error -- RUN.mcap GT.mcap`

use annotate::{Annotations, FrameAnnotations};
use schemas::geometry::map_point;
use schemas::proto::{Box2D, DetectedObject};
use std::collections::BTreeMap;
use std::process::ExitCode;

const WAYS: [&str; 5] = [
    "true boxes, bottom centres (ground point and extent)",
    "true boxes, machine at its box centre",
    "detected boxes, bottom centres (adds box error)",
    "detected boxes, machine at its box centre",
    "the run's own distance (adds rectification, filter)",
];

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
type Sums = BTreeMap<String, (u64, [f64; 5], [f64; 5])>;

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
