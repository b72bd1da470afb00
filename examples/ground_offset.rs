//! Where a machine's true ground centre lies relative to the ground point of its box's
//! bottom centre: along the direction away from the camera (the ground image of "up" in the
//! image) and across it, per class, for true boxes and matched detections (issue #18).
//!
//! `cargo run --release --example ground_offset -- GT.mcap [RUN.mcap]`

use annotate::Annotations;
use schemas::geometry::map_point;
use std::collections::BTreeMap;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() {
        eprintln!("usage: ground_offset GT.mcap [RUN.mcap]");
        return ExitCode::from(2);
    }
    match measure(&args[0], args.get(1).map(String::as_str)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ground_offset: {e}");
            ExitCode::FAILURE
        }
    }
}

#[derive(Default)]
struct Stat {
    n: f64,
    along: f64,
    along2: f64,
    across: f64,
    across2: f64,
}

fn measure(gt_path: &str, run_path: Option<&str>) -> Result<(), Box<dyn std::error::Error>> {
    let gt = Annotations::read(gt_path.as_ref())?;
    let run = run_path
        .map(|p| Annotations::read(p.as_ref()))
        .transpose()?;
    let mut stats: BTreeMap<String, Stat> = BTreeMap::new();
    for (key, g) in &gt.frames {
        let Some(h) = gt
            .rectifications
            .get(key)
            .and_then(|r| r.image_to_ground.as_ref())
            .and_then(|h| <[f64; 9]>::try_from(h.h.as_slice()).ok())
        else {
            continue;
        };
        let boxes = match &run {
            None => g.clone(),
            Some(r) => match r.frames.get(key) {
                Some(rf) => scoring::join::in_truth_ids(g, rf),
                None => continue,
            },
        };
        for t in g.objects.iter().filter(|o| o.track_id != 0 && !o.ignore) {
            let Some(w) = t.world_position.as_ref() else {
                continue;
            };
            let Some(b) = boxes
                .objects
                .iter()
                .find(|o| o.track_id == t.track_id)
                .and_then(|o| o.r#box.clone())
            else {
                continue;
            };
            let (u, v) = (b.x + b.width / 2.0, b.y + b.height);
            let (Some(g0), Some(g1)) = (map_point(&h, u, v), map_point(&h, u, v - 1.0)) else {
                continue;
            };
            let (dx, dy) = (g1.0 - g0.0, g1.1 - g0.1);
            let n = (dx * dx + dy * dy).sqrt();
            let (dx, dy) = (dx / n, dy / n);
            let (ex, ey) = (w.x - g0.0, w.y - g0.1);
            let along = ex * dx + ey * dy;
            let across = -ex * dy + ey * dx;
            let s = stats
                .entry(format!("{} {}", key.0, t.class_name))
                .or_default();
            s.n += 1.0;
            s.along += along;
            s.along2 += along * along;
            s.across += across;
            s.across2 += across * across;
        }
    }
    println!("camera class: n, along mean/std, across mean/std (m)");
    for (k, s) in &stats {
        let (ma, mc) = (s.along / s.n, s.across / s.n);
        println!(
            "{k}: {} {:.3}/{:.3} {:.3}/{:.3}",
            s.n,
            ma,
            (s.along2 / s.n - ma * ma).max(0.0).sqrt(),
            mc,
            (s.across2 / s.n - mc * mc).max(0.0).sqrt()
        );
    }
    Ok(())
}
