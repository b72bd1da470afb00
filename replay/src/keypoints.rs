//! The keypoint stage's model: a 2D pose model in the YOLO-pose layout (Ultralytics
//! YOLOv8/11-pose exports, `keypoints@v1`), run on each frame in the engine's stateless
//! part. Its output `[1, 4 + C + K*D, N]` holds per anchor a box (centre, size), C class
//! scores and K keypoints of D values (x, y and, with D = 3, a visibility score), all in
//! input pixels; candidates above the score threshold go through greedy NMS and are mapped
//! back into the frame. The stateful part ([`match_people`]) gives each tracked worker the
//! person whose box overlaps its box most.

use crate::detect::{self, Letterboxed, Preprocess};
use crate::onnx_model::{Expect, ModelError, OnnxModel};
use crate::registry::Located;
use opencv::core::Mat;
use opencv::prelude::*;
use schemas::geometry::iou;

/// One person the keypoint model found, in frame pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// x, y, width, height.
    pub bbox: [f64; 4],
    pub score: f64,
    /// x, y and visibility score (1 where the model gives none) per keypoint.
    pub keypoints: Vec<[f64; 3]>,
}

/// The contract of a keypoint model, from its card and the pipeline's thresholds.
#[derive(Debug, Clone)]
pub struct KeypointSpec {
    pub input_name: String,
    pub output_name: String,
    pub input_width: usize,
    pub input_height: usize,
    pub classes: usize,
    pub count: usize,
    pub dims: usize,
    pub order: String,
    pub preprocess: Preprocess,
    pub score_threshold: f64,
    pub iou_threshold: f64,
}

impl KeypointSpec {
    /// Rows per anchor: 4 + C + K*D.
    pub fn rows(&self) -> usize {
        4 + self.classes + self.count * self.dims
    }

    /// The spec of a located keypoint model; the card must say `task = "keypoints"` with a
    /// `[keypoints]` table whose count fits the output's rows.
    pub fn of(m: &Located, score_threshold: f64, iou_threshold: f64) -> Result<Self, String> {
        let c = &m.card;
        let card = m.card_path.display();
        if c.task != "keypoints" {
            return Err(format!(
                "card {card}: task {:?} is not \"keypoints\"; [keypoints] model takes a 2D keypoint model (sitecap models import of a YOLO-pose export)",
                c.task
            ));
        }
        let k = c
            .keypoints
            .as_ref()
            .ok_or_else(|| format!("card {card}: no [keypoints] table (count, dims, order)"))?;
        let shape = &c.input.shape;
        if shape.len() != 4 || shape[2] <= 0 || shape[3] <= 0 {
            return Err(format!(
                "card {card}: [input] shape {shape:?} is not [1, 3, H, W]"
            ));
        }
        let preprocess = match c.input.preprocess.as_str() {
            "" | "letterbox" => Preprocess::Letterbox,
            "ultralytics" => Preprocess::Ultralytics,
            other => {
                return Err(format!(
                "card {card}: [input] preprocess {other:?} is not \"ultralytics\" or \"letterbox\""
            ))
            }
        };
        let spec = KeypointSpec {
            input_name: c.input.name.clone(),
            output_name: c.output.name.clone(),
            input_width: shape[3] as usize,
            input_height: shape[2] as usize,
            classes: c.classes.len().max(1),
            count: k.count,
            dims: k.dims,
            order: k.order.clone(),
            preprocess,
            score_threshold,
            iou_threshold,
        };
        let rows = c.output.shape.get(1).copied().unwrap_or(-1);
        if c.output.layout != "yolov8-pose" || !(k.dims == 2 || k.dims == 3) {
            return Err(format!(
                "card {card}: [output] layout {:?} with {} values per keypoint is not yolov8-pose with 2 or 3",
                c.output.layout, k.dims
            ));
        }
        if rows > 0 && rows as usize != spec.rows() {
            return Err(format!(
                "card {card}: [keypoints] count {} x {} values and {} classes make 4 + {} + {}x{} = {} rows, but [output] shape {:?} has {rows}",
                k.count, k.dims, spec.classes, spec.classes, k.count, k.dims, spec.rows(), c.output.shape
            ));
        }
        Ok(spec)
    }
}

/// A keypoint model session.
pub struct KeypointModel {
    model: OnnxModel,
    pub spec: KeypointSpec,
}

impl KeypointModel {
    /// Loads the model and checks its graph against the card: the output must have the
    /// rows the card's keypoint count makes.
    pub fn load(m: &Located, spec: KeypointSpec, threads: usize) -> Result<Self, ModelError> {
        let (h, w) = (spec.input_height as i64, spec.input_width as i64);
        let model = OnnxModel::load(
            m,
            "keypoints",
            threads,
            &[Expect {
                name: &spec.input_name,
                shape: &[-1, 3, h, w],
            }],
            &[Expect {
                name: &spec.output_name,
                shape: &[-1, spec.rows() as i64, -1],
            }],
        )?;
        Ok(KeypointModel { model, spec })
    }

    /// The people in a BGR frame (frame index `frame` names it in errors; a NaN keypoint is
    /// an error naming model, stage and frame).
    pub fn run(&mut self, bgr: &Mat, frame: u64) -> Result<Vec<Person>, ModelError> {
        let s = &self.spec;
        let (w, h) = (s.input_width, s.input_height);
        let lb = match s.preprocess {
            Preprocess::Letterbox => detect::letterbox(bgr, w, h),
            Preprocess::Ultralytics => detect::letterbox_ultralytics(bgr, w, h),
        }
        .map_err(|e| self.model.load_error(format!("image processing: {e}")))?;
        let input = (s.input_name.as_str(), vec![1, 3, h, w], lb.data.clone());
        let (shape, values) = self.model.run_shaped(frame, vec![input], &s.output_name)?;
        let rows = s.rows();
        if shape.len() != 3 || shape[0] != 1 || shape[1] as usize != rows {
            return Err(ModelError::Frame {
                model: self.model.model.clone(),
                stage: "keypoints",
                frame,
                message: format!(
                    "output {} has shape {shape:?}, not [1, {rows}, N]",
                    s.output_name
                ),
            });
        }
        let n = shape[2] as usize;
        let raw = decode(&values, n, s);
        let kept = nms(raw, s.iou_threshold);
        let (iw, ih) = (bgr.cols() as f64, bgr.rows() as f64);
        Ok(kept
            .into_iter()
            .map(|p| unletterbox(p, &lb, iw, ih))
            .collect())
    }
}

/// The candidates of one output `[rows, n]` (row-major) above the score threshold, in input
/// pixels and anchor order.
pub fn decode(v: &[f32], n: usize, s: &KeypointSpec) -> Vec<Person> {
    let at = |row: usize, a: usize| f64::from(v[row * n + a]);
    let mut out = Vec::new();
    for a in 0..n {
        let score = (0..s.classes)
            .map(|c| at(4 + c, a))
            .fold(f64::NEG_INFINITY, f64::max);
        let keep = match s.preprocess {
            Preprocess::Ultralytics => score > s.score_threshold,
            Preprocess::Letterbox => score >= s.score_threshold,
        };
        if !keep {
            continue;
        }
        let (cx, cy, bw, bh) = (at(0, a), at(1, a), at(2, a), at(3, a));
        let base = 4 + s.classes;
        let keypoints = (0..s.count)
            .map(|k| {
                let r = base + k * s.dims;
                let vis = if s.dims == 3 { at(r + 2, a) } else { 1.0 };
                [at(r, a), at(r + 1, a), vis]
            })
            .collect();
        out.push(Person {
            bbox: [cx - bw / 2.0, cy - bh / 2.0, bw, bh],
            score,
            keypoints,
        });
    }
    out
}

/// Greedy NMS, highest score first; equal scores keep anchor order.
pub fn nms(people: Vec<Person>, iou_threshold: f64) -> Vec<Person> {
    let mut order: Vec<usize> = (0..people.len()).collect();
    order.sort_by(|&a, &b| people[b].score.total_cmp(&people[a].score).then(a.cmp(&b)));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep
            .iter()
            .all(|&k| iou(&people[k].bbox, &people[i].bbox) <= iou_threshold)
        {
            keep.push(i);
        }
    }
    let mut slots: Vec<Option<Person>> = people.into_iter().map(Some).collect();
    keep.iter().filter_map(|&k| slots[k].take()).collect()
}

fn unletterbox(mut p: Person, lb: &Letterboxed, iw: f64, ih: f64) -> Person {
    let back = |x: f64, pad: f64, max: f64| ((x - pad) / lb.scale).clamp(0.0, max);
    let x0 = back(p.bbox[0], lb.pad_x, iw);
    let y0 = back(p.bbox[1], lb.pad_y, ih);
    let x1 = back(p.bbox[0] + p.bbox[2], lb.pad_x, iw);
    let y1 = back(p.bbox[1] + p.bbox[3], lb.pad_y, ih);
    p.bbox = [x0, y0, x1 - x0, y1 - y0];
    for k in &mut p.keypoints {
        // Keypoints are not clipped: one outside the frame is what the model says.
        k[0] = (k[0] - lb.pad_x) / lb.scale;
        k[1] = (k[1] - lb.pad_y) / lb.scale;
    }
    p
}

/// Each worker (track id, box) with the person whose box overlaps its box most (IoU at
/// least `min_iou`), each person taken once, best overlaps first; sorted by track id.
pub fn match_people<'a>(
    workers: &[(u32, [f64; 4])],
    people: &'a [Person],
    min_iou: f64,
) -> Vec<(u32, &'a Person)> {
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, (_, b)) in workers.iter().enumerate() {
        for (j, p) in people.iter().enumerate() {
            let o = iou(b, &p.bbox);
            if o >= min_iou {
                candidates.push((o, i, j));
            }
        }
    }
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut used_w, mut used_p) = (Vec::new(), Vec::new());
    let mut out = Vec::new();
    for (_, i, j) in candidates {
        if used_w.contains(&i) || used_p.contains(&j) {
            continue;
        }
        used_w.push(i);
        used_p.push(j);
        out.push((workers[i].0, &people[j]));
    }
    out.sort_by_key(|(id, _)| *id);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> KeypointSpec {
        KeypointSpec {
            input_name: "images".into(),
            output_name: "output0".into(),
            input_width: 64,
            input_height: 64,
            classes: 1,
            count: 2,
            dims: 3,
            order: "test2".into(),
            preprocess: Preprocess::Letterbox,
            score_threshold: 0.5,
            iou_threshold: 0.5,
        }
    }

    /// Anchors as columns of a [11, n] output.
    fn output(anchors: &[[f32; 11]]) -> Vec<f32> {
        let n = anchors.len();
        let mut v = vec![0.0; 11 * n];
        for (a, col) in anchors.iter().enumerate() {
            for (r, x) in col.iter().enumerate() {
                v[r * n + a] = *x;
            }
        }
        v
    }

    #[test]
    fn candidates_decode_and_overlaps_are_suppressed() {
        let v = output(&[
            [
                20.0, 20.0, 10.0, 20.0, 0.9, 18.0, 12.0, 0.8, 22.0, 28.0, 0.1,
            ],
            [
                21.0, 20.0, 10.0, 20.0, 0.95, 19.0, 12.0, 0.9, 23.0, 28.0, 0.2,
            ],
            [50.0, 50.0, 8.0, 8.0, 0.6, 50.0, 47.0, 0.7, 50.0, 53.0, 0.7],
            [10.0, 50.0, 8.0, 8.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        ]);
        let s = spec();
        let raw = decode(&v, 4, &s);
        assert_eq!(raw.len(), 3, "one is under the threshold");
        assert_eq!(raw[0].bbox, [15.0, 10.0, 10.0, 20.0]);
        assert_eq!(raw[0].keypoints[1], [22.0, 28.0, 0.1f32 as f64]);
        let kept = nms(raw, s.iou_threshold);
        let scores: Vec<f64> = kept.iter().map(|p| p.score).collect();
        assert_eq!(scores, vec![0.95f32 as f64, 0.6f32 as f64]);
    }

    #[test]
    fn workers_take_the_most_overlapping_person_once() {
        let person = |x: f64| Person {
            bbox: [x, 0.0, 10.0, 20.0],
            score: 0.9,
            keypoints: vec![],
        };
        let people = [person(0.0), person(4.0), person(100.0)];
        let workers = [(7, [3.0, 0.0, 10.0, 20.0]), (2, [1.0, 0.0, 10.0, 20.0])];
        let m = match_people(&workers, &people, 0.3);
        let got: Vec<(u32, f64)> = m.iter().map(|(id, p)| (*id, p.bbox[0])).collect();
        assert_eq!(got, vec![(2, 0.0), (7, 4.0)]);
    }
}
