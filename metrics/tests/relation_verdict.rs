//! Recall@K with and without graph constraint, and the seed's eq. 4.1, on hand-made cases.

use metrics::relation::{Entity, GtTriplet, PredTriplet, RelationState};

fn e(class: &str, x: f64) -> Entity {
    Entity {
        class: class.to_string(),
        bbox: [x, 0.0, 10.0, 10.0],
    }
}

fn gt(rel: &str, x: f64) -> GtTriplet {
    GtTriplet {
        subject: e("worker", x),
        relation: rel.to_string(),
        object: e("excavator", x + 50.0),
    }
}

fn pred(pair: u64, rel: &str, x: f64, score: f64) -> PredTriplet {
    PredTriplet {
        pair,
        subject: e("worker", x),
        relation: rel.to_string(),
        object: e("excavator", x + 50.0),
        score,
    }
}

#[test]
fn graph_constraint_keeps_one_relation_per_pair() {
    // Pair 0 is truly "guiding"; the model ranks "filling" first for it.
    // Pair 1 is truly "adjusting" and is predicted so, but its subject box is off (IoU < 0.5).
    let gts = vec![gt("guiding", 0.0), gt("adjusting", 100.0)];
    let preds = vec![
        pred(0, "filling", 0.0, 0.9),
        pred(0, "guiding", 0.0, 0.8),
        pred(1, "adjusting", 106.0, 0.7),
    ];
    let mut k1 = RelationState::new(2).unwrap();
    k1.add_image("a", &gts, &preds).unwrap();
    let s = k1.summarize();
    // With the constraint: top-2 = pair 0 "filling", pair 1 (mislocated): nothing recalled.
    assert_eq!(s.recall_at_k, Some(0.0));
    // Without: top-2 = both relations of pair 0: "guiding" recalled, 1 of 2.
    assert_eq!(s.recall_at_k_no_graph_constraint, Some(0.5));
    assert_eq!(s.seed_eq_4_1_at_k, Some(0.0));

    let mut k5 = RelationState::new(5).unwrap();
    k5.add_image(
        "a",
        &gts,
        &[
            pred(0, "guiding", 1.0, 0.9),
            pred(1, "adjusting", 101.0, 0.5),
        ],
    )
    .unwrap();
    k5.add_image("b", &[gt("filling", 0.0)], &[]).unwrap();
    k5.add_image("no-gt", &[], &[pred(0, "guiding", 1.0, 0.9)])
        .unwrap();
    let s = k5.summarize();
    assert_eq!(s.images, 2, "images without ground truth do not count");
    assert_eq!(s.recall_at_k, Some(0.5)); // (2/2 + 0/1) / 2
                                          // eq. 4.1: correct in top 5 / 5, averaged: (2/5 + 0/5) / 2.
    assert_eq!(s.seed_eq_4_1_at_k, Some(0.2));
}
