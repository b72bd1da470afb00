//! The relate stage: is a worker co-working with a machine? An ONNX pair classifier in the
//! seed's OnlyRel setting: both boxes, the machine's class and their last second of motion
//! in (the 20 features of `features`, exactly as models/train/relation.py computes them),
//! the probability of each relation class out. p(co-working) = 1 − p(not-co-working).

use crate::onnx_model::{Expect, ModelError, OnnxModel};
use crate::registry::Located;
use schemas::proto::{Proximity, Relation};
use std::collections::{BTreeMap, VecDeque};

/// Frames of box history per track (the card's `[features] history_frames`).
pub const HISTORY: usize = 10;
/// Machine classes with a one-hot feature, in the card's order.
const MACHINES: [&str; 4] = ["excavator", "wheel loader", "truck", "robot"];
const FEATURES: usize = 20;
const NOT_CO_WORKING: &str = "not-co-working";

#[derive(Debug, thiserror::Error)]
pub enum RelateError {
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error("model {model} (stage relate): {message}")]
    Card { model: String, message: String },
}

/// Box (x, y, w, h) histories of a camera's tracks, oldest first.
#[derive(Default)]
pub struct Boxes {
    tracks: BTreeMap<u32, VecDeque<[f64; 4]>>,
    seen: BTreeMap<u32, u64>,
}

impl Boxes {
    /// Records the frame's tracked boxes; forgets tracks unseen for a second.
    pub fn step(&mut self, frame: u64, boxes: &[(u32, [f64; 4])]) {
        for (id, b) in boxes {
            let h = self.tracks.entry(*id).or_default();
            h.push_back(*b);
            while h.len() > HISTORY {
                h.pop_front();
            }
            self.seen.insert(*id, frame);
        }
        let stale: Vec<u32> = self
            .seen
            .iter()
            .filter(|(_, f)| frame - **f > HISTORY as u64)
            .map(|(id, _)| *id)
            .collect();
        for id in stale {
            self.seen.remove(&id);
            self.tracks.remove(&id);
        }
    }

    fn history(&self, id: u32) -> Option<&VecDeque<[f64; 4]>> {
        self.tracks.get(&id).filter(|h| !h.is_empty())
    }
}

/// The pair's features; histories oldest first. Same formulas as the training script.
pub fn features(
    worker: &VecDeque<[f64; 4]>,
    machine: &VecDeque<[f64; 4]>,
    machine_class: &str,
    width: f64,
    height: f64,
) -> Option<[f32; FEATURES]> {
    let (w, m) = (worker.back()?, machine.back()?);
    let (w0, m0) = (worker.front()?, machine.front()?);
    let s = w[3].max(1.0);
    let c = |b: &[f64; 4]| (b[0] + b[2] / 2.0, b[1] + b[3] / 2.0);
    let foot = |b: &[f64; 4]| (b[0] + b[2] / 2.0, b[1] + b[3]);
    let ((wx, wy), (mx, my)) = (c(w), c(m));
    let ((wx0, wy0), (mx0, my0)) = (c(w0), c(m0));
    let ((wfx, wfy), (mfx, mfy)) = (foot(w), foot(m));
    let mut f = vec![
        wx / width,
        wy / height,
        w[2] / s,
        m[2] / s,
        m[3] / s,
        (mx - wx) / s,
        (my - wy) / s,
        (mfx - wfx) / s,
        (mfy - wfy) / s,
        (wx - wx0) / s,
        (wy - wy0) / s,
        (mx - mx0) / s,
        (my - my0) / s,
        ((mx - wx) - (mx0 - wx0)) / s,
        ((my - wy) - (my0 - wy0)) / s,
    ];
    f.extend(
        MACHINES
            .iter()
            .map(|k| if *k == machine_class { 1.0 } else { 0.0 }),
    );
    f.push(schemas::geometry::iou(w, m));
    let mut out = [0f32; FEATURES];
    for (o, v) in out.iter_mut().zip(f) {
        *o = v.clamp(-50.0, 50.0) as f32;
    }
    Some(out)
}

/// The classifier and its class names.
pub struct Relater {
    model: OnnxModel,
    input: String,
    output: String,
    classes: Vec<String>,
}

impl Relater {
    /// Loads the model and checks it against the card's contract: input `[-1, 20]`,
    /// output `[-1, classes]`, one class named "not-co-working".
    pub fn load(m: &Located, threads: usize) -> Result<Self, RelateError> {
        let err = |message: String| RelateError::Card {
            model: m.reference.to_string(),
            message,
        };
        let card = &m.card;
        if card.input.shape.last() != Some(&(FEATURES as i64)) {
            return Err(err(format!(
                "card {}: [input] shape {:?} must end in {FEATURES} (the pair features)",
                m.card_path.display(),
                card.input.shape
            )));
        }
        if !card.classes.iter().any(|c| c == NOT_CO_WORKING) {
            return Err(err(format!(
                "card {}: classes {:?} must include {NOT_CO_WORKING:?}",
                m.card_path.display(),
                card.classes
            )));
        }
        let model = OnnxModel::load(
            m,
            "relate",
            threads,
            &[Expect {
                name: &card.input.name,
                shape: &[-1, FEATURES as i64],
            }],
            &[Expect {
                name: &card.output.name,
                shape: &[-1, card.classes.len() as i64],
            }],
        )?;
        Ok(Relater {
            model,
            input: card.input.name.clone(),
            output: card.output.name.clone(),
            classes: card.classes.clone(),
        })
    }

    /// Classifies every worker–machine pair the boxes have a history for.
    pub fn relate(
        &mut self,
        frame: u64,
        pairs: &[Proximity],
        boxes: &Boxes,
        size: (f64, f64),
    ) -> Result<Vec<Relation>, RelateError> {
        let mut rows: Vec<(u32, u32, [f32; FEATURES])> = Vec::new();
        for p in pairs {
            let (Some(w), Some(m)) = (
                boxes.history(p.worker_track_id),
                boxes.history(p.machine_track_id),
            ) else {
                continue;
            };
            if let Some(f) = features(w, m, &p.machine_class, size.0, size.1) {
                rows.push((p.worker_track_id, p.machine_track_id, f));
            }
        }
        if rows.is_empty() {
            return Ok(Vec::new());
        }
        let probs = self.run(frame, &rows)?;
        let not = self
            .classes
            .iter()
            .position(|c| c == NOT_CO_WORKING)
            .unwrap_or(0);
        Ok(rows
            .iter()
            .zip(probs.chunks(self.classes.len()))
            .map(|((w, m, _), p)| {
                let best = p
                    .iter()
                    .enumerate()
                    .max_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(i, _)| i)
                    .unwrap_or(not);
                Relation {
                    subject_track_id: *w,
                    object_track_id: *m,
                    relation: self.classes[best].clone(),
                    p_coworking: 1.0 - f64::from(p[not]),
                    scores: p.iter().map(|v| f64::from(*v)).collect(),
                    relation_classes: self.classes.clone(),
                }
            })
            .collect())
    }

    fn run(
        &mut self,
        frame: u64,
        rows: &[(u32, u32, [f32; FEATURES])],
    ) -> Result<Vec<f32>, RelateError> {
        let data: Vec<f32> = rows.iter().flat_map(|r| r.2).collect();
        Ok(self.model.run(
            frame,
            vec![(self.input.as_str(), vec![rows.len(), FEATURES], data)],
            &self.output,
            rows.len() * self.classes.len(),
        )?)
    }
}
