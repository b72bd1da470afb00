//! Similarity (Procrustes) alignment of a predicted pose onto the ground truth: the
//! rotation, uniform scale and translation minimising the squared joint error, as
//! VideoPose3D's `p_mpjpe` computes with an SVD (reflections excluded).
//!
//! We solve the same problem with Horn's quaternion method: the best proper rotation is
//! the eigenvector of the largest eigenvalue of a symmetric 4×4 matrix, and that
//! eigenvalue is the sum of the (sign-corrected) singular values VideoPose3D's scale uses.
//! The 4×4 eigenproblem is solved by cyclic Jacobi rotations, to machine precision.

type V3 = [f64; 3];

fn mean(p: &[V3]) -> V3 {
    let n = p.len() as f64;
    let mut m = [0.0; 3];
    for q in p {
        (0..3).for_each(|i| m[i] += q[i]);
    }
    m.map(|v| v / n)
}

fn centred(p: &[V3], m: V3) -> Vec<V3> {
    p.iter()
        .map(|q| [q[0] - m[0], q[1] - m[1], q[2] - m[2]])
        .collect()
}

fn frob(p: &[V3]) -> f64 {
    p.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 4×4 matrix.
fn jacobi4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0; 4]; 4];
    (0..4).for_each(|i| v[i][i] = 1.0);
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off == 0.0 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

/// Rotation matrix of a unit quaternion (w, x, y, z).
fn rotation(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [
            w * w + x * x - y * y - z * z,
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            w * w - x * x + y * y - z * z,
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            w * w - x * x - y * y + z * z,
        ],
    ]
}

/// `pred` aligned onto `target` by the best similarity transform.
pub fn align(target: &[V3], pred: &[V3]) -> Vec<V3> {
    let (mx, my) = (mean(target), mean(pred));
    let (x0, y0) = (centred(target, mx), centred(pred, my));
    let (nx, ny) = (frob(&x0), frob(&y0));
    if nx == 0.0 || ny == 0.0 {
        // Degenerate (all joints at one point): only the translation is defined.
        return pred.iter().map(|_| mx).collect();
    }
    // S[a][b] = Σ y_a x_b over the normalised, centred poses (Horn's M, source = pred).
    let mut s = [[0.0; 3]; 3];
    for (x, y) in x0.iter().zip(&y0) {
        for a in 0..3 {
            for b in 0..3 {
                s[a][b] += (y[a] / ny) * (x[b] / nx);
            }
        }
    }
    let n = [
        [
            s[0][0] + s[1][1] + s[2][2],
            s[1][2] - s[2][1],
            s[2][0] - s[0][2],
            s[0][1] - s[1][0],
        ],
        [
            s[1][2] - s[2][1],
            s[0][0] - s[1][1] - s[2][2],
            s[0][1] + s[1][0],
            s[2][0] + s[0][2],
        ],
        [
            s[2][0] - s[0][2],
            s[0][1] + s[1][0],
            -s[0][0] + s[1][1] - s[2][2],
            s[1][2] + s[2][1],
        ],
        [
            s[0][1] - s[1][0],
            s[2][0] + s[0][2],
            s[1][2] + s[2][1],
            -s[0][0] - s[1][1] + s[2][2],
        ],
    ];
    let (vals, vecs) = jacobi4(n);
    let best = (0..4).fold(0, |b, i| if vals[i] > vals[b] { i } else { b });
    let q = [vecs[0][best], vecs[1][best], vecs[2][best], vecs[3][best]];
    let r = rotation(q);
    // The largest eigenvalue is the trace term: the optimal scale is λ · |X| / |Y|.
    let scale = vals[best] * nx / ny;
    pred.iter()
        .map(|p| {
            let d = [p[0] - my[0], p[1] - my[1], p[2] - my[2]];
            let mut o = [0.0; 3];
            for i in 0..3 {
                o[i] = mx[i] + scale * (r[i][0] * d[0] + r[i][1] * d[1] + r[i][2] * d[2]);
            }
            o
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_similarity_transform() {
        let target: Vec<V3> = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.2, -0.3],
            [0.4, 1.5, 0.1],
            [-0.7, 0.3, 0.9],
            [0.2, -0.8, 0.5],
        ];
        // pred = 2.5 * Rz(30°) * target + (1, -2, 3): alignment must undo it exactly.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let pred: Vec<V3> = target
            .iter()
            .map(|p| {
                [
                    2.5 * (c * p[0] - s * p[1]) + 1.0,
                    2.5 * (s * p[0] + c * p[1]) - 2.0,
                    2.5 * p[2] + 3.0,
                ]
            })
            .collect();
        let al = align(&target, &pred);
        for (a, t) in al.iter().zip(&target) {
            for i in 0..3 {
                assert!((a[i] - t[i]).abs() < 1e-12, "{a:?} vs {t:?}");
            }
        }
    }
}
