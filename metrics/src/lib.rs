//! Accuracy metrics over run and annotation layers. The full metric families arrive with
//! the metrics issue; the box geometry every one of them shares starts here.

use schemas::proto::Box2D;

/// Intersection over union of two boxes with continuous (non-+1) areas; 0 for empty boxes.
pub fn iou(a: &Box2D, b: &Box2D) -> f64 {
    let ix = (a.x + a.width).min(b.x + b.width) - a.x.max(b.x);
    let iy = (a.y + a.height).min(b.y + b.height) - a.y.max(b.y);
    if ix <= 0.0 || iy <= 0.0 {
        return 0.0;
    }
    let inter = ix * iy;
    let union = a.width * a.height + b.width * b.height - inter;
    if union <= 0.0 {
        0.0
    } else {
        inter / union
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f64, y: f64, w: f64, h: f64) -> Box2D {
        Box2D {
            x,
            y,
            width: w,
            height: h,
        }
    }

    #[test]
    fn iou_of_known_boxes() {
        assert_eq!(iou(&b(0.0, 0.0, 10.0, 10.0), &b(0.0, 0.0, 10.0, 10.0)), 1.0);
        assert_eq!(
            iou(&b(0.0, 0.0, 10.0, 10.0), &b(20.0, 0.0, 10.0, 10.0)),
            0.0
        );
        // Half overlap: intersection 50, union 150.
        let v = iou(&b(0.0, 0.0, 10.0, 10.0), &b(5.0, 0.0, 10.0, 10.0));
        assert!((v - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(iou(&b(0.0, 0.0, 0.0, 10.0), &b(0.0, 0.0, 0.0, 10.0)), 0.0);
    }
}
