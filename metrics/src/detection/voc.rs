//! PASCAL VOC average precision: 11-point interpolation (seed eq. 2.1, VOC2007) and
//! all-point interpolation (VOC2010+), with the devkit's matching: each detection, best
//! score first, takes the ground truth it overlaps most; at IoU >= the threshold it is a
//! true positive unless that ground truth is already taken (then a false positive) or
//! `difficult` (then it is not counted at all).
//!
//! Ties in score keep input order: images in id order, then the order of the results file.

use super::{sort_by_score, DetBox, GtBox};
use crate::error::{Error, Result};
use crate::geometry::{iou_with, AreaConvention};
use crate::state::Mergeable;
use crate::sum::ExactSum;
use std::collections::{BTreeMap, BTreeSet};

/// How precision is interpolated over recall.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Interpolation {
    /// Mean of the interpolated precision at recall 0, 0.1, ..., 1 (VOC2007, seed eq. 2.1).
    ElevenPoint,
    /// Area under the interpolated precision-recall curve (VOC2010 onwards).
    AllPoint,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VocParams {
    pub iou: f64,
    pub convention: AreaConvention,
}

impl Default for VocParams {
    fn default() -> Self {
        VocParams {
            iou: 0.5,
            convention: AreaConvention::PlusOne,
        }
    }
}

/// One counted detection: true or false positive, with the IoU of its match.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Scored {
    score: f64,
    image_id: i64,
    index: u32,
    tp: bool,
    iou: f64,
}

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct ClassState {
    npos: u64,
    dets: Vec<Scored>,
}

/// Mergeable VOC state: per class, the counted ground truths and the scored detections.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VocState {
    pub params: VocParams,
    classes: BTreeMap<i64, ClassState>,
    seen: BTreeSet<(i64, i64)>,
}

/// AP of one class.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VocClass {
    pub category_id: i64,
    pub ap: Option<f64>,
    pub npos: u64,
    pub tp: u64,
    pub fp: u64,
    /// Mean IoU of the true positives (seed eq. 2.2 for this class).
    pub avg_iou: Option<f64>,
}

/// mAP over the classes that have ground truth, and the average IoU of all true positives.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VocSummary {
    pub map: Option<f64>,
    pub avg_iou: Option<f64>,
    pub classes: Vec<VocClass>,
}

impl VocState {
    pub fn new(params: VocParams) -> Result<Self> {
        if !(0.0..=1.0).contains(&params.iou) {
            return Err(Error::Invalid(format!(
                "IoU threshold {} is not in [0, 1]",
                params.iou
            )));
        }
        Ok(VocState {
            params,
            ..Default::default()
        })
    }

    /// Declares a class so that it is reported even without ground truth or detections.
    pub fn declare(&mut self, category_id: i64) {
        self.classes.entry(category_id).or_default();
    }

    /// Matches one image's detections of one class against its ground truths.
    pub fn add_image(
        &mut self,
        image_id: i64,
        category_id: i64,
        gts: &[GtBox],
        mut dets: Vec<DetBox>,
    ) -> Result<()> {
        if !self.seen.insert((category_id, image_id)) {
            return Err(Error::Merge(format!(
                "image {image_id} category {category_id} evaluated twice"
            )));
        }
        sort_by_score(&mut dets);
        let cs = self.classes.entry(category_id).or_default();
        cs.npos += gts.iter().filter(|g| !g.crowd).count() as u64;
        let mut taken = vec![false; gts.len()];
        for d in dets {
            // The first ground truth with the largest overlap (strict >), as the devkit.
            let mut best = (f64::NEG_INFINITY, None);
            for (g, gt) in gts.iter().enumerate() {
                let v = iou_with(&d.bbox, &gt.bbox, self.params.convention, false);
                if v > best.0 {
                    best = (v, Some(g));
                }
            }
            let (v, g) = best;
            let tp = match g.filter(|_| v >= self.params.iou) {
                Some(g) if gts[g].crowd => continue,
                Some(g) if !taken[g] => {
                    taken[g] = true;
                    true
                }
                _ => false,
            };
            cs.dets.push(Scored {
                score: d.score,
                image_id,
                index: d.index,
                tp,
                iou: v.max(0.0),
            });
        }
        Ok(())
    }

    pub fn summarize(&self, interp: Interpolation) -> VocSummary {
        let classes: Vec<VocClass> = self
            .classes
            .iter()
            .map(|(&c, cs)| class_ap(c, cs, interp))
            .collect();
        let aps: Vec<f64> = classes.iter().filter_map(|c| c.ap).collect();
        let mut sum = ExactSum::new();
        aps.iter().for_each(|&a| sum.add(a));
        let mut ious = ExactSum::new();
        let mut n = 0u64;
        for d in self.classes.values().flat_map(|c| c.dets.iter()) {
            if d.tp {
                ious.add(d.iou);
                n += 1;
            }
        }
        VocSummary {
            map: (!aps.is_empty()).then(|| sum.value() / aps.len() as f64),
            avg_iou: (n > 0).then(|| ious.value() / n as f64),
            classes,
        }
    }
}

impl VocState {
    /// The same state under new category and image ids (e.g. one session's ids put into the
    /// ids of several sessions pooled). The maps must be one-to-one; the ranking of tied
    /// detections follows the new image ids.
    pub fn rekey(self, category: impl Fn(i64) -> i64, image: impl Fn(i64) -> i64) -> VocState {
        let classes = self
            .classes
            .into_iter()
            .map(|(c, mut cs)| {
                cs.dets
                    .iter_mut()
                    .for_each(|d| d.image_id = image(d.image_id));
                (category(c), cs)
            })
            .collect();
        let seen = self
            .seen
            .into_iter()
            .map(|(c, i)| (category(c), image(i)))
            .collect();
        VocState {
            params: self.params,
            classes,
            seen,
        }
    }

    /// Each class's precision–recall curve (recall, precision per ranked detection), for
    /// the classes that have ground truth.
    pub fn curves(&self) -> BTreeMap<i64, Vec<(f64, f64)>> {
        self.classes
            .iter()
            .filter(|(_, cs)| cs.npos > 0)
            .map(|(&c, cs)| {
                let (rec, prec) = ranked(cs);
                (c, rec.into_iter().zip(prec).collect())
            })
            .collect()
    }
}

/// Recall and precision after each detection, highest score first (ties by image, index).
fn ranked(cs: &ClassState) -> (Vec<f64>, Vec<f64>) {
    let mut dets: Vec<&Scored> = cs.dets.iter().collect();
    dets.sort_by(|a, b| {
        b.score
            .partial_cmp(&a.score)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.image_id.cmp(&b.image_id))
            .then(a.index.cmp(&b.index))
    });
    let (mut tp, mut fp) = (0u64, 0u64);
    let mut rec = Vec::with_capacity(dets.len());
    let mut prec = Vec::with_capacity(dets.len());
    for d in &dets {
        if d.tp {
            tp += 1;
        } else {
            fp += 1;
        }
        rec.push(tp as f64 / cs.npos as f64);
        prec.push(tp as f64 / (tp + fp) as f64);
    }
    (rec, prec)
}

fn class_ap(category_id: i64, cs: &ClassState, interp: Interpolation) -> VocClass {
    let (rec, prec) = ranked(cs);
    let tp = cs.dets.iter().filter(|d| d.tp).count() as u64;
    let fp = cs.dets.len() as u64 - tp;
    // ExactSum is order independent: no need to follow the ranking.
    let mut ious = ExactSum::new();
    cs.dets
        .iter()
        .filter(|d| d.tp)
        .for_each(|d| ious.add(d.iou));
    let ap = (cs.npos > 0).then(|| match interp {
        Interpolation::ElevenPoint => eleven_point(&rec, &prec),
        Interpolation::AllPoint => all_point(&rec, &prec),
    });
    VocClass {
        category_id,
        ap,
        npos: cs.npos,
        tp,
        fp,
        avg_iou: (tp > 0).then(|| ious.value() / tp as f64),
    }
}

/// Mean over r in {0, 0.1, ..., 1} (numpy's `linspace(0, 1, 11)`) of the largest precision
/// at recall >= r, 0 where no recall reaches r.
pub fn eleven_point(rec: &[f64], prec: &[f64]) -> f64 {
    let mut s = ExactSum::new();
    for r in super::coco::linspace(0.0, 1.0, 11) {
        let p = rec
            .iter()
            .zip(prec)
            .filter(|(&x, _)| x >= r)
            .map(|(_, &p)| p)
            .fold(0.0, f64::max);
        s.add(p);
    }
    s.value() / 11.0
}

/// Area under the monotone precision envelope, recall padded with 0 and 1.
pub fn all_point(rec: &[f64], prec: &[f64]) -> f64 {
    let mrec: Vec<f64> = std::iter::once(0.0)
        .chain(rec.iter().copied())
        .chain(std::iter::once(1.0))
        .collect();
    let mut mpre: Vec<f64> = std::iter::once(0.0)
        .chain(prec.iter().copied())
        .chain(std::iter::once(0.0))
        .collect();
    for i in (1..mpre.len()).rev() {
        mpre[i - 1] = mpre[i - 1].max(mpre[i]);
    }
    let mut s = ExactSum::new();
    for i in 1..mrec.len() {
        if mrec[i] != mrec[i - 1] {
            s.add((mrec[i] - mrec[i - 1]) * mpre[i]);
        }
    }
    s.value()
}

impl Mergeable for VocState {
    fn merge(&mut self, other: Self) -> Result<()> {
        if self.classes.is_empty() && self.seen.is_empty() {
            *self = other;
            return Ok(());
        }
        if self.params != other.params {
            return Err(Error::Merge("different VOC parameters".to_string()));
        }
        if let Some(k) = other.seen.iter().find(|k| self.seen.contains(k)) {
            return Err(Error::Merge(format!(
                "image {} category {} evaluated twice",
                k.1, k.0
            )));
        }
        self.seen.extend(other.seen);
        for (c, cs) in other.classes {
            let mine = self.classes.entry(c).or_default();
            mine.npos += cs.npos;
            mine.dets.extend(cs.dets);
        }
        Ok(())
    }
}

/// Evaluates a whole dataset with VOC matching.
pub fn evaluate(
    gt: &super::dataset::CocoGt,
    dt: &[super::dataset::DtAnn],
    params: VocParams,
) -> Result<VocState> {
    let mut st = VocState::new(params)?;
    for &c in gt.categories.keys() {
        st.declare(c);
    }
    let mut groups: Vec<_> = super::dataset::group(gt, dt).into_iter().collect();
    groups.sort_by_key(|(k, _)| *k);
    for ((img, cat), (g, d)) in groups {
        st.add_image(img, cat, &g, d)?;
    }
    Ok(st)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolations_of_a_known_curve() {
        // Recall 0.5 at precision 1, then recall 1 at precision 2/3 (3 detections, 2 GT).
        let rec = [0.5, 0.5, 1.0];
        let prec = [1.0, 0.5, 2.0 / 3.0];
        assert!((all_point(&rec, &prec) - (0.5 + 0.5 * 2.0 / 3.0)).abs() < 1e-15);
        // r = 0..0.5 (6 points) at 1, r = 0.6..1 (5 points) at 2/3.
        let want = (6.0 + 5.0 * 2.0 / 3.0) / 11.0;
        assert!((eleven_point(&rec, &prec) - want).abs() < 1e-15);
    }
}
