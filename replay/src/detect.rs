//! The detect stage: an ONNX detector, loaded and run through the shared [`OnnxModel`].
//! Frames are letterboxed to the model's input (RGB, [0, 1], padding 114), the output is decoded from the YOLOv8 layout
//! `[1, 4 + C, N]` (box centre, size, per-class scores) or the YOLOv5 layout `[1, N, 5 + C]`
//! (box, objectness, class scores), filtered by score, and reduced by class-wise NMS.
//! Everything after the model is deterministic: ties keep anchor order.

use crate::onnx_model::{ModelError, OnnxModel};
use crate::onnx_runtime;
use opencv::core::{self, Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use schemas::geometry::iou;
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Layout {
    #[default]
    YoloV8,
    YoloV5,
    /// `[1, K, 6]`: x0, y0, x1, y1, score, class in input pixels, NMS done inside the model.
    End2End,
}

/// How frames become the model's input and its boxes come back (the card's `[input]
/// preprocess`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Preprocess {
    /// sitecap's letterbox: scores >= threshold, NMS in frame pixels after clipping.
    #[default]
    Letterbox,
    /// Ultralytics' LetterBox and post-processing, as its `predict` on an ONNX export does:
    /// Python's rounding, scores > threshold, NMS in input pixels, at most `max_det`.
    Ultralytics,
}

#[derive(Debug, thiserror::Error)]
pub enum DetectError {
    #[error("{0}")]
    Runtime(#[from] onnx_runtime::RuntimeError),
    #[error("model {model}: {message}")]
    Model { model: String, message: String },
    #[error("model {model}, stage detect, frame {frame}: {message}")]
    Frame {
        model: String,
        frame: u64,
        message: String,
    },
    #[error("image processing: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("{0}")]
    Onnx(#[from] ModelError),
}

/// One detection in original image pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// x, y, width, height.
    pub bbox: [f64; 4],
    pub class_id: usize,
    pub score: f64,
}

/// The contract a detector model must meet (from its card).
#[derive(Debug, Clone, Default)]
pub struct DetectorSpec {
    pub input_name: String,
    pub output_name: String,
    pub input_width: usize,
    pub input_height: usize,
    pub classes: Vec<String>,
    pub layout: Layout,
    pub score_threshold: f64,
    pub iou_threshold: f64,
    pub intra_op_threads: usize,
    pub preprocess: Preprocess,
    /// Most detections kept per frame (Ultralytics' `max_det`); 0: no limit.
    pub max_det: usize,
    /// The model takes float16 images (fp16 exports); sitecap converts.
    pub fp16: bool,
    /// Frames per model run ([detect] batch).
    pub batch: usize,
}

pub struct Detector {
    model: OnnxModel,
    spec: DetectorSpec,
}

impl Detector {
    /// Loads the model with the spec's intra-op thread count and checks its inputs and
    /// outputs against the contract.
    pub fn load(path: &Path, spec: DetectorSpec) -> Result<Self, DetectError> {
        let name = path.display().to_string();
        let model = OnnxModel::open(path, name.clone(), "detect", spec.intra_op_threads)?;
        check_contract(&model, &spec).map_err(|message| DetectError::Model {
            model: name,
            message,
        })?;
        Ok(Detector { model, spec })
    }

    pub fn spec(&self) -> &DetectorSpec {
        &self.spec
    }

    /// Detects objects in a BGR frame.
    pub fn detect(&mut self, bgr: &Mat, frame: u64) -> Result<Vec<Detection>, DetectError> {
        let mut all = self.detect_many(&[bgr], frame)?;
        Ok(all.pop().unwrap_or_default())
    }

    /// Detects objects in BGR frames with one model run over a batch of them (frame index
    /// `frame` names the first in errors); the model's batch axis must be dynamic for more
    /// than one.
    pub fn detect_many(
        &mut self,
        frames: &[&Mat],
        frame: u64,
    ) -> Result<Vec<Vec<Detection>>, DetectError> {
        let (w, h) = (self.spec.input_width, self.spec.input_height);
        let n = frames.len();
        let mut boxes = Vec::with_capacity(n);
        let mut pixels = Vec::with_capacity(n * 3 * w * h);
        for bgr in frames {
            let mut lb = match self.spec.preprocess {
                Preprocess::Letterbox => letterbox(bgr, w, h)?,
                Preprocess::Ultralytics => letterbox_ultralytics(bgr, w, h)?,
            };
            pixels.append(&mut lb.data);
            boxes.push(lb);
        }
        let input = (self.spec.input_name.as_str(), vec![n, 3, h, w], pixels);
        let (shape, values) = if self.spec.fp16 {
            self.model
                .run_shaped_f16(frame, input, &self.spec.output_name)?
        } else {
            self.model
                .run_shaped(frame, vec![input], &self.spec.output_name)?
        };
        let dims: Vec<usize> = shape.iter().map(|d| *d as usize).collect();
        let fail = |message: String| DetectError::Frame {
            model: self.model.model.clone(),
            frame,
            message,
        };
        if dims.len() != 3 || dims.first() != Some(&n) || values.len() % n.max(1) != 0 {
            return Err(fail(format!(
                "output shape {dims:?} for a batch of {n} frames"
            )));
        }
        let per = values.len() / n.max(1);
        let one = [
            1,
            dims.get(1).copied().unwrap_or(0),
            dims.get(2).copied().unwrap_or(0),
        ];
        let mut out = Vec::with_capacity(n);
        for (i, (bgr, lb)) in frames.iter().zip(&boxes).enumerate() {
            let v = &values[i * per..(i + 1) * per];
            let raw = self.decode_one(v, &one).map_err(&fail)?;
            let (iw, ih) = (bgr.cols() as f64, bgr.rows() as f64);
            out.push(self.finish(raw, lb, iw, ih));
        }
        Ok(out)
    }

    fn decode_one(&self, v: &[f32], dims: &[usize]) -> Result<Vec<Detection>, String> {
        decode_candidates(&self.spec, v, dims)
    }

    fn finish(&self, raw: Vec<Detection>, lb: &Letterboxed, iw: f64, ih: f64) -> Vec<Detection> {
        finish(&self.spec, raw, lb, iw, ih)
    }
}

/// One frame's output (`dims` = [1, _, _]) to its candidates in input pixels, above the
/// spec's threshold as its post-processing counts it.
pub fn decode_candidates(
    s: &DetectorSpec,
    v: &[f32],
    dims: &[usize],
) -> Result<Vec<Detection>, String> {
    let mut raw = decode(v, dims, s.layout, s.classes.len(), s.score_threshold)?;
    if s.preprocess == Preprocess::Ultralytics {
        // Ultralytics keeps scores strictly above the threshold.
        raw.retain(|d| d.score > s.score_threshold);
    }
    Ok(raw)
}

/// Candidates in input pixels to the frame's detections (NMS where the layout needs it, and
/// the boxes mapped back into the `iw` x `ih` frame), as the spec's post-processing does.
pub fn finish(
    s: &DetectorSpec,
    raw: Vec<Detection>,
    lb: &Letterboxed,
    iw: f64,
    ih: f64,
) -> Vec<Detection> {
    match (s.preprocess, s.layout) {
        (Preprocess::Letterbox, Layout::End2End) => raw
            .into_iter()
            .map(|d| unletterbox(d, lb, iw, ih))
            .filter(|d| d.bbox[2] > 0.0 && d.bbox[3] > 0.0)
            .collect(),
        (Preprocess::Letterbox, _) => {
            let mapped = raw
                .into_iter()
                .map(|d| unletterbox(d, lb, iw, ih))
                .filter(|d| d.bbox[2] > 0.0 && d.bbox[3] > 0.0)
                .collect();
            nms(mapped, s.iou_threshold)
        }
        (Preprocess::Ultralytics, layout) => {
            let mut kept = match layout {
                Layout::End2End => raw,
                _ => nms_strict(raw, s.iou_threshold, s.max_det),
            };
            if s.max_det > 0 {
                kept.truncate(s.max_det);
            }
            kept.into_iter()
                .map(|d| unletterbox(d, lb, iw, ih))
                .collect()
        }
    }
}

fn check_contract(m: &OnnxModel, spec: &DetectorSpec) -> Result<(), String> {
    let in_shape = m.input_shape(&spec.input_name).ok_or_else(|| {
        format!(
            "has no input {:?} (its inputs: {}); the card's contract names {:?}",
            spec.input_name,
            m.input_names().join(", "),
            spec.input_name
        )
    })?;
    let want_in = [1i64, 3, spec.input_height as i64, spec.input_width as i64];
    if spec.batch > 1 && in_shape.first().is_some_and(|n| *n > 0) {
        return Err(format!(
            "input {} has shape {in_shape:?}, a fixed batch; [detect] batch = {} needs a model exported with a dynamic batch axis",
            spec.input_name, spec.batch
        ));
    }
    let fits = in_shape.len() == 4 && in_shape.iter().zip(want_in).all(|(a, b)| *a == b || *a < 0);
    if !fits {
        return Err(format!(
            "input {} has shape {in_shape:?}, but the card's contract is {want_in:?}",
            spec.input_name
        ));
    }
    let out_shape = m
        .output_shape(&spec.output_name)
        .ok_or_else(|| format!("has no output {:?}", spec.output_name))?;
    let c = spec.classes.len() as i64;
    let ok = out_shape.len() == 3
        && match spec.layout {
            Layout::YoloV8 => out_shape[1] == 4 + c || out_shape[1] < 0,
            Layout::YoloV5 => out_shape[2] == 5 + c || out_shape[2] < 0,
            Layout::End2End => out_shape[2] == 6,
        };
    if !ok {
        let want = match spec.layout {
            Layout::YoloV8 => format!("[1, {}, N] (YOLOv8: 4 box rows + {c} classes)", 4 + c),
            Layout::YoloV5 => format!("[1, N, {}] (YOLOv5: box, objectness + {c} classes)", 5 + c),
            Layout::End2End => "[1, K, 6] (end-to-end: box, score, class)".to_string(),
        };
        return Err(format!(
            "output {} has shape {out_shape:?}, but the card's contract is {want}",
            spec.output_name
        ));
    }
    Ok(())
}

/// A frame letterboxed into the model's input, and how to map boxes back.
pub struct Letterboxed {
    pub data: Vec<f32>,
    /// Input pixels per frame pixel, horizontally.
    pub scale: f64,
    /// Input pixels per frame pixel, vertically: `scale` for sitecap's letterbox; for
    /// Ultralytics' the rounded resized height over the frame's, as its `scale_boxes` uses.
    pub scale_y: f64,
    pub pad_x: f64,
    pub pad_y: f64,
}

/// Resizes keeping the aspect ratio, pads evenly with 114, converts BGR to RGB in [0, 1], CHW.
pub fn letterbox(bgr: &Mat, w: usize, h: usize) -> opencv::Result<Letterboxed> {
    let (iw, ih) = (bgr.cols() as f64, bgr.rows() as f64);
    let scale = (w as f64 / iw).min(h as f64 / ih);
    let (nw, nh) = ((iw * scale).round() as i32, (ih * scale).round() as i32);
    let mut resized = Mat::default();
    imgproc::resize(
        bgr,
        &mut resized,
        Size::new(nw, nh),
        0.0,
        0.0,
        imgproc::INTER_LINEAR,
    )?;
    let (px, py) = ((w as i32 - nw) / 2, (h as i32 - nh) / 2);
    let mut padded = Mat::default();
    core::copy_make_border(
        &resized,
        &mut padded,
        py,
        h as i32 - nh - py,
        px,
        w as i32 - nw - px,
        core::BORDER_CONSTANT,
        Scalar::all(114.0),
    )?;
    Ok(Letterboxed {
        data: chw_rgb(&padded, w, h)?,
        scale,
        scale_y: scale,
        pad_x: px as f64,
        pad_y: py as f64,
    })
}

/// Candidates above the score threshold, in model-input pixels, in anchor order.
pub fn decode(
    v: &[f32],
    dims: &[usize],
    layout: Layout,
    classes: usize,
    threshold: f64,
) -> Result<Vec<Detection>, String> {
    if dims.len() != 3 || dims[0] != 1 {
        return Err(format!("output shape {dims:?} is not [1, _, _]"));
    }
    let mut out = Vec::new();
    match layout {
        Layout::YoloV8 => {
            let (rows, n) = (dims[1], dims[2]);
            if rows != 4 + classes {
                return Err(format!("output has {rows} rows, expected {}", 4 + classes));
            }
            for a in 0..n {
                let at = |r: usize| f64::from(v[r * n + a]);
                let (c, s) = (0..classes)
                    .map(|k| (k, at(4 + k)))
                    .fold((0, f64::NEG_INFINITY), |b, x| if x.1 > b.1 { x } else { b });
                if s >= threshold {
                    let (cx, cy, w, h) = (at(0), at(1), at(2), at(3));
                    out.push(Detection {
                        bbox: [cx - w / 2.0, cy - h / 2.0, w, h],
                        class_id: c,
                        score: s,
                    });
                }
            }
        }
        Layout::End2End => {
            let (k, cols) = (dims[1], dims[2]);
            if cols != 6 {
                return Err(format!(
                    "output has {cols} columns, expected 6 (end-to-end)"
                ));
            }
            for row in v.chunks_exact(6).take(k) {
                let f = |i: usize| f64::from(row[i]);
                let class = f(5);
                if f(4) >= threshold && class >= 0.0 && (class as usize) < classes {
                    out.push(Detection {
                        bbox: [f(0), f(1), f(2) - f(0), f(3) - f(1)],
                        class_id: class as usize,
                        score: f(4),
                    });
                }
            }
        }
        Layout::YoloV5 => {
            let (n, cols) = (dims[1], dims[2]);
            if cols != 5 + classes {
                return Err(format!(
                    "output has {cols} columns, expected {}",
                    5 + classes
                ));
            }
            for a in 0..n {
                let row = &v[a * cols..(a + 1) * cols];
                let obj = f64::from(row[4]);
                let (c, s) = (0..classes)
                    .map(|k| (k, obj * f64::from(row[5 + k])))
                    .fold((0, f64::NEG_INFINITY), |b, x| if x.1 > b.1 { x } else { b });
                if s >= threshold {
                    let (cx, cy, w, h) = (
                        f64::from(row[0]),
                        f64::from(row[1]),
                        f64::from(row[2]),
                        f64::from(row[3]),
                    );
                    out.push(Detection {
                        bbox: [cx - w / 2.0, cy - h / 2.0, w, h],
                        class_id: c,
                        score: s,
                    });
                }
            }
        }
    }
    Ok(out)
}

/// Python's `round` (half to even), which Ultralytics' letterbox and box scaling use.
fn py_round(v: f64) -> f64 {
    v.round_ties_even()
}

/// Ultralytics' LetterBox as its `predict` applies it to an ONNX export (`auto=False`,
/// centred, scale-up allowed): the image resized (INTER_LINEAR) to
/// `round(size * r)` with r = min(h / ih, w / iw), padded with 114 by `round(d - 0.1)` before
/// and `round(d + 0.1)` after, d being half the padding; then RGB in [0, 1], CHW. The
/// offsets for mapping boxes back are those of Ultralytics' `scale_boxes`.
pub fn letterbox_ultralytics(bgr: &Mat, w: usize, h: usize) -> opencv::Result<Letterboxed> {
    let (iw, ih) = (bgr.cols() as f64, bgr.rows() as f64);
    let r = (h as f64 / ih).min(w as f64 / iw);
    // Each side at least 1 pixel, as Ultralytics keeps thin images.
    let (nw, nh) = (
        py_round(iw * r).max(1.0) as i32,
        py_round(ih * r).max(1.0) as i32,
    );
    let (dw, dh) = (
        f64::from(w as i32 - nw) / 2.0,
        f64::from(h as i32 - nh) / 2.0,
    );
    let mut resized = Mat::default();
    let src = if nw != bgr.cols() || nh != bgr.rows() {
        imgproc::resize(
            bgr,
            &mut resized,
            Size::new(nw, nh),
            0.0,
            0.0,
            imgproc::INTER_LINEAR,
        )?;
        &resized
    } else {
        bgr
    };
    let (top, bottom) = (py_round(dh - 0.1) as i32, py_round(dh + 0.1) as i32);
    let (left, right) = (py_round(dw - 0.1) as i32, py_round(dw + 0.1) as i32);
    let mut padded = Mat::default();
    core::copy_make_border(
        src,
        &mut padded,
        top,
        bottom,
        left,
        right,
        core::BORDER_CONSTANT,
        Scalar::all(114.0),
    )?;
    if padded.cols() != w as i32 || padded.rows() != h as i32 {
        return Err(opencv::Error::new(
            core::StsBadSize,
            format!(
                "letterbox of a {iw}x{ih} frame gave {}x{}, not {w}x{h}",
                padded.cols(),
                padded.rows()
            ),
        ));
    }
    // Ultralytics 8.4's `scale_boxes` maps back with each axis's own gain, the rounded
    // resized side over the frame's, and the padding of the rounded sides (older releases
    // used r for both axes: 3.9 px apart on a 1300x1018 photo at 320).
    Ok(Letterboxed {
        data: chw_rgb(&padded, w, h)?,
        scale: f64::from(nw) / iw,
        scale_y: f64::from(nh) / ih,
        pad_x: f64::from(left),
        pad_y: f64::from(top),
    })
}

/// BGR pixels to RGB planes in [0, 1].
fn chw_rgb(padded: &Mat, w: usize, h: usize) -> opencv::Result<Vec<f32>> {
    let plane = w * h;
    let mut data = vec![0f32; 3 * plane];
    for y in 0..h {
        let row = padded.at_row::<core::Vec3b>(y as i32)?;
        for (x, p) in row.iter().enumerate() {
            for c in 0..3 {
                data[c * plane + y * w + x] = f32::from(p[2 - c]) / 255.0;
            }
        }
    }
    Ok(data)
}

/// Ultralytics' NMS on candidates in input pixels: highest score first (ties in anchor
/// order), a box suppressed by a kept one of its class when their IoU exceeds the threshold.
/// Stops once `max_keep` are kept (0: no limit): kept boxes come in score order, so the
/// first `max_keep` are those Ultralytics keeps before cutting to `max_det`, and an
/// untrained export's 8,400 candidates cost 300 comparisons each, not thousands.
pub fn nms_strict(dets: Vec<Detection>, iou_threshold: f64, max_keep: usize) -> Vec<Detection> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if max_keep > 0 && keep.len() == max_keep {
            break;
        }
        let suppressed = keep.iter().any(|&k| {
            dets[k].class_id == dets[i].class_id
                && iou(&dets[k].bbox, &dets[i].bbox) > iou_threshold
        });
        if !suppressed {
            keep.push(i);
        }
    }
    keep.into_iter().map(|k| dets[k].clone()).collect()
}

/// Maps a box from the letterboxed input back to the image, clipped to it.
fn unletterbox(mut d: Detection, lb: &Letterboxed, iw: f64, ih: f64) -> Detection {
    let x0 = ((d.bbox[0] - lb.pad_x) / lb.scale).clamp(0.0, iw);
    let y0 = ((d.bbox[1] - lb.pad_y) / lb.scale_y).clamp(0.0, ih);
    let x1 = ((d.bbox[0] + d.bbox[2] - lb.pad_x) / lb.scale).clamp(0.0, iw);
    let y1 = ((d.bbox[1] + d.bbox[3] - lb.pad_y) / lb.scale_y).clamp(0.0, ih);
    d.bbox = [x0, y0, x1 - x0, y1 - y0];
    d
}

/// Class-wise greedy NMS, highest score first; equal scores keep their input order.
pub fn nms(mut dets: Vec<Detection>, iou_threshold: f64) -> Vec<Detection> {
    let mut order: Vec<usize> = (0..dets.len()).collect();
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.iter().all(|&k| {
            dets[k].class_id != dets[i].class_id
                || iou(&dets[k].bbox, &dets[i].bbox) <= iou_threshold
        }) {
            keep.push(i);
        }
    }
    let mut out: Vec<Detection> = keep
        .iter()
        .map(|&k| {
            std::mem::replace(
                &mut dets[k],
                Detection {
                    bbox: [0.0; 4],
                    class_id: 0,
                    score: 0.0,
                },
            )
        })
        .collect();
    out.shrink_to_fit();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn d(x: f64, c: usize, s: f64) -> Detection {
        Detection {
            bbox: [x, 0.0, 10.0, 10.0],
            class_id: c,
            score: s,
        }
    }

    #[test]
    fn nms_is_class_wise_and_keeps_ties_in_order() {
        let kept = nms(
            vec![
                d(0.0, 0, 0.5),
                d(1.0, 0, 0.9),
                d(1.0, 1, 0.8),
                d(30.0, 0, 0.9),
            ],
            0.5,
        );
        let xs: Vec<(f64, usize)> = kept.iter().map(|k| (k.bbox[0], k.class_id)).collect();
        assert_eq!(xs, vec![(1.0, 0), (30.0, 0), (1.0, 1)]);
    }

    #[test]
    fn strict_nms_stopping_at_max_keep_keeps_the_first_of_the_full_nms() {
        // Overlapping boxes of two classes from a fixed LCG: many suppressions, many kept.
        let mut x: u64 = 7;
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 33) as f64 / f64::from(1u32 << 31)
        };
        let dets: Vec<Detection> = (0..400)
            .map(|_| Detection {
                bbox: [
                    next() * 200.0,
                    next() * 200.0,
                    20.0 + next() * 40.0,
                    20.0 + next() * 40.0,
                ],
                class_id: usize::from(next() < 0.5),
                score: (next() * 100.0).round() / 100.0,
            })
            .collect();
        let full = nms_strict(dets.clone(), 0.5, 0);
        assert!(full.len() > 40, "{} kept", full.len());
        for cap in [1, 10, 40] {
            assert_eq!(nms_strict(dets.clone(), 0.5, cap), full[..cap].to_vec());
        }
    }

    #[test]
    fn decodes_both_layouts() {
        // YOLOv8: 2 classes, 3 anchors, rows = cx, cy, w, h, c0, c1.
        let v8: Vec<f32> = vec![
            10.0, 20.0, 30.0, 5.0, 5.0, 5.0, 4.0, 4.0, 4.0, 2.0, 2.0, 2.0, 0.9, 0.1, 0.2, 0.05,
            0.7, 0.1,
        ];
        let dets = decode(&v8, &[1, 6, 3], Layout::YoloV8, 2, 0.5).expect("decodes");
        assert_eq!(dets.len(), 2);
        assert_eq!((dets[0].class_id, dets[0].bbox), (0, [8.0, 4.0, 4.0, 2.0]));
        assert_eq!(dets[1].class_id, 1);
        // YOLOv5: 1 anchor, objectness 0.5 times class 0.9.
        let v5: Vec<f32> = vec![10.0, 10.0, 4.0, 4.0, 0.5, 0.9, 0.1];
        let dets = decode(&v5, &[1, 1, 7], Layout::YoloV5, 2, 0.4).expect("decodes");
        assert!((dets[0].score - 0.45).abs() < 1e-6);
        assert!(
            decode(&v8, &[1, 7, 3], Layout::YoloV8, 2, 0.5).is_err(),
            "wrong row count is refused"
        );
    }

    #[test]
    fn letterbox_pads_evenly_and_maps_back() {
        let img = Mat::new_rows_cols_with_default(
            720,
            1280,
            core::CV_8UC3,
            Scalar::new(0.0, 0.0, 255.0, 0.0),
        )
        .expect("mat");
        let lb = letterbox(&img, 640, 384).expect("letterbox");
        assert_eq!((lb.scale, lb.pad_x, lb.pad_y), (0.5, 0.0, 12.0));
        // Red in BGR becomes the first (R) plane; the padding is 114/255.
        assert!((lb.data[640 * 100] - 1.0).abs() < 1e-6);
        assert!((lb.data[0] - 114.0 / 255.0).abs() < 1e-6);
        let back = unletterbox(
            Detection {
                bbox: [100.0, 62.0, 20.0, 10.0],
                class_id: 0,
                score: 1.0,
            },
            &lb,
            1280.0,
            720.0,
        );
        assert_eq!(back.bbox, [200.0, 100.0, 40.0, 20.0]);
    }
}
