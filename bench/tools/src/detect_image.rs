//! detect-image MODEL.onnx IMAGE...: runs a YOLOv8-layout detector (sitecap's reference
//! contract: input `images` [1,3,384,640], output `output0`, six classes) over images and
//! prints the detections and the time per image, to check a model by hand.

use anyhow::{bail, Result};
use replay::detect::{Detector, DetectorSpec, Layout};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        bail!("usage: detect-image MODEL.onnx IMAGE...");
    }
    let spec = DetectorSpec {
        input_name: "images".into(),
        output_name: "output0".into(),
        input_width: 640,
        input_height: 384,
        classes: [
            "worker",
            "excavator",
            "wheel loader",
            "truck",
            "robot",
            "footing",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect(),
        layout: Layout::YoloV8,
        score_threshold: 0.25,
        iou_threshold: 0.5,
        intra_op_threads: 1,
        ..Default::default()
    };
    let mut d = Detector::load(std::path::Path::new(&args[1]), spec)?;
    for (i, path) in args[2..].iter().enumerate() {
        let img = opencv::imgcodecs::imread(path, opencv::imgcodecs::IMREAD_COLOR)?;
        let t = std::time::Instant::now();
        let dets = d.detect(&img, i as u64)?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        println!("{path}: {} detections in {ms:.1} ms", dets.len());
        for x in dets {
            println!(
                "  {:<13} {:.3}  [{:.1}, {:.1}, {:.1}, {:.1}]",
                d.spec().classes[x.class_id],
                x.score,
                x.bbox[0],
                x.bbox[1],
                x.bbox[2],
                x.bbox[3]
            );
        }
    }
    Ok(())
}
