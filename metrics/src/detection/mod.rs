//! Detection metrics: COCO AP/AR exactly as pycocotools computes them, PASCAL VOC
//! 11-point and all-point AP, and the average IoU of matched detections (seed eq. 2.2).

pub mod coco;
pub mod dataset;
pub mod voc;

use crate::error::{Error, Result};

/// One ground-truth box of one image and category.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GtBox {
    pub id: i64,
    /// `[x, y, w, h]`.
    pub bbox: [f64; 4],
    /// The annotation's own area (COCO: the segment's area), which decides the area range.
    pub area: f64,
    /// `iscrowd` (COCO) or `difficult` (VOC): may be matched, never counts.
    pub crowd: bool,
}

/// One detection of one image and category.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetBox {
    /// Position in the results file; ties in score keep this order.
    pub index: u32,
    pub bbox: [f64; 4],
    pub score: f64,
}

impl DetBox {
    /// COCO's area of a box result (`loadRes`: w * h, whatever the IoU convention).
    pub fn area(&self) -> f64 {
        self.bbox[2] * self.bbox[3]
    }
}

/// Checks that a box is four finite numbers with non-negative width and height.
pub fn check_bbox(b: &[f64; 4]) -> Result<()> {
    const NAMES: [&str; 4] = ["x", "y", "width", "height"];
    for (v, name) in b.iter().zip(NAMES) {
        if !v.is_finite() {
            return Err(Error::Invalid(format!("bbox {name} is not finite ({v})")));
        }
    }
    for i in 2..4 {
        if b[i] < 0.0 {
            return Err(Error::Invalid(format!(
                "bbox {} is negative ({})",
                NAMES[i], b[i]
            )));
        }
    }
    Ok(())
}

/// Detections sorted by score, highest first, ties in input order (a stable sort, as
/// pycocotools' `mergesort` and the VOC devkit's `sort` give).
pub fn sort_by_score(dets: &mut [DetBox]) {
    // partial_cmp, not total_cmp: -0.0 and 0.0 are the same score (scores are finite).
    dets.sort_by(|a, b| {
        b.score
            .partial_cmp(&a.score)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a.index.cmp(&b.index))
    });
}
