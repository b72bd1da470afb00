//! COCO stats against pycocotools and VOC AP against the classic definitions
//! (rafaelpadilla/Object-Detection-Metrics, +1 areas, devkit `difficult` rule), on the
//! fixtures `fixtures/make_fixtures.py` computed with the peers themselves.

mod common;

use common::{close, fixture, json, shared_reference};
use metrics::detection::coco::{self, CocoParams, STAT_NAMES};
use metrics::detection::{dataset, voc};
use metrics::AreaConvention;
use std::path::Path;

const TOL: f64 = 1e-9;

fn check_coco(gt: &Path, dt: &Path, params: CocoParams, want: &serde_json::Value, case: &str) {
    let g = dataset::load_gt(gt).unwrap();
    let d = dataset::load_dt(dt, &g).unwrap();
    let s = coco::evaluate(&g, &d, params).unwrap().summarize();
    let stats = want["stats"].as_array().unwrap();
    for (i, name) in STAT_NAMES.iter().enumerate() {
        close(
            s.stats[i],
            stats[i].as_f64().unwrap(),
            TOL,
            &format!("{case} {name}"),
        );
    }
    for c in &s.per_class {
        let w = &want["per_class_ap"][c.category_id.to_string()];
        match (c.ap, w.as_f64()) {
            (Some(a), Some(b)) => {
                close(a, b, TOL, &format!("{case} AP of class {}", c.category_id))
            }
            (a, b) => assert_eq!(a, b, "{case} class {} defined-ness", c.category_id),
        }
    }
}

#[test]
fn coco_stats_equal_pycocotools_on_random_and_adversarial_fixtures() {
    for case in ["random1", "random2", "random3", "adversarial"] {
        let gt = fixture(&format!("coco/{case}/gt.json"));
        let dt = fixture(&format!("coco/{case}/dt.json"));
        let want = json(&format!("coco/{case}/expected.json"));
        check_coco(&gt, &dt, CocoParams::default(), &want, case);
        let single = CocoParams::at_iou(0.6, AreaConvention::Continuous).unwrap();
        check_coco(&gt, &dt, single, &want["iou_0.6"], &format!("{case} @0.6"));
    }
}

#[test]
#[ignore = "needs ../shared/reference"]
fn coco_stats_equal_pycocotools_on_real_val2014_subset() {
    let dir = shared_reference("coco_val2014_100");
    check_coco(
        &dir.join("instances_val2014_100img.json"),
        &dir.join("fakebbox100_results.json"),
        CocoParams::default(),
        &json("coco/val2014_100/expected.json"),
        "val2014_100",
    );
}

#[test]
fn voc_ap_equals_the_classic_definitions() {
    for case in ["padilla_sample", "padilla_sample_50", "random"] {
        let want = json(&format!("voc/{case}/expected.json"));
        let g = dataset::load_gt(&fixture(&format!("voc/{case}/gt.json"))).unwrap();
        let d = dataset::load_dt(&fixture(&format!("voc/{case}/dt.json")), &g).unwrap();
        let params = voc::VocParams {
            iou: want["iou"].as_f64().unwrap(),
            convention: AreaConvention::PlusOne,
        };
        let st = voc::evaluate(&g, &d, params).unwrap();
        for (interp, key) in [
            (voc::Interpolation::AllPoint, "all_point"),
            (voc::Interpolation::ElevenPoint, "eleven_point"),
        ] {
            let s = st.summarize(interp);
            let mut checked = 0;
            for c in s.classes.iter().filter(|c| c.npos > 0) {
                let w = &want["classes"][c.category_id.to_string()];
                close(
                    c.ap.unwrap(),
                    w[key].as_f64().unwrap(),
                    TOL,
                    &format!("{case} {key} class {}", c.category_id),
                );
                assert_eq!(c.tp, w["tp"].as_u64().unwrap(), "{case} tp");
                assert_eq!(c.fp, w["fp"].as_u64().unwrap(), "{case} fp");
                assert_eq!(c.npos, w["npos"].as_u64().unwrap(), "{case} npos");
                checked += 1;
            }
            assert_eq!(checked, want["classes"].as_object().unwrap().len());
            close(
                s.map.unwrap(),
                want[&format!("map_{key}")].as_f64().unwrap(),
                TOL,
                &format!("{case} mAP {key}"),
            );
        }
    }
}

#[test]
fn average_iou_is_the_mean_over_true_positives() {
    // Two detections matched at IoU 1 and 0.5 (continuous areas), one false positive.
    let gts = vec![
        metrics::detection::GtBox {
            id: 1,
            bbox: [0.0, 0.0, 10.0, 10.0],
            area: 100.0,
            crowd: false,
        },
        metrics::detection::GtBox {
            id: 2,
            bbox: [50.0, 0.0, 10.0, 10.0],
            area: 100.0,
            crowd: false,
        },
    ];
    let dets = vec![
        metrics::detection::DetBox {
            index: 0,
            bbox: [0.0, 0.0, 10.0, 10.0],
            score: 0.9,
        },
        metrics::detection::DetBox {
            index: 1,
            bbox: [50.0, 0.0, 10.0, 20.0],
            score: 0.8,
        },
        metrics::detection::DetBox {
            index: 2,
            bbox: [90.0, 0.0, 10.0, 10.0],
            score: 0.7,
        },
    ];
    let cats = [(1, "worker".to_string())].into_iter().collect();
    let mut st = coco::CocoState::new(CocoParams::default(), cats).unwrap();
    st.add_image(1, 1, &gts, dets.clone()).unwrap();
    assert_eq!(st.average_iou(), Some(0.75));
    let mut v = voc::VocState::new(voc::VocParams {
        iou: 0.5,
        convention: AreaConvention::Continuous,
    })
    .unwrap();
    v.add_image(1, 1, &gts, dets).unwrap();
    let s = v.summarize(voc::Interpolation::AllPoint);
    assert_eq!(s.avg_iou, Some(0.75));
    assert_eq!((s.classes[0].tp, s.classes[0].fp), (2, 1));
}
