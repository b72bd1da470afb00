//! Property tests: random splits of the input into states, merged in random order, give
//! exactly (bit for bit) the single-pass result, for every metric family.

mod common;

use common::{fixture, Rng};
use metrics::detection::coco::{self, CocoParams, CocoState};
use metrics::detection::{dataset, voc};
use metrics::localization::AleState;
use metrics::pose::{self, npy, PoseState};
use metrics::proximity::ProximityState;
use metrics::relation::{Entity, GtTriplet, PredTriplet, RelationState};
use metrics::state::{merge_all, Mergeable};
use metrics::trajectory::{self, csv, TrajState};
use metrics::verdict::{Level, Phase, VerdictState};

/// Splits `items` into 1..=5 random parts (some possibly empty).
fn split<T>(rng: &mut Rng, mut items: Vec<T>) -> Vec<Vec<T>> {
    rng.shuffle(&mut items);
    let parts = 1 + rng.below(5);
    let mut out: Vec<Vec<T>> = (0..parts).map(|_| Vec::new()).collect();
    for it in items {
        out[rng.below(parts)].push(it);
    }
    out
}

#[test]
fn coco_merged_equals_one_pass() {
    let g = dataset::load_gt(&fixture("coco/random2/gt.json")).unwrap();
    let d = dataset::load_dt(&fixture("coco/random2/dt.json"), &g).unwrap();
    let one = coco::evaluate(&g, &d, CocoParams::default()).unwrap();
    let want = one.summarize();
    let mut rng = Rng::new(42);
    for _ in 0..12 {
        let groups: Vec<_> = dataset::group(&g, &d).into_iter().collect();
        let states: Vec<CocoState> = split(&mut rng, groups)
            .into_iter()
            .map(|part| {
                let mut st = CocoState::new(CocoParams::default(), g.categories.clone()).unwrap();
                for ((img, cat), (gts, dets)) in part {
                    st.add_image(img, cat, &gts, dets).unwrap();
                }
                st
            })
            .collect();
        let merged = merge_all(states).unwrap();
        assert_eq!(merged, one, "merged state equals the single-pass state");
        let got = merged.summarize();
        assert_eq!(got.stats.map(f64::to_bits), want.stats.map(f64::to_bits));
        assert_eq!(got, want);
    }
}

#[test]
fn coco_merge_rejects_an_image_twice() {
    let g = dataset::load_gt(&fixture("coco/random1/gt.json")).unwrap();
    let d = dataset::load_dt(&fixture("coco/random1/dt.json"), &g).unwrap();
    let mut a = coco::evaluate(&g, &d, CocoParams::default()).unwrap();
    let b = a.clone();
    assert!(a
        .merge(b)
        .unwrap_err()
        .to_string()
        .contains("evaluated twice"));
}

#[test]
fn voc_merged_equals_one_pass() {
    let g = dataset::load_gt(&fixture("voc/random/gt.json")).unwrap();
    let d = dataset::load_dt(&fixture("voc/random/dt.json"), &g).unwrap();
    let params = voc::VocParams::default();
    let one = voc::evaluate(&g, &d, params.clone()).unwrap();
    let mut rng = Rng::new(7);
    for _ in 0..12 {
        let groups: Vec<_> = dataset::group(&g, &d).into_iter().collect();
        let states: Vec<voc::VocState> = split(&mut rng, groups)
            .into_iter()
            .map(|part| {
                let mut st = voc::VocState::new(params.clone()).unwrap();
                for ((img, cat), (gts, dets)) in part {
                    st.add_image(img, cat, &gts, dets).unwrap();
                }
                st
            })
            .collect();
        let merged = merge_all(states).unwrap();
        for interp in [
            voc::Interpolation::ElevenPoint,
            voc::Interpolation::AllPoint,
        ] {
            assert_eq!(merged.summarize(interp), one.summarize(interp));
        }
    }
}

#[test]
fn trajectory_merged_equals_one_pass() {
    let (gp, pp) = (fixture("traj/gt.csv"), fixture("traj/pred_k5.csv"));
    let one = trajectory::from_rows(&csv::read(&gp).unwrap(), &csv::read(&pp).unwrap(), &gp, &pp)
        .unwrap();
    let keys: Vec<_> = one
        .summarize()
        .unwrap()
        .per_agent
        .iter()
        .map(|r| (r.scene.clone(), r.agent.clone()))
        .collect();
    let mut rng = Rng::new(3);
    for _ in 0..12 {
        let states: Vec<TrajState> = split(&mut rng, keys.clone())
            .into_iter()
            .map(|part| {
                let mut st = TrajState::default();
                for k in part {
                    let t = one.agent(&k).unwrap().clone();
                    st.add_agent(k, t).unwrap();
                }
                st
            })
            .collect();
        let merged = merge_all(states).unwrap();
        assert_eq!(merged.summarize(), one.summarize());
    }
}

#[test]
fn pose_merged_equals_one_pass_across_frame_splits() {
    let gt = pose::poses_of(&npy::read(&fixture("pose/gt.npy")).unwrap()).unwrap();
    let pred = pose::poses_of(&npy::read(&fixture("pose/pred.npy")).unwrap()).unwrap();
    let mut one = PoseState::new(17, 1000.0).unwrap();
    for (i, (g, p)) in gt.iter().zip(&pred).enumerate() {
        let action = if i < 25 { "walk" } else { "dig" };
        one.add_frame(action, "seq", i as i64, g, p).unwrap();
    }
    let want = one.summarize();
    let mut rng = Rng::new(11);
    for _ in 0..12 {
        let frames: Vec<usize> = (0..gt.len()).collect();
        let states: Vec<PoseState> = split(&mut rng, frames)
            .into_iter()
            .map(|part| {
                let mut st = PoseState::new(17, 1000.0).unwrap();
                for i in part {
                    let action = if i < 25 { "walk" } else { "dig" };
                    st.add_frame(action, "seq", i as i64, &gt[i], &pred[i])
                        .unwrap();
                }
                st
            })
            .collect();
        let merged = merge_all(states).unwrap();
        assert_eq!(
            merged.summarize(),
            want,
            "velocity terms are stitched across splits"
        );
    }
}

#[test]
fn scalar_families_merged_equal_one_pass() {
    let mut rng = Rng::new(5);
    let n = 300;
    let rows: Vec<(usize, f64, f64)> = (0..n)
        .map(|i| (i, 1.0 + 30.0 * rng.uniform(), 30.0 * rng.uniform()))
        .collect();
    let fill = |part: &[(usize, f64, f64)]| {
        let mut p = ProximityState::default();
        let mut a = AleState::default();
        let mut v = VerdictState::default();
        for &(i, x, y) in part {
            let group = ["worker-excavator", "worker-loader"][i % 2];
            p.add(group, x, y).unwrap();
            a.add(group, [x, y], [y, x], 0.05).unwrap();
            let lv = |z: f64| {
                [Level::Safe, Level::Cautious, Level::Hazardous][((z / 10.5) as usize).min(2)]
            };
            v.add(
                group,
                (i / 2) as i64 * 660_000_000,
                lv(x),
                lv(y),
                [Phase::Proximity, Phase::Relation, Phase::Pose][i % 3],
            )
            .unwrap();
        }
        (p, a, v)
    };
    let (p1, a1, v1) = fill(&rows);
    for _ in 0..10 {
        let parts = split(&mut rng, rows.clone());
        let (mut p, mut a, mut v) = (
            ProximityState::default(),
            AleState::default(),
            VerdictState::default(),
        );
        for part in parts {
            let (pp, aa, vv) = fill(&part);
            p.merge(pp).unwrap();
            a.merge(aa).unwrap();
            v.merge(vv).unwrap();
        }
        assert_eq!(p.overall(), p1.overall());
        assert_eq!(p.group("worker-loader"), p1.group("worker-loader"));
        assert_eq!(a.overall(), a1.overall());
        assert_eq!(v.summarize(), v1.summarize());
    }
}

fn entity(class: &str, x: f64) -> Entity {
    Entity {
        class: class.to_string(),
        bbox: [x, 0.0, 10.0, 10.0],
    }
}

#[test]
fn relation_merged_equals_one_pass() {
    let mut rng = Rng::new(9);
    let rels = ["guiding", "adjusting", "filling", "not-co-working"];
    let images: Vec<(String, Vec<GtTriplet>, Vec<PredTriplet>)> = (0..40)
        .map(|i| {
            let gts: Vec<GtTriplet> = (0..rng.below(4))
                .map(|j| GtTriplet {
                    subject: entity("worker", 20.0 * j as f64),
                    relation: rels[rng.below(4)].to_string(),
                    object: entity("excavator", 20.0 * j as f64 + 5.0),
                })
                .collect();
            let preds: Vec<PredTriplet> = (0..rng.below(12))
                .map(|k| PredTriplet {
                    pair: (k / 4) as u64,
                    subject: entity("worker", 20.0 * (k / 4) as f64 + rng.below(3) as f64),
                    relation: rels[k % 4].to_string(),
                    object: entity("excavator", 20.0 * (k / 4) as f64 + 5.0),
                    score: (rng.below(10) as f64) / 10.0,
                })
                .collect();
            (format!("img{i}"), gts, preds)
        })
        .collect();
    let mut one = RelationState::new(5).unwrap();
    for (id, g, p) in &images {
        one.add_image(id, g, p).unwrap();
    }
    for _ in 0..10 {
        let parts = split(&mut rng, images.clone());
        let states: Vec<RelationState> = parts
            .into_iter()
            .map(|part| {
                let mut st = RelationState::new(5).unwrap();
                for (id, g, p) in &part {
                    st.add_image(id, g, p).unwrap();
                }
                st
            })
            .collect();
        let mut merged = RelationState::new(5).unwrap();
        for s in states {
            merged.merge(s).unwrap();
        }
        assert_eq!(merged.summarize(), one.summarize());
    }
}
