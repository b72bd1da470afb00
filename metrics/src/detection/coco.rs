//! COCO box evaluation, step for step as pycocotools' `COCOeval` (`evaluateImg`,
//! `accumulate`, `summarize`) computes it, as a mergeable state.
//!
//! The state keeps, per (category, image), the greedy match result of every kept detection
//! at every IoU threshold and area range (pycocotools' `evalImgs`). Accumulation sorts the
//! detections of a category over all images by score (stable, images in id order), so any
//! split of the images into states, merged, gives the single-pass numbers bit for bit.
//!
//! Where this departs from pycocotools (documented in docs/reports.md): a match to a
//! ground truth whose id is 0 counts as a match (pycocotools stores match ids and reads id 0
//! as "unmatched"); unknown image or category ids are errors instead of silently dropped.

use super::{sort_by_score, DetBox, GtBox};
use crate::error::{Error, Result};
use crate::geometry::{iou_with, AreaConvention};
use crate::state::Mergeable;
use crate::sum::ExactSum;
use rayon::prelude::*;
use std::collections::BTreeMap;

/// pycocotools' area ranges: all, small, medium, large (bounds inclusive on both sides).
pub const AREA_RANGES: [(f64, f64); 4] =
    [(0.0, 1e10), (0.0, 1024.0), (1024.0, 9216.0), (9216.0, 1e10)];
pub const AREA_NAMES: [&str; 4] = ["all", "small", "medium", "large"];
/// pycocotools' maximum detections per image.
pub const MAX_DETS: [usize; 3] = [1, 10, 100];
/// The names `summarize()` prints, in its order.
pub const STAT_NAMES: [&str; 12] = [
    "AP", "AP50", "AP75", "APs", "APm", "APl", "AR1", "AR10", "AR100", "ARs", "ARm", "ARl",
];
const A: usize = 4;
const M: usize = 3;

/// `np.linspace(start, stop, n)` exactly: `i * step + start`, the last point `stop`.
/// (`0.07` is not `7 * 0.01`; recall thresholds must be numpy's to compare the same.)
pub fn linspace(start: f64, stop: f64, n: usize) -> Vec<f64> {
    let step = (stop - start) / (n - 1) as f64;
    let mut v: Vec<f64> = (0..n).map(|i| i as f64 * step + start).collect();
    v[n - 1] = stop;
    v
}

/// Evaluation parameters (pycocotools `Params` for `iouType='bbox'`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CocoParams {
    /// IoU thresholds, at most 16; default `[.5:.05:.95]`.
    pub iou_thrs: Vec<f64>,
    /// Recall points; default 101 points `[0:.01:1]`.
    pub rec_thrs: Vec<f64>,
    pub convention: AreaConvention,
}

impl Default for CocoParams {
    fn default() -> Self {
        CocoParams {
            iou_thrs: linspace(0.5, 0.95, 10),
            rec_thrs: linspace(0.0, 1.0, 101),
            convention: AreaConvention::Continuous,
        }
    }
}

impl CocoParams {
    /// Parameters with a single IoU threshold (`params.iouThrs = [t]`).
    pub fn at_iou(t: f64, convention: AreaConvention) -> Result<Self> {
        if !(0.0..=1.0).contains(&t) {
            return Err(Error::Invalid(format!(
                "IoU threshold {t} is not in [0, 1]"
            )));
        }
        Ok(CocoParams {
            iou_thrs: vec![t],
            convention,
            ..Default::default()
        })
    }

    fn check(&self) -> Result<()> {
        let t = self.iou_thrs.len();
        if t == 0 || t > 16 || self.rec_thrs.is_empty() {
            return Err(Error::Invalid(format!(
                "COCO parameters need 1 to 16 IoU thresholds and some recall points (got {t})"
            )));
        }
        Ok(())
    }
}

/// One kept detection's outcome, for every area range (bit t = IoU threshold t).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetEval {
    pub det: DetBox,
    pub matched: [u16; A],
    pub ignored: [u16; A],
    /// The ground truth matched at the first threshold over all areas, with its IoU.
    pub gt_id: Option<i64>,
    pub iou: f64,
}

/// pycocotools' `evalImgs` entry for one (image, category), all area ranges at once.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageEval {
    /// Ground truths that count (not crowd, area in range), per area range.
    pub n_gt: [u32; A],
    /// Kept detections (the 100 best), highest score first.
    pub dets: Vec<DetEval>,
}

/// Mergeable COCO state: the match results per (category, image).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CocoState {
    pub params: CocoParams,
    pub categories: BTreeMap<i64, String>,
    #[serde(with = "crate::state::pairs")]
    pub evals: BTreeMap<(i64, i64), ImageEval>,
}

impl CocoState {
    pub fn new(params: CocoParams, categories: BTreeMap<i64, String>) -> Result<Self> {
        params.check()?;
        Ok(CocoState {
            params,
            categories,
            evals: BTreeMap::new(),
        })
    }

    /// Evaluates one image's ground truths and detections of one category.
    pub fn add_image(
        &mut self,
        image_id: i64,
        category_id: i64,
        gts: &[GtBox],
        dets: Vec<DetBox>,
    ) -> Result<()> {
        if !self.categories.contains_key(&category_id) {
            return Err(Error::Invalid(format!("unknown category_id {category_id}")));
        }
        if gts.is_empty() && dets.is_empty() {
            return Ok(());
        }
        let e = evaluate_image(&self.params, gts, dets);
        self.insert((category_id, image_id), e)
    }

    fn insert(&mut self, key: (i64, i64), e: ImageEval) -> Result<()> {
        if self.evals.insert(key, e).is_some() {
            return Err(Error::Merge(format!(
                "image {} category {} evaluated twice",
                key.1, key.0
            )));
        }
        Ok(())
    }

    /// Evaluates grouped (image, category) pairs in parallel.
    pub fn add_groups(&mut self, groups: Vec<((i64, i64), super::dataset::Group)>) -> Result<()> {
        if let Some(((_, c), _)) = groups
            .iter()
            .find(|((_, c), _)| !self.categories.contains_key(c))
        {
            return Err(Error::Invalid(format!("unknown category_id {c}")));
        }
        let params = &self.params;
        let done: Vec<((i64, i64), ImageEval)> = groups
            .into_par_iter()
            .filter(|(_, (g, d))| !(g.is_empty() && d.is_empty()))
            .map(|((img, cat), (g, d))| ((cat, img), evaluate_image(params, &g, d)))
            .collect();
        for (k, e) in done {
            self.insert(k, e)?;
        }
        Ok(())
    }

    /// pycocotools' `accumulate()`.
    pub fn accumulate(&self) -> Accumulated {
        let cats: Vec<i64> = self.categories.keys().copied().collect();
        let per_cat: Vec<CatCurves> = cats
            .par_iter()
            .map(|&c| self.accumulate_category(c))
            .collect();
        Accumulated {
            t: self.params.iou_thrs.len(),
            r: self.params.rec_thrs.len(),
            categories: cats,
            per_cat,
        }
    }

    fn accumulate_category(&self, cat: i64) -> CatCurves {
        let entries: Vec<&ImageEval> = self
            .evals
            .range((cat, i64::MIN)..=(cat, i64::MAX))
            .map(|(_, e)| e)
            .collect();
        // (rank in image, detection): the category's detections over images in id order,
        // then stably by score, as `np.argsort(-dtScores, kind='mergesort')`.
        let mut all: Vec<(usize, &DetEval)> = entries
            .iter()
            .flat_map(|e| e.dets.iter().enumerate())
            .collect();
        all.sort_by(|a, b| {
            b.1.det
                .score
                .partial_cmp(&a.1.det.score)
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        let combos: Vec<(usize, usize)> =
            (0..A).flat_map(|a| (0..M).map(move |m| (a, m))).collect();
        let curves: Vec<Vec<Curve>> = combos
            .par_iter()
            .map(|&(a, m)| {
                let npig: u64 = entries.iter().map(|e| e.n_gt[a] as u64).sum();
                if npig == 0 {
                    return Vec::new();
                }
                let kept: Vec<&DetEval> = all
                    .iter()
                    .filter(|(rank, _)| *rank < MAX_DETS[m])
                    .map(|(_, d)| *d)
                    .collect();
                (0..self.params.iou_thrs.len())
                    .map(|t| curve(&kept, a, t, npig, &self.params.rec_thrs))
                    .collect()
            })
            .collect();
        CatCurves { curves }
    }

    /// pycocotools' `summarize()` plus per-category AP and the average IoU of matches.
    pub fn summarize(&self) -> Summary {
        let acc = self.accumulate();
        let p = &self.params;
        let t50 = p.iou_thrs.iter().position(|&t| t == 0.5);
        let t75 = p.iou_thrs.iter().position(|&t| t == 0.75);
        let all_t: Vec<usize> = (0..p.iou_thrs.len()).collect();
        let one = |t: Option<usize>| t.map(|t| vec![t]).unwrap_or_default();
        let stats = [
            acc.mean_precision(&all_t, None, 0, 2),
            acc.mean_precision(&one(t50), None, 0, 2),
            acc.mean_precision(&one(t75), None, 0, 2),
            acc.mean_precision(&all_t, None, 1, 2),
            acc.mean_precision(&all_t, None, 2, 2),
            acc.mean_precision(&all_t, None, 3, 2),
            acc.mean_recall(&all_t, 0, 0),
            acc.mean_recall(&all_t, 0, 1),
            acc.mean_recall(&all_t, 0, 2),
            acc.mean_recall(&all_t, 1, 2),
            acc.mean_recall(&all_t, 2, 2),
            acc.mean_recall(&all_t, 3, 2),
        ];
        let per_class = acc
            .categories
            .iter()
            .enumerate()
            .map(|(k, &c)| ClassAp {
                category_id: c,
                name: self.categories.get(&c).cloned().unwrap_or_default(),
                ap: none_if_absent(acc.mean_precision(&all_t, Some(k), 0, 2)),
                ap_first_iou: none_if_absent(acc.mean_precision(&[0], Some(k), 0, 2)),
            })
            .collect();
        Summary {
            stats,
            per_class,
            avg_iou: self.average_iou(),
            first_iou: p.iou_thrs[0],
        }
    }

    /// Mean IoU of the detections matched (and counted) at the first IoU threshold, over
    /// all areas and the 100 kept per image (the seed's eq. 2.2).
    pub fn average_iou(&self) -> Option<f64> {
        let mut s = ExactSum::new();
        let mut n = 0u64;
        for d in self.evals.values().flat_map(|e| e.dets.iter()) {
            if d.gt_id.is_some() && d.ignored[0] & 1 == 0 {
                s.add(d.iou);
                n += 1;
            }
        }
        (n > 0).then(|| s.value() / n as f64)
    }
}

fn none_if_absent(v: f64) -> Option<f64> {
    (v > -1.0).then_some(v)
}

impl Mergeable for CocoState {
    fn merge(&mut self, other: Self) -> Result<()> {
        if self.categories.is_empty() && self.evals.is_empty() {
            *self = other;
            return Ok(());
        }
        if self.params != other.params {
            return Err(Error::Merge("different COCO parameters".to_string()));
        }
        for (id, name) in other.categories {
            match self.categories.get(&id) {
                Some(n) if *n != name => {
                    return Err(Error::Merge(format!(
                        "category {id} is {n:?} in one state and {name:?} in the other"
                    )))
                }
                Some(_) => {}
                None => {
                    self.categories.insert(id, name);
                }
            }
        }
        for (k, e) in other.evals {
            self.insert(k, e)?;
        }
        Ok(())
    }
}

/// pycocotools' `evaluateImg` for every area range, with `maxDet` = 100.
pub fn evaluate_image(p: &CocoParams, gts: &[GtBox], mut dets: Vec<DetBox>) -> ImageEval {
    sort_by_score(&mut dets);
    dets.truncate(MAX_DETS[M - 1]);
    // Only pairs at or over the lowest threshold can ever match: keep those per detection,
    // in ground-truth order (the skipped ones never change pycocotools' loop state).
    let floor = p
        .iou_thrs
        .iter()
        .map(|&t| t.min(1.0 - 1e-10))
        .fold(f64::INFINITY, f64::min);
    let cands: Vec<Vec<(usize, f64)>> = dets
        .iter()
        .map(|d| {
            gts.iter()
                .enumerate()
                .map(|(g, gt)| (g, iou_with(&d.bbox, &gt.bbox, p.convention, gt.crowd)))
                .filter(|&(_, v)| v >= floor)
                .collect()
        })
        .collect();
    let mut out: Vec<DetEval> = dets
        .into_iter()
        .map(|det| DetEval {
            det,
            matched: [0; A],
            ignored: [0; A],
            gt_id: None,
            iou: 0.0,
        })
        .collect();
    let mut n_gt = [0u32; A];
    for (a, &(lo, hi)) in AREA_RANGES.iter().enumerate() {
        let ig: Vec<bool> = gts
            .iter()
            .map(|g| g.crowd || g.area < lo || g.area > hi)
            .collect();
        n_gt[a] = ig.iter().filter(|&&i| !i).count() as u32;
        for (t, &thr) in p.iou_thrs.iter().enumerate() {
            match_at(gts, &ig, &cands, &mut out, a, t, thr.min(1.0 - 1e-10));
        }
        // An unmatched detection outside the range is ignored (`dtm==0 & a` in pycocotools).
        let mask = ((1u32 << p.iou_thrs.len()) - 1) as u16;
        for d in out.iter_mut() {
            let area = d.det.area();
            if area < lo || area > hi {
                d.ignored[a] |= !d.matched[a] & mask;
            }
        }
    }
    ImageEval { n_gt, dets: out }
}

/// The greedy match at one threshold and area range (pycocotools' inner loops).
fn match_at(
    gts: &[GtBox],
    ig: &[bool],
    cands: &[Vec<(usize, f64)>],
    out: &mut [DetEval],
    a: usize,
    t: usize,
    thr: f64,
) {
    let mut taken = vec![false; gts.len()];
    for (d, cand) in cands.iter().enumerate() {
        let mut best = thr;
        let mut m: Option<usize> = None;
        // Counted ground truths first, then ignored ones (the stable sort on `_ignore`).
        let order = cand
            .iter()
            .filter(|(g, _)| !ig[*g])
            .chain(cand.iter().filter(|(g, _)| ig[*g]));
        for &(g, v) in order {
            if taken[g] && !gts[g].crowd {
                continue;
            }
            if m.is_some_and(|m| !ig[m]) && ig[g] {
                break;
            }
            if v < best {
                continue;
            }
            best = v;
            m = Some(g);
        }
        let Some(g) = m else { continue };
        taken[g] = true;
        let e = &mut out[d];
        e.matched[a] |= 1 << t;
        if ig[g] {
            e.ignored[a] |= 1 << t;
        }
        if a == 0 && t == 0 {
            e.gt_id = Some(gts[g].id);
            e.iou = best;
        }
    }
}

/// Precision at the recall points and the final recall of one (category, area, maxDet, t).
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    pub precision: Vec<f64>,
    pub recall: f64,
}

fn curve(kept: &[&DetEval], a: usize, t: usize, npig: u64, rec_thrs: &[f64]) -> Curve {
    let bit = 1u16 << t;
    let npig = npig as f64;
    let mut rc = Vec::with_capacity(kept.len());
    let mut pr = Vec::with_capacity(kept.len());
    let (mut tp, mut fp) = (0u64, 0u64);
    for d in kept {
        if d.ignored[a] & bit == 0 {
            if d.matched[a] & bit != 0 {
                tp += 1;
            } else {
                fp += 1;
            }
        }
        let (tpf, fpf) = (tp as f64, fp as f64);
        rc.push(tpf / npig);
        pr.push(tpf / (fpf + tpf + f64::EPSILON));
    }
    let recall = rc.last().copied().unwrap_or(0.0);
    for i in (1..pr.len()).rev() {
        if pr[i] > pr[i - 1] {
            pr[i - 1] = pr[i];
        }
    }
    // np.searchsorted(rc, recThrs, side='left'); points past the last recall stay 0.
    let mut precision = vec![0.0; rec_thrs.len()];
    let mut i = 0;
    for (q, &r) in precision.iter_mut().zip(rec_thrs) {
        while i < rc.len() && rc[i] < r {
            i += 1;
        }
        if i == rc.len() {
            break;
        }
        *q = pr[i];
    }
    Curve { precision, recall }
}

/// Curves of one category: index `a * M + m`, then IoU threshold; empty where the
/// category has no counted ground truth in that area (pycocotools' -1).
#[derive(Clone, Debug, PartialEq)]
pub struct CatCurves {
    pub curves: Vec<Vec<Curve>>,
}

/// pycocotools' `eval['precision']` and `eval['recall']`, by category.
#[derive(Clone, Debug, PartialEq)]
pub struct Accumulated {
    pub t: usize,
    pub r: usize,
    pub categories: Vec<i64>,
    pub per_cat: Vec<CatCurves>,
}

impl Accumulated {
    /// Mean of the precision entries that are not -1 (pycocotools' `np.mean(s[s>-1])`),
    /// or -1 when there are none.
    pub fn mean_precision(&self, ts: &[usize], cat: Option<usize>, a: usize, m: usize) -> f64 {
        let mut s = ExactSum::new();
        let mut n = 0u64;
        for (k, cc) in self.per_cat.iter().enumerate() {
            if cat.is_some_and(|c| c != k) {
                continue;
            }
            let Some(cs) = cc.curves.get(a * M + m).filter(|c| !c.is_empty()) else {
                continue;
            };
            for &t in ts {
                for &q in &cs[t].precision {
                    s.add(q);
                    n += 1;
                }
            }
        }
        if n == 0 {
            -1.0
        } else {
            s.value() / n as f64
        }
    }

    /// Mean of the recall entries that are not -1, or -1.
    pub fn mean_recall(&self, ts: &[usize], a: usize, m: usize) -> f64 {
        let mut s = ExactSum::new();
        let mut n = 0u64;
        for cc in &self.per_cat {
            let Some(cs) = cc.curves.get(a * M + m).filter(|c| !c.is_empty()) else {
                continue;
            };
            for &t in ts {
                s.add(cs[t].recall);
                n += 1;
            }
        }
        if n == 0 {
            -1.0
        } else {
            s.value() / n as f64
        }
    }
}

/// AP of one category: over all thresholds, and at the first one.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ClassAp {
    pub category_id: i64,
    pub name: String,
    pub ap: Option<f64>,
    pub ap_first_iou: Option<f64>,
}

/// The twelve pycocotools stats (`STAT_NAMES` order; -1 where undefined), per-class AP and
/// the average IoU of matched detections.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    pub stats: [f64; 12],
    pub per_class: Vec<ClassAp>,
    pub avg_iou: Option<f64>,
    pub first_iou: f64,
}

/// Evaluates a whole dataset: the state the `sitecap metrics coco` command summarizes.
pub fn evaluate(
    gt: &super::dataset::CocoGt,
    dt: &[super::dataset::DtAnn],
    params: CocoParams,
) -> Result<CocoState> {
    let mut st = CocoState::new(params, gt.categories.clone())?;
    st.add_groups(super::dataset::group(gt, dt).into_iter().collect())?;
    Ok(st)
}
