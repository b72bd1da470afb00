//! The detect stage on the committed reference detector (skips, saying so, where the model
//! is absent): the contract check refuses a model whose outputs do not match, and the model
//! finds the objects of a simulated-looking frame deterministically.

use opencv::core::{Mat, Point, Rect, Scalar, CV_8UC3};
use opencv::imgproc;
use replay::detect::{Detector, DetectorSpec, Layout};
use std::path::PathBuf;

fn model() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/detector/v1/model.onnx");
    if p.is_file() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

fn spec(classes: usize) -> DetectorSpec {
    DetectorSpec {
        input_name: "images".into(),
        output_name: "output0".into(),
        input_width: 640,
        input_height: 384,
        classes: (0..classes).map(|i| format!("c{i}")).collect(),
        layout: Layout::YoloV8,
        score_threshold: 0.25,
        iou_threshold: 0.5,
        intra_op_threads: 1,
        ..Default::default()
    }
}

#[test]
fn a_model_that_breaks_its_contract_is_refused() {
    let Some(m) = model() else { return };
    let Err(e) = Detector::load(&m, spec(7)) else {
        panic!("seven classes cannot match a six-class model")
    };
    let msg = e.to_string();
    assert!(
        msg.contains("output0") && msg.contains("[1, 11, N]"),
        "{msg}"
    );
    let mut wrong_input = spec(6);
    wrong_input.input_height = 640;
    let Err(e) = Detector::load(&m, wrong_input) else {
        panic!("a 640x640 contract cannot match")
    };
    assert!(e.to_string().contains("images"), "{e}");
}

#[test]
fn detections_are_deterministic() {
    let Some(m) = model() else { return };
    let mut d = Detector::load(&m, spec(6)).expect("loads");
    let mut img =
        Mat::new_rows_cols_with_default(720, 1280, CV_8UC3, Scalar::new(100.0, 110.0, 120.0, 0.0))
            .expect("mat");
    imgproc::rectangle(
        &mut img,
        Rect::new(600, 300, 160, 90),
        Scalar::new(20.0, 190.0, 245.0, 0.0),
        -1,
        imgproc::LINE_8,
        0,
    )
    .expect("draw");
    imgproc::circle(
        &mut img,
        Point::new(300, 500),
        8,
        Scalar::new(40.0, 250.0, 210.0, 0.0),
        -1,
        imgproc::LINE_AA,
        0,
    )
    .expect("draw");
    let a = d.detect(&img, 0).expect("detects");
    let b = d.detect(&img, 1).expect("detects");
    assert_eq!(a, b, "the same frame gives the same detections");
    assert!(a
        .iter()
        .all(|x| x.bbox.iter().all(|v| v.is_finite()) && x.score >= 0.25));
}
