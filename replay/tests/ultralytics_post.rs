//! sitecap's Ultralytics pre/post-processing against reference outputs computed from
//! Ultralytics' formulas (tests/data/ultralytics/make_reference.py, numpy only): letterbox
//! geometry with Python's rounding, strict score threshold, class-wise NMS in input pixels,
//! and boxes scaled back into the frame, for seven frame sizes (two where the per-axis gains of Ultralytics 8.4 move boxes by pixels).

use opencv::core::{Mat, Scalar, CV_8UC3};
use replay::detect::{
    decode_candidates, finish, letterbox_ultralytics, DetectorSpec, Layout, Preprocess,
};
use serde_json::Value;

fn reference() -> Value {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/ultralytics/post.json");
    serde_json::from_str(&std::fs::read_to_string(&p).expect("post.json")).expect("json")
}

fn int(v: &Value) -> usize {
    v.as_u64().expect("integer") as usize
}

#[test]
fn letterbox_nms_and_scaling_match_ultralytics() {
    let r = reference();
    let (c, n, size) = (int(&r["classes"]), int(&r["anchors"]), int(&r["size"]));
    let raw: Vec<f32> = r["raw"]
        .as_array()
        .expect("raw")
        .iter()
        .map(|v| v.as_f64().expect("f") as f32)
        .collect();
    let spec = DetectorSpec {
        classes: (0..c).map(|i| i.to_string()).collect(),
        layout: Layout::YoloV8,
        preprocess: Preprocess::Ultralytics,
        score_threshold: r["conf"].as_f64().expect("conf"),
        iou_threshold: r["iou"].as_f64().expect("iou"),
        max_det: 300,
        input_width: size,
        input_height: size,
        ..Default::default()
    };
    for f in r["frames"].as_array().expect("frames") {
        let (h, w) = (int(&f["height"]), int(&f["width"]));
        let img = Mat::new_rows_cols_with_default(h as i32, w as i32, CV_8UC3, Scalar::all(0.0))
            .expect("mat");
        let lb = letterbox_ultralytics(&img, size, size).expect("letterbox");
        let g = &f["letterbox"];
        let (top, bottom, left, right) = (
            int(&g["top"]),
            int(&g["bottom"]),
            int(&g["left"]),
            int(&g["right"]),
        );
        // Padding is 114, the image 0: the edges fall where Ultralytics puts them.
        let at = |x: usize, y: usize| lb.data[y * size + x];
        let pad = 114.0 / 255.0;
        let (cx, cy) = (size / 2, size / 2);
        if top > 0 {
            assert_eq!((at(cx, top - 1), at(cx, top)), (pad, 0.0), "{h}x{w} top");
        }
        if bottom > 0 {
            assert_eq!(
                (at(cx, size - bottom - 1), at(cx, size - bottom)),
                (0.0, pad),
                "{h}x{w} bottom"
            );
        }
        if left > 0 {
            assert_eq!((at(left - 1, cy), at(left, cy)), (pad, 0.0), "{h}x{w} left");
        }
        if right > 0 {
            assert_eq!(
                (at(size - right - 1, cy), at(size - right, cy)),
                (0.0, pad),
                "{h}x{w} right"
            );
        }
        let cand = decode_candidates(&spec, &raw, &[1, 4 + c, n]).expect("decodes");
        let dets = finish(&spec, cand, &lb, w as f64, h as f64);
        let want = f["detections"].as_array().expect("detections");
        assert_eq!(dets.len(), want.len(), "{h}x{w}");
        for (d, e) in dets.iter().zip(want) {
            let b = e["xyxy"].as_array().expect("xyxy");
            let got = [
                d.bbox[0],
                d.bbox[1],
                d.bbox[0] + d.bbox[2],
                d.bbox[1] + d.bbox[3],
            ];
            for (g, x) in got.iter().zip(b) {
                assert!(
                    (g - x.as_f64().expect("f")).abs() < 1e-3,
                    "{h}x{w}: {got:?} vs {b:?}"
                );
            }
            assert!((d.score - e["score"].as_f64().expect("score")).abs() < 1e-6);
            assert_eq!(d.class_id, int(&e["cls"]));
        }
    }
}
