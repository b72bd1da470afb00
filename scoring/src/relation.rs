//! Scoring a run's worker–machine relations against the truth's: Recall@5 of
//! (subject, relation, object) triplets, overall and per relation class, with and without
//! the graph constraint (see [`metrics::relation`]). A true triplet takes its subject and
//! object boxes from the truth's objects of those track ids; a run relation offers one
//! scored triplet per relation class it scores (its `scores` over `relation_classes`), or
//! its one `relation` at score 1 when it scores none, with the boxes of the run's objects.

use annotate::FrameAnnotations;
use metrics::relation::{Entity, GtTriplet, PredTriplet, RelationState};
use metrics::report::RelationRow;
use metrics::{Mergeable, Result};
use schemas::proto::Relation;
use std::collections::BTreeMap;

/// K of Recall@K.
pub const K: usize = 5;

/// Mergeable relation state: every class pooled, and one state per true relation class
/// (its frames are those with a true triplet of the class; all predictions compete).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RelationScoring {
    pub overall: RelationState,
    pub per_class: BTreeMap<String, RelationState>,
}

/// Recall@5 of one class or of all.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RecallAt5 {
    /// Frames with true triplets (of the class), the only ones that count.
    pub images: u64,
    pub recall_at_5: Option<f64>,
    pub recall_at_5_no_graph_constraint: Option<f64>,
}

/// What `--json` prints under `relation`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RelationScores {
    pub k: usize,
    pub images: u64,
    pub recall_at_5: Option<f64>,
    pub recall_at_5_no_graph_constraint: Option<f64>,
    pub per_class: BTreeMap<String, RecallAt5>,
}

fn entity(f: &FrameAnnotations, track: u32) -> Option<Entity> {
    let o = f.objects.iter().find(|o| o.track_id == track)?;
    Some(Entity {
        class: o.class_name.clone(),
        bbox: crate::join::boxed(o)?,
    })
}

fn truths(gt: &FrameAnnotations) -> Vec<GtTriplet> {
    gt.relations
        .iter()
        .filter_map(|r| {
            Some(GtTriplet {
                subject: entity(gt, r.subject_track_id)?,
                relation: r.relation.clone(),
                object: entity(gt, r.object_track_id)?,
            })
        })
        .collect()
}

/// A run relation's scored alternatives: one per relation class it scores.
fn alternatives(r: &Relation) -> Vec<(String, f64)> {
    if r.scores.is_empty() || r.scores.len() != r.relation_classes.len() {
        return vec![(r.relation.clone(), 1.0)];
    }
    r.relation_classes
        .iter()
        .cloned()
        .zip(r.scores.iter().copied())
        .collect()
}

fn predictions(run: &FrameAnnotations) -> Vec<PredTriplet> {
    let mut out = Vec::new();
    for (pair, r) in run.relations.iter().enumerate() {
        let (Some(s), Some(o)) = (
            entity(run, r.subject_track_id),
            entity(run, r.object_track_id),
        ) else {
            continue;
        };
        for (relation, score) in alternatives(r) {
            out.push(PredTriplet {
                pair: pair as u64,
                subject: s.clone(),
                relation,
                object: o.clone(),
                score,
            });
        }
    }
    out
}

impl RelationScoring {
    pub fn new() -> Result<Self> {
        Ok(RelationScoring {
            overall: RelationState::new(K)?,
            per_class: BTreeMap::new(),
        })
    }

    /// Scores one joined frame (`image` names it uniquely among everything merged).
    pub fn add_frame(
        &mut self,
        image: &str,
        gt: &FrameAnnotations,
        run: &FrameAnnotations,
    ) -> Result<()> {
        let (gts, preds) = (truths(gt), predictions(run));
        self.overall.add_image(image, &gts, &preds)?;
        let mut by_class: BTreeMap<&str, Vec<GtTriplet>> = BTreeMap::new();
        for g in &gts {
            by_class.entry(&g.relation).or_default().push(g.clone());
        }
        for (class, gts) in by_class {
            let st = match self.per_class.get_mut(class) {
                Some(st) => st,
                None => self
                    .per_class
                    .entry(class.to_string())
                    .or_insert(RelationState::new(K)?),
            };
            st.add_image(image, &gts, &preds)?;
        }
        Ok(())
    }

    /// Folds another run's (or session's) relation state in.
    pub fn append(&mut self, other: RelationScoring) -> Result<()> {
        self.overall.merge(other.overall)?;
        for (class, st) in other.per_class {
            match self.per_class.get_mut(&class) {
                Some(mine) => mine.merge(st)?,
                None => {
                    self.per_class.insert(class, st);
                }
            }
        }
        Ok(())
    }

    pub fn summarize(&self) -> RelationScores {
        let o = self.overall.summarize();
        let per_class = self
            .per_class
            .iter()
            .map(|(c, st)| {
                let s = st.summarize();
                let r = RecallAt5 {
                    images: s.images,
                    recall_at_5: s.recall_at_k,
                    recall_at_5_no_graph_constraint: s.recall_at_k_no_graph_constraint,
                };
                (c.clone(), r)
            })
            .collect();
        RelationScores {
            k: K,
            images: o.images,
            recall_at_5: o.recall_at_k,
            recall_at_5_no_graph_constraint: o.recall_at_k_no_graph_constraint,
            per_class,
        }
    }

    /// The rows of `relation.parquet`: overall first, then each class in name order.
    pub fn rows(&self) -> Vec<RelationRow> {
        let row = |class: Option<&String>, st: &RelationState| {
            let s = st.summarize();
            RelationRow {
                relation: class.cloned(),
                k: s.k as i64,
                images: s.images as i64,
                recall_at_k: s.recall_at_k,
                recall_at_k_no_graph_constraint: s.recall_at_k_no_graph_constraint,
                seed_eq_4_1_at_k: s.seed_eq_4_1_at_k,
            }
        };
        std::iter::once(row(None, &self.overall))
            .chain(self.per_class.iter().map(|(c, st)| row(Some(c), st)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::join::tests::object;

    fn frame(relations: Vec<Relation>) -> FrameAnnotations {
        FrameAnnotations {
            objects: vec![
                object("worker", 1, [0.0, 0.0, 10.0, 20.0], 0.9),
                object("excavator", 2, [30.0, 0.0, 40.0, 30.0], 0.9),
                object("worker", 3, [100.0, 0.0, 10.0, 20.0], 0.9),
            ],
            relations,
            ..Default::default()
        }
    }

    fn rel(s: u32, o: u32, relation: &str, scores: &[f64]) -> Relation {
        Relation {
            subject_track_id: s,
            object_track_id: o,
            relation: relation.into(),
            scores: scores.to_vec(),
            relation_classes: if scores.is_empty() {
                vec![]
            } else {
                vec!["guiding".into(), "not-co-working".into()]
            },
            ..Default::default()
        }
    }

    #[test]
    fn recall_counts_true_triplets_found_in_the_top_five() {
        let gt = frame(vec![
            rel(1, 2, "guiding", &[]),
            rel(3, 2, "not-co-working", &[]),
        ]);
        // The run finds worker 1 guiding; it scores worker 3 as guiding too, wrongly.
        let run = frame(vec![
            rel(1, 2, "guiding", &[0.8, 0.2]),
            rel(3, 2, "guiding", &[0.6, 0.4]),
        ]);
        let mut st = RelationScoring::new().unwrap();
        st.add_frame("f0", &gt, &run).unwrap();
        let s = st.summarize();
        assert_eq!(s.images, 1);
        // With the graph constraint each pair offers its best relation only: 1 of 2.
        assert_eq!(s.recall_at_5, Some(0.5));
        // Without it both alternatives of each pair compete, and both truths are found.
        assert_eq!(s.recall_at_5_no_graph_constraint, Some(1.0));
        assert_eq!(s.per_class["guiding"].recall_at_5, Some(1.0));
        assert_eq!(s.per_class["not-co-working"].recall_at_5, Some(0.0));
        let rows = st.rows();
        assert_eq!(rows.len(), 3);
        assert_eq!((rows[0].relation.as_deref(), rows[0].k), (None, 5));
    }

    #[test]
    fn frames_without_true_relations_do_not_count() {
        let run = frame(vec![rel(1, 2, "guiding", &[])]);
        let mut st = RelationScoring::new().unwrap();
        st.add_frame("f0", &frame(vec![]), &run).unwrap();
        assert_eq!(st.summarize().images, 0);
        assert_eq!(st.summarize().recall_at_5, None);
        assert!(
            st.add_frame("f0", &frame(vec![]), &run).is_err(),
            "a frame twice"
        );
    }
}
