//! Exact anti-aliasing of convex polygons: the fraction of each pixel's square that the
//! polygon covers, computed by clipping. Pixel centres are at integer coordinates, so pixel
//! (x, y) is the square [x - 0.5, x + 0.5] x [y - 0.5, y + 0.5].
//!
//! Why not OpenCV: its fills (also on a supersampled mask) take in the pixels on a polygon's
//! boundary, which drew the reference footing an eighth of a pixel too large on two sides, a
//! bias that rectification then measured as its own (docs/decisions.md).

/// A convex polygon in pixel coordinates, either orientation.
pub struct Convex {
    pts: Vec<(f64, f64)>,
    /// Each edge as an inward half-plane a x + b y >= c, with a^2 + b^2 = 1.
    edges: Vec<(f64, f64, f64)>,
}

impl Convex {
    pub fn new(pts: &[(f64, f64)]) -> Option<Self> {
        // Vertices that (nearly) repeat their predecessor, as clipping one polygon by another
        // that shares its edges leaves them, would give edges of no length and so no normal.
        let mut pts: Vec<(f64, f64)> = pts.to_vec();
        pts.dedup_by(|q, p| (q.0 - p.0).abs() + (q.1 - p.1).abs() < 1e-9);
        while pts.len() > 1 && {
            let (p, q) = (pts[0], pts[pts.len() - 1]);
            (q.0 - p.0).abs() + (q.1 - p.1).abs() < 1e-9
        } {
            pts.pop();
        }
        let n = pts.len();
        let signed = signed_area(&pts);
        if n < 3 || !signed.is_finite() || signed.abs() < 1e-12 {
            return None;
        }
        if signed < 0.0 {
            pts.reverse();
        }
        let edges = (0..n)
            .map(|i| {
                let (p, q) = (pts[i], pts[(i + 1) % n]);
                // Counter-clockwise (in x right, y down: visually clockwise): the inside is
                // to the left of p -> q.
                let (a, b) = (-(q.1 - p.1), q.0 - p.0);
                let l = (a * a + b * b).sqrt();
                (a / l, b / l, (a * p.0 + b * p.1) / l)
            })
            .collect();
        Some(Convex { pts, edges })
    }

    /// The bounding box (x0, y0, x1, y1) of the polygon.
    pub fn bounds(&self) -> (f64, f64, f64, f64) {
        self.pts.iter().fold(
            (f64::MAX, f64::MAX, f64::MIN, f64::MIN),
            |(a, b, c, d), p| (a.min(p.0), b.min(p.1), c.max(p.0), d.max(p.1)),
        )
    }

    /// The part of this polygon inside `other`, if it has any area.
    pub fn intersection(&self, other: &Convex) -> Option<Convex> {
        let mut poly = self.pts.clone();
        for &(a, b, c) in &other.edges {
            poly = clip(&poly, a, b, c);
            if poly.len() < 3 {
                return None;
            }
        }
        Convex::new(&poly)
    }

    /// The fraction of pixel (x, y) inside the polygon.
    pub fn coverage(&self, x: i32, y: i32) -> f64 {
        let (cx, cy) = (f64::from(x), f64::from(y));
        let mut all_in = true;
        for &(a, b, c) in &self.edges {
            let d = a * cx + b * cy - c;
            // Half the square's extent along the edge's normal.
            let r = 0.5 * (a.abs() + b.abs());
            if d <= -r {
                return 0.0;
            }
            all_in &= d >= r;
        }
        if all_in {
            return 1.0;
        }
        let mut poly = vec![
            (cx - 0.5, cy - 0.5),
            (cx + 0.5, cy - 0.5),
            (cx + 0.5, cy + 0.5),
            (cx - 0.5, cy + 0.5),
        ];
        for &(a, b, c) in &self.edges {
            poly = clip(&poly, a, b, c);
            if poly.len() < 3 {
                return 0.0;
            }
        }
        signed_area(&poly).abs().clamp(0.0, 1.0)
    }
}

/// Sutherland-Hodgman: the part of `poly` where a x + b y >= c.
fn clip(poly: &[(f64, f64)], a: f64, b: f64, c: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(poly.len() + 1);
    let side = |p: (f64, f64)| a * p.0 + b * p.1 - c;
    for i in 0..poly.len() {
        let (p, q) = (poly[i], poly[(i + 1) % poly.len()]);
        let (sp, sq) = (side(p), side(q));
        if sp >= 0.0 {
            out.push(p);
        }
        if (sp >= 0.0) != (sq >= 0.0) {
            let t = sp / (sp - sq);
            out.push((p.0 + t * (q.0 - p.0), p.1 + t * (q.1 - p.1)));
        }
    }
    out
}

/// Shoelace: positive for counter-clockwise in (x right, y up) terms.
fn signed_area(poly: &[(f64, f64)]) -> f64 {
    let n = poly.len();
    0.5 * (0..n)
        .map(|i| {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            p.0 * q.1 - q.0 * p.1
        })
        .sum::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn total(c: &Convex) -> f64 {
        let (x0, y0, x1, y1) = c.bounds();
        let mut s = 0.0;
        for y in (y0.floor() as i32 - 1)..=(y1.ceil() as i32 + 1) {
            for x in (x0.floor() as i32 - 1)..=(x1.ceil() as i32 + 1) {
                s += c.coverage(x, y);
            }
        }
        s
    }

    #[test]
    fn coverage_sums_to_the_polygons_area() {
        let quads: [&[(f64, f64)]; 3] = [
            &[(30.0, 30.0), (90.0, 30.0), (90.0, 90.0), (30.0, 90.0)],
            &[(40.3, 30.7), (101.2, 33.1), (97.6, 71.4), (37.9, 66.8)],
            &[(15.75, 60.5), (60.0, 100.25), (95.5, 55.75), (50.25, 20.5)],
        ];
        for q in quads {
            let c = Convex::new(q).expect("convex");
            assert!((total(&c) - signed_area(q).abs()).abs() < 1e-9, "{q:?}");
        }
    }

    #[test]
    fn edge_pixels_are_covered_by_their_share() {
        // The square's left edge runs through the middle of column 30, its top edge a quarter
        // of the way into row 10.
        let c =
            Convex::new(&[(30.0, 9.75), (40.0, 9.75), (40.0, 20.0), (30.0, 20.0)]).expect("convex");
        assert!((c.coverage(30, 15) - 0.5).abs() < 1e-12);
        assert!((c.coverage(35, 10) - 0.75).abs() < 1e-12);
        assert!((c.coverage(30, 10) - 0.375).abs() < 1e-12);
        assert_eq!(c.coverage(35, 15), 1.0);
        assert_eq!(c.coverage(29, 15), 0.0);
        assert!(Convex::new(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]).is_none());
    }

    #[test]
    fn intersections_are_the_shared_part() {
        let a = Convex::new(&[(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]).expect("a");
        let b = Convex::new(&[(5.0, 2.5), (15.0, 2.5), (15.0, 20.0), (5.0, 20.0)]).expect("b");
        let i = a.intersection(&b).expect("overlap");
        assert!((signed_area(&i.pts).abs() - 37.5).abs() < 1e-9);
        let far = Convex::new(&[(20.0, 0.0), (30.0, 0.0), (30.0, 9.0)]).expect("far");
        assert!(a.intersection(&far).is_none());
        // A polygon clipped by itself (the `lab` footing is one of its board's squares) is
        // itself: clipping leaves near-repeated vertices, which once gave edges no normal and
        // the copy no coverage in some pixels.
        let mut seed = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..200 {
            let q: Vec<(f64, f64)> = [(20.0, 20.0), (60.0, 20.0), (60.0, 60.0), (20.0, 60.0)]
                .iter()
                .map(|&(x, y)| (x + 10.0 * next(), y + 10.0 * next()))
                .collect();
            let c = Convex::new(&q).expect("quad");
            let same = c.intersection(&c).expect("itself");
            for y in 15..75 {
                for x in 15..75 {
                    let (a, b) = (same.coverage(x, y), c.coverage(x, y));
                    assert!((a - b).abs() < 1e-9, "{q:?} at ({x}, {y}): {a} against {b}");
                }
            }
        }
    }
}
