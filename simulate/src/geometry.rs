//! Small fixed-size linear algebra for cameras and homographies, in f64.

pub type Vec3 = [f64; 3];
/// Row-major 3x3.
pub type Mat3 = [[f64; 3]; 3];

pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

pub fn apply(m: &Mat3, v: Vec3) -> Vec3 {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

pub fn transpose(m: &Mat3) -> Mat3 {
    let mut t = [[0.0; 3]; 3];
    for (i, row) in m.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            t[j][i] = *v;
        }
    }
    t
}

pub fn det(m: &Mat3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Inverse, or None for a singular matrix.
pub fn invert(m: &Mat3) -> Option<Mat3> {
    let d = det(m);
    if d.abs() < 1e-15 {
        return None;
    }
    let c =
        |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let adj = [
        [c(1, 2, 1, 2), -c(0, 2, 1, 2), c(0, 1, 1, 2)],
        [-c(1, 2, 0, 2), c(0, 2, 0, 2), -c(0, 1, 0, 2)],
        [c(1, 2, 0, 1), -c(0, 2, 0, 1), c(0, 1, 0, 1)],
    ];
    let mut inv = adj;
    for row in inv.iter_mut() {
        for v in row.iter_mut() {
            *v /= d;
        }
    }
    Some(inv)
}

/// Scales a homography so its bottom-right entry is 1.
pub fn normalize(m: &Mat3) -> Mat3 {
    let s = m[2][2];
    let mut n = *m;
    for row in n.iter_mut() {
        for v in row.iter_mut() {
            *v /= s;
        }
    }
    n
}

/// Applies a homography to a 2D point.
pub fn map_point(h: &Mat3, x: f64, y: f64) -> (f64, f64) {
    let p = apply(h, [x, y, 1.0]);
    (p[0] / p[2], p[1] / p[2])
}

pub fn flatten(m: &Mat3) -> Vec<f64> {
    m.iter().flat_map(|r| r.iter().copied()).collect()
}

pub fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

pub fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// A small deterministic generator (SplitMix64): the simulator's only source of randomness,
/// so the same seed gives the same scene on every machine.
#[derive(Debug, Clone)]
pub struct Rng(schemas::rng::SplitMix64);

impl Rng {
    /// Stream `stream` of seed `seed` (one stream per purpose, so adding a draw to one
    /// does not move the others).
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut r = Rng(schemas::rng::SplitMix64(
            seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        ));
        r.next_u64();
        r
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0.uniform()
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_times_matrix_is_identity() {
        let m = [[2.0, 0.3, -1.0], [0.1, 1.5, 4.0], [0.01, -0.02, 1.0]];
        let i = mul(&m, &invert(&m).expect("invertible"));
        for (r, row) in i.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - if r == c { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!(invert(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]).is_none());
    }

    #[test]
    fn rng_is_deterministic_and_streams_differ() {
        let a: Vec<u64> = (0..3).map(|_| Rng::new(7, 1).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::new(7, 1).next_u64(), Rng::new(7, 2).next_u64());
    }
}
