//! rectify-accuracy SESSION GT: the seed's lab measurement (§2.6.2, Tables 2.4-2.5) on a
//! simulated session. For every frame, the rectify stage estimates the homography from the
//! reference footing inside its ground-truth box; the ground-truth pixels of the worker and
//! every target go through it, and the distances are compared with the true ones: accuracy =
//! 100% - MAPE (eq. 2.7). "Before" measures in the raw image with one metres-per-pixel scale
//! from the footing's side, as the seed's baseline. Prints one JSON line.

use anyhow::{bail, Context, Result};
use opencv::core::Vector;
use opencv::imgcodecs;
use prost::Message;
use replay::rectify::{apply, Outcome, Rectifier, RectifyParams};
use schemas::foxglove_types::CompressedImage;

/// The side of the session's reference object, from its site metadata.
fn reference_width(session: &[u8]) -> Result<f64> {
    for m in mcap::MessageStream::new(session)? {
        let m = m?;
        if m.channel.topic == schemas::topics::SESSION_INFO {
            let info = schemas::proto::SessionInfo::decode(&m.data[..])?;
            return match info.reference_objects.first() {
                Some(r) if r.width_m > 0.0 => Ok(r.width_m),
                _ => bail!("the session names no reference object"),
            };
        }
    }
    bail!("the session has no site metadata")
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        bail!("usage: rectify-accuracy SESSION.mcap GT.gt.mcap");
    }
    let gt = annotate::Annotations::read(std::path::Path::new(&args[2]))?;
    let bytes = std::fs::read(&args[1]).with_context(|| args[1].clone())?;
    // True anchor points, to report how far the estimated ones are.
    let gt_bytes = std::fs::read(&args[2])?;
    let mut true_corners = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&gt_bytes)? {
        let m = m?;
        if m.channel.topic.ends_with("/rectification") {
            let r = schemas::proto::Rectification::decode(&m.data[..])?;
            true_corners.insert(
                m.log_time,
                r.corners.iter().map(|p| (p.x, p.y)).collect::<Vec<_>>(),
            );
        }
    }
    let mut corner_err = Vec::new();
    // Signed error of each true corner's nearest estimate: a bias shared by all frames is the
    // detector's (or the renderer's), scatter is noise.
    let mut bias = [(0.0f64, 0.0f64, 0usize); 4];
    let width = reference_width(&bytes).with_context(|| args[1].clone())?;
    let mut r = Rectifier::new(RectifyParams {
        reference_width_m: width,
        ..RectifyParams::default()
    });
    let (mut after, mut before, mut oracle) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ok, mut replaced, mut failed, mut frames) = (0, 0, 0, 0);
    for m in mcap::MessageStream::new(&bytes)? {
        let m = m?;
        if !m.channel.topic.ends_with("/image") {
            continue;
        }
        let cam = schemas::topics::camera_of(&m.channel.topic)
            .unwrap_or("")
            .to_string();
        let Some(f) = gt.frames.get(&(cam, m.log_time)) else {
            continue;
        };
        let img = CompressedImage::decode(&m.data[..])?;
        let mat = imgcodecs::imdecode(
            &Vector::<u8>::from_slice(&img.data),
            imgcodecs::IMREAD_COLOR,
        )?;
        let footing = f.objects.iter().find(|o| o.class_name == "footing");
        let b = footing
            .and_then(|o| o.r#box.as_ref())
            .map(|b| [b.x, b.y, b.width, b.height]);
        let e = r.estimate(&mat, b, frames)?;
        if let Some(tc) = true_corners.get(&m.log_time) {
            let mut worst = 0.0f64;
            for c in &e.corners {
                let (k, d) = tc
                    .iter()
                    .map(|t| ((t.0 - c.0).powi(2) + (t.1 - c.1).powi(2)).sqrt())
                    .enumerate()
                    .fold(
                        (0, f64::INFINITY),
                        |a, (k, d)| if d < a.1 { (k, d) } else { a },
                    );
                corner_err.push(d);
                worst = worst.max(d);
                if let (Some(t), Some(b)) = (tc.get(k), bias.get_mut(k)) {
                    *b = (b.0 + c.0 - t.0, b.1 + c.1 - t.1, b.2 + 1);
                }
            }
            // Frames whose anchors stray, to study the stage's failures.
            if std::env::var_os("RECTIFY_DEBUG").is_some() && worst > 2.0 {
                eprintln!(
                    "frame {frames}: worst anchor {worst:.1} px, {:?} {}, box {b:?}",
                    e.outcome, e.reason
                );
            }
        }
        frames += 1;
        match e.outcome {
            Outcome::Ok => ok += 1,
            Outcome::Replaced => replaced += 1,
            Outcome::Failed => failed += 1,
        }
        let Some(worker) = f.objects.iter().find(|o| o.class_name == "worker") else {
            continue;
        };
        let (wg, ww) = (
            worker.ground_point.unwrap_or_default(),
            worker.world_position.unwrap_or_default(),
        );
        // The seed's baseline: one scale for the whole image, from the footing's mean side in pixels.
        let scale = b.map(|b| width / ((b[2] + b[3]) / 2.0));
        for t in f
            .objects
            .iter()
            .filter(|o| o.class_name != "worker" && o.class_name != "footing")
        {
            let (tg, tw) = (
                t.ground_point.unwrap_or_default(),
                t.world_position.unwrap_or_default(),
            );
            let truth = ((tw.x - ww.x).powi(2) + (tw.y - ww.y).powi(2)).sqrt();
            if let Some(h) = &e.homography {
                let (a, c) = (apply(h, wg.x, wg.y), apply(h, tg.x, tg.y));
                after.push(((a.0 - c.0).powi(2) + (a.1 - c.1).powi(2)).sqrt() - truth);
                after.push(truth);
            }
            if let Some(tc) = true_corners.get(&m.log_time).filter(|c| c.len() == 4) {
                let w = width;
                if let Some(h) = replay::rectify::dlt(
                    &[tc[0], tc[1], tc[2], tc[3]],
                    &[(0.0, 0.0), (w, 0.0), (w, w), (0.0, w)],
                ) {
                    let (a, c) = (apply(&h, wg.x, wg.y), apply(&h, tg.x, tg.y));
                    oracle.push(((a.0 - c.0).powi(2) + (a.1 - c.1).powi(2)).sqrt() - truth);
                    oracle.push(truth);
                }
            }
            if let Some(s) = scale {
                before.push(((wg.x - tg.x).powi(2) + (wg.y - tg.y).powi(2)).sqrt() * s - truth);
                before.push(truth);
            }
        }
    }
    let acc = |v: &[f64]| {
        let n = v.len() / 2;
        let mape: f64 =
            v.chunks(2).map(|c| (c[0] / c[1]).abs()).sum::<f64>() / n.max(1) as f64 * 100.0;
        let made: f64 = v.chunks(2).map(|c| c[0].abs()).sum::<f64>() / n.max(1) as f64;
        (100.0 - mape, made, n)
    };
    let (a, amade, an) = acc(&after);
    let (bacc, bmade, bn) = acc(&before);
    let (oacc, _, _) = acc(&oracle);
    println!(
        "{}",
        serde_json::json!({"frames": frames, "rectified_ok": ok, "replaced_by_filter": replaced, "failed": failed,
            "accuracy_after_pct": a, "made_after_m": amade, "pairs_after": an,
            "accuracy_before_pct": bacc, "accuracy_true_anchors_pct": oacc, "mean_anchor_error_px": corner_err.iter().sum::<f64>() / corner_err.len().max(1) as f64, "max_anchor_error_px": corner_err.iter().cloned().fold(0.0, f64::max),
            "anchor_bias_px": bias.iter().map(|b| [b.0 / b.2.max(1) as f64, b.1 / b.2.max(1) as f64]).collect::<Vec<_>>(), "made_before_m": bmade, "pairs_before": bn})
    );
    Ok(())
}
