//! Visual relations: Recall@K over (subject, relation, object) triplets.
//!
//! A prediction recalls a ground-truth triplet when the subject class, relation and object
//! class agree and both boxes overlap their ground truth at IoU ≥ 0.5. Recall@K of an image
//! is the fraction of its ground-truth triplets recalled by its K best predictions; the
//! metric is the mean over images that have ground truth (the standard definition, as in
//! Lu et al. 2016 and Newell & Deng 2017).
//!
//! *With graph constraint* each (subject, object) pair contributes only its best-scoring
//! relation; *without*, every scored relation of every pair competes for the K places.
//!
//! The seed's eq. 4.1 divides the number of correct predictions in the top K by K, not by
//! the number of ground-truth triplets: that is a precision@K. It is reported under its
//! own name, `seed_eq_4_1_at_k` (a prediction is correct when it matches some ground-truth triplet).

use crate::detection::check_bbox;
use crate::error::{Error, Result};
use crate::geometry::{iou_with, AreaConvention};
use crate::state::Mergeable;
use crate::sum::Mean;
use std::collections::BTreeSet;

/// A labelled box.
#[derive(Clone, Debug, PartialEq)]
pub struct Entity {
    pub class: String,
    pub bbox: [f64; 4],
}

/// A ground-truth relation.
#[derive(Clone, Debug, PartialEq)]
pub struct GtTriplet {
    pub subject: Entity,
    pub relation: String,
    pub object: Entity,
}

/// A scored relation prediction. Predictions with the same `pair` are alternative
/// relations of one (subject, object) pair.
#[derive(Clone, Debug, PartialEq)]
pub struct PredTriplet {
    pub pair: u64,
    pub subject: Entity,
    pub relation: String,
    pub object: Entity,
    pub score: f64,
}

const LOC_IOU: f64 = 0.5;

/// Mergeable Recall@K state: per-image recall and seed-eq.-4.1 values.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RelationState {
    pub k: usize,
    images: BTreeSet<String>,
    recall_graph: Mean,
    recall_free: Mean,
    seed_graph: Mean,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RelationSummary {
    pub k: usize,
    pub images: u64,
    pub recall_at_k: Option<f64>,
    pub recall_at_k_no_graph_constraint: Option<f64>,
    /// The seed's eq. 4.1 (a precision@K; see the module doc), with graph constraint.
    pub seed_eq_4_1_at_k: Option<f64>,
}

fn matches(p: &PredTriplet, g: &GtTriplet) -> bool {
    let loc = |a: &Entity, b: &Entity| {
        a.class == b.class
            && iou_with(&a.bbox, &b.bbox, AreaConvention::Continuous, false) >= LOC_IOU
    };
    p.relation == g.relation && loc(&p.subject, &g.subject) && loc(&p.object, &g.object)
}

/// The top K predictions, best score first, ties in input order.
fn top_k(preds: &[PredTriplet], k: usize, graph: bool) -> Vec<&PredTriplet> {
    let mut idx: Vec<usize> = (0..preds.len()).collect();
    idx.sort_by(|&a, &b| {
        preds[b]
            .score
            .partial_cmp(&preds[a].score)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut seen = BTreeSet::new();
    idx.into_iter()
        .filter(|&i| !graph || seen.insert(preds[i].pair))
        .take(k)
        .map(|i| &preds[i])
        .collect()
}

/// (ground truths recalled by any of `top`, predictions of `top` that match any ground
/// truth): the usual evaluation, where one prediction may recall two identical triplets.
fn count(top: &[&PredTriplet], gts: &[GtTriplet]) -> (usize, usize) {
    let recalled = gts
        .iter()
        .filter(|g| top.iter().any(|p| matches(p, g)))
        .count();
    let correct = top
        .iter()
        .filter(|p| gts.iter().any(|g| matches(p, g)))
        .count();
    (recalled, correct)
}

impl RelationState {
    pub fn new(k: usize) -> Result<Self> {
        if k == 0 {
            return Err(Error::Invalid("Recall@K needs K ≥ 1".to_string()));
        }
        Ok(RelationState {
            k,
            ..Default::default()
        })
    }

    /// Adds one image. Images without ground truth do not count (recall is undefined).
    pub fn add_image(
        &mut self,
        image: &str,
        gts: &[GtTriplet],
        preds: &[PredTriplet],
    ) -> Result<()> {
        for p in preds {
            check_bbox(&p.subject.bbox)?;
            check_bbox(&p.object.bbox)?;
            if !p.score.is_finite() {
                return Err(Error::Invalid(format!(
                    "image {image}: score is not finite"
                )));
            }
        }
        for g in gts {
            check_bbox(&g.subject.bbox)?;
            check_bbox(&g.object.bbox)?;
        }
        if !self.images.insert(image.to_string()) {
            return Err(Error::Merge(format!("image {image} added twice")));
        }
        if gts.is_empty() {
            return Ok(());
        }
        let n = gts.len() as f64;
        let (rec_g, correct_g) = count(&top_k(preds, self.k, true), gts);
        let (rec_f, _) = count(&top_k(preds, self.k, false), gts);
        self.recall_graph.add(rec_g as f64 / n);
        self.recall_free.add(rec_f as f64 / n);
        self.seed_graph.add(correct_g as f64 / self.k as f64);
        Ok(())
    }

    pub fn summarize(&self) -> RelationSummary {
        RelationSummary {
            k: self.k,
            images: self.recall_graph.count,
            recall_at_k: self.recall_graph.value(),
            recall_at_k_no_graph_constraint: self.recall_free.value(),
            seed_eq_4_1_at_k: self.seed_graph.value(),
        }
    }
}

impl Mergeable for RelationState {
    fn merge(&mut self, other: Self) -> Result<()> {
        if self.images.is_empty() && self.recall_graph.count == 0 {
            *self = other;
            return Ok(());
        }
        if self.k != other.k {
            return Err(Error::Merge(format!(
                "Recall@{} and Recall@{}",
                self.k, other.k
            )));
        }
        if let Some(i) = other.images.iter().find(|i| self.images.contains(*i)) {
            return Err(Error::Merge(format!("image {i} in both states")));
        }
        self.images.extend(other.images);
        self.recall_graph.merge(&other.recall_graph);
        self.recall_free.merge(&other.recall_free);
        self.seed_graph.merge(&other.seed_graph);
        Ok(())
    }
}
