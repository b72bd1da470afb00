//! A/B comparison of two runs over the same frames: every metric for each side, the delta
//! (B − A) and a paired bootstrap 95% confidence interval. The bootstrap resamples sessions,
//! then frames within each drawn session (both with replacement), and scores A and B on the
//! same draw, so the interval is of the difference itself. Draws are seeded per resample
//! (the seed and the resample's index), so the result is the same at any thread count.

use crate::detection::coco::{evaluate_image, CocoParams, CocoState, ImageEval};
use crate::detection::voc::{Interpolation, VocParams, VocState};
use crate::detection::{DetBox, GtBox};
use crate::error::{Error, Result};
use crate::proximity::ProximityState;
use crate::verdict::{Level, Phase, VerdictState};
use crate::AreaConvention;
use rayon::prelude::*;
use schemas::rng::SplitMix64;
use std::collections::BTreeMap;

/// What one side scored in one frame.
#[derive(Clone, Debug, Default)]
pub struct FrameScores {
    /// Per category id: the frame's ground truths and the side's detections.
    pub boxes: Vec<(i64, Vec<GtBox>, Vec<DetBox>)>,
    /// Matched worker–machine pairs: (true distance, estimated distance), metres.
    pub distances: Vec<(f64, f64)>,
    /// Matched pairs' verdicts: (pair key, frame time ns, truth, predicted, deciding phase).
    pub verdicts: Vec<(String, i64, Level, Level, Phase)>,
}

/// A side's frames, per session; A's and B's must be aligned frame for frame.
pub type Sessions = Vec<Vec<FrameScores>>;

#[derive(Clone, Debug)]
pub struct CompareParams {
    pub resamples: usize,
    pub seed: u64,
    /// Category id -> name, for COCO's state.
    pub categories: BTreeMap<i64, String>,
}

/// One metric side by side.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct MetricDelta {
    pub family: String,
    pub metric: String,
    pub a: Option<f64>,
    pub b: Option<f64>,
    pub delta: Option<f64>,
    pub ci_low: Option<f64>,
    pub ci_high: Option<f64>,
    /// The interval excludes zero.
    pub significant: bool,
    pub higher_is_better: bool,
    /// "a", "b" or "neither" (not significant, or not measurable).
    pub better: String,
}

/// The metrics compared, with which direction is better.
const METRICS: [(&str, &str, bool); 9] = [
    ("coco", "AP", true),
    ("coco", "AP50", true),
    ("coco", "AP75", true),
    ("voc11", "mAP", true),
    ("proximity", "MADE_m", false),
    ("proximity", "MAPE_pct", false),
    ("verdict", "accuracy", true),
    ("verdict", "missed_hazard_rate", false),
    ("verdict", "false_alarm_rate", false),
];

/// A frame with its COCO evaluation per category, done once (every resample reuses it).
type Evaluated<'a> = (&'a FrameScores, Vec<(i64, ImageEval)>);

/// One side's frames, per session.
struct Prepared<'a> {
    frames: Vec<Vec<Evaluated<'a>>>,
}

fn prepare<'a>(sessions: &'a Sessions, params: &CocoParams) -> Prepared<'a> {
    let frames = sessions
        .iter()
        .map(|s| {
            s.par_iter()
                .map(|f| {
                    let evals = f
                        .boxes
                        .iter()
                        .filter(|(_, g, d)| !(g.is_empty() && d.is_empty()))
                        .map(|(c, g, d)| (*c, evaluate_image(params, g, d.clone())))
                        .collect();
                    (f, evals)
                })
                .collect()
        })
        .collect();
    Prepared { frames }
}

/// A draw: (session, frame) indices, possibly repeated.
type Draw = Vec<(usize, usize)>;

fn identity(shape: &[usize]) -> Draw {
    shape
        .iter()
        .enumerate()
        .flat_map(|(s, &n)| (0..n).map(move |f| (s, f)))
        .collect()
}

/// Sessions with replacement, then frames with replacement within each drawn session.
fn resample(shape: &[usize], seed: u64, index: usize) -> Draw {
    let mut rng = SplitMix64(seed ^ (index as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03));
    let mut draw = Vec::new();
    for _ in 0..shape.len() {
        let s = rng.below(shape.len());
        for _ in 0..shape[s] {
            draw.push((s, rng.below(shape[s].max(1))));
        }
    }
    draw
}

/// Every metric of one side over a draw.
fn score(
    p: &Prepared<'_>,
    draw: &Draw,
    params: &CompareParams,
) -> Result<BTreeMap<&'static str, Option<f64>>> {
    let coco_params = CocoParams {
        convention: AreaConvention::Continuous,
        ..Default::default()
    };
    let mut coco = CocoState::new(coco_params, params.categories.clone())?;
    let mut voc = VocState::new(VocParams {
        iou: 0.5,
        convention: AreaConvention::Continuous,
    })?;
    for id in params.categories.keys() {
        voc.declare(*id);
    }
    let mut prox = ProximityState::default();
    let mut verdicts = VerdictState::default();
    for (image, &(s, f)) in draw.iter().enumerate() {
        let (frame, evals) = &p.frames[s][f];
        let image = image as i64;
        for (cat, e) in evals {
            coco.evals.insert((*cat, image), e.clone());
        }
        for (cat, g, d) in &frame.boxes {
            voc.add_image(image, *cat, g, d.clone())?;
        }
        for (truth, est) in &frame.distances {
            prox.add("overall", *truth, *est)?;
        }
        for (pair, ts, truth, pred, phase) in &frame.verdicts {
            // A frame drawn twice is two frames: its pairs get the draw's index.
            verdicts.add(&format!("{image}/{pair}"), *ts, *truth, *pred, *phase)?;
        }
    }
    let s = coco.summarize();
    let v = voc.summarize(Interpolation::ElevenPoint);
    let pr = prox.overall();
    let vs = verdicts.summarize();
    let judged: u64 = vs.confusion.iter().flatten().sum();
    let right: u64 = (0..3).map(|i| vs.confusion[i][i]).sum();
    let valid = |x: f64| (x >= 0.0).then_some(x);
    let mut out = BTreeMap::new();
    out.insert("coco/AP", valid(s.stats[0]));
    out.insert("coco/AP50", valid(s.stats[1]));
    out.insert("coco/AP75", valid(s.stats[2]));
    out.insert("voc11/mAP", v.map);
    out.insert("proximity/MADE_m", pr.as_ref().map(|p| p.made));
    out.insert("proximity/MAPE_pct", pr.as_ref().map(|p| p.mape));
    out.insert(
        "verdict/accuracy",
        (judged > 0).then(|| right as f64 / judged as f64),
    );
    out.insert("verdict/missed_hazard_rate", vs.missed_hazard_rate);
    out.insert("verdict/false_alarm_rate", vs.false_alarm_rate);
    Ok(out)
}

/// Linear-interpolated quantile of sorted values (numpy's default).
fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    Some(sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64))
}

/// Compares A with B over the same frames.
pub fn compare(a: &Sessions, b: &Sessions, params: &CompareParams) -> Result<Vec<MetricDelta>> {
    let shape: Vec<usize> = a.iter().map(Vec::len).collect();
    if shape != b.iter().map(Vec::len).collect::<Vec<_>>() {
        return Err(Error::Invalid(
            "A and B do not cover the same frames of the same sessions".into(),
        ));
    }
    if params.resamples == 0 {
        return Err(Error::Invalid("resamples must be at least 1".into()));
    }
    let coco_params = CocoParams {
        convention: AreaConvention::Continuous,
        ..Default::default()
    };
    let (pa, pb) = (prepare(a, &coco_params), prepare(b, &coco_params));
    let all = identity(&shape);
    let (point_a, point_b) = (score(&pa, &all, params)?, score(&pb, &all, params)?);
    let deltas: Vec<BTreeMap<&str, Option<f64>>> = (0..params.resamples)
        .into_par_iter()
        .map(|i| {
            let draw = resample(&shape, params.seed, i);
            let (sa, sb) = (score(&pa, &draw, params)?, score(&pb, &draw, params)?);
            Ok(sa
                .iter()
                .map(|(k, va)| (*k, va.zip(sb.get(k).copied().flatten()).map(|(x, y)| y - x)))
                .collect())
        })
        .collect::<Result<_>>()?;
    Ok(METRICS
        .iter()
        .map(|&(family, metric, higher_is_better)| {
            let key = format!("{family}/{metric}");
            let (va, vb) = (point_a[key.as_str()], point_b[key.as_str()]);
            let mut d: Vec<f64> = deltas
                .iter()
                .filter_map(|m| m.get(key.as_str()).copied().flatten())
                .collect();
            d.sort_by(f64::total_cmp);
            let (lo, hi) = (quantile(&d, 0.025), quantile(&d, 0.975));
            let significant = matches!((lo, hi), (Some(l), Some(h)) if l > 0.0 || h < 0.0);
            let delta = va.zip(vb).map(|(x, y)| y - x);
            let better = match (significant, delta) {
                (true, Some(dv)) if (dv > 0.0) == higher_is_better => "b",
                (true, Some(_)) => "a",
                _ => "neither",
            };
            MetricDelta {
                family: family.into(),
                metric: metric.into(),
                a: va,
                b: vb,
                delta,
                ci_low: lo,
                ci_high: hi,
                significant,
                higher_is_better,
                better: better.into(),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gt(id: i64, x: f64) -> GtBox {
        GtBox {
            id,
            bbox: [x, 0.0, 10.0, 10.0],
            area: 100.0,
            crowd: false,
        }
    }

    fn det(index: u32, x: f64, score: f64) -> DetBox {
        DetBox {
            index,
            bbox: [x, 0.0, 10.0, 10.0],
            score,
        }
    }

    /// Frames with two objects each: A finds one of them, B both.
    fn sides(frames: usize) -> (Sessions, Sessions) {
        let mk = |both: bool| -> Vec<FrameScores> {
            (0..frames)
                .map(|i| {
                    let mut d = vec![det(0, 0.0, 0.9)];
                    if both || i % 5 == 0 {
                        d.push(det(1, 50.0, 0.8));
                    }
                    FrameScores {
                        boxes: vec![(1, vec![gt(1, 0.0), gt(2, 50.0)], d)],
                        distances: vec![(10.0, if both { 10.1 } else { 12.0 })],
                        verdicts: Vec::new(),
                    }
                })
                .collect()
        };
        (vec![mk(false), mk(false)], vec![mk(true), mk(true)])
    }

    fn params(resamples: usize) -> CompareParams {
        CompareParams {
            resamples,
            seed: 7,
            categories: [(1, "worker".to_string())].into(),
        }
    }

    #[test]
    fn a_clear_improvement_is_significant_and_named() {
        let (a, b) = sides(40);
        let r = compare(&a, &b, &params(200)).expect("compare");
        let ap50 = r.iter().find(|m| m.metric == "AP50").expect("AP50");
        assert!(ap50.delta.expect("delta") > 0.3, "{ap50:?}");
        assert!(ap50.significant && ap50.better == "b", "{ap50:?}");
        let made = r.iter().find(|m| m.metric == "MADE_m").expect("MADE");
        assert!((made.delta.expect("delta") + 1.9).abs() < 1e-9, "{made:?}");
        assert_eq!(made.better, "b", "lower MADE is better");
        let v = r.iter().find(|m| m.family == "verdict").expect("verdict");
        assert_eq!((v.a, v.b, v.better.as_str()), (None, None, "neither"));
    }

    #[test]
    fn identical_sides_differ_by_nothing_and_the_seed_fixes_the_interval() {
        let (a, _) = sides(30);
        let r = compare(&a, &a, &params(50)).expect("compare");
        assert!(r
            .iter()
            .filter(|m| m.a.is_some())
            .all(|m| m.delta == Some(0.0) && !m.significant && m.ci_low == Some(0.0)));
        let (a, b) = sides(30);
        let once = compare(&a, &b, &params(50)).expect("compare");
        let twice = compare(&a, &b, &params(50)).expect("compare");
        assert_eq!(once, twice);
        let other = compare(
            &a,
            &b,
            &CompareParams {
                seed: 8,
                ..params(50)
            },
        )
        .expect("compare");
        assert_ne!(once, other, "another seed, other draws");
    }

    #[test]
    fn misaligned_sides_are_refused() {
        let (a, mut b) = sides(10);
        b[1].pop();
        assert!(compare(&a, &b, &params(10)).is_err());
    }
}
