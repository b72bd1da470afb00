//! The pinhole camera and its motion: intrinsics from the field of view, a pose from
//! position, heading and tilt, UAV drift, yaw and seeded jitter over time, and the exact
//! ground-to-image homography of every frame.

use crate::geometry::{self, invert, mul, normalize, Mat3, Rng, Vec3};
use crate::scenario::CameraSpec;

#[derive(Debug, Clone)]
pub struct CameraModel {
    pub spec: CameraSpec,
    pub width: u32,
    pub height: u32,
    pub f: f64,
    /// Phases and frequencies of the jitter, drawn from the seed.
    jitter: [(f64, f64); 6],
}

/// The camera at one instant.
#[derive(Debug, Clone)]
pub struct CameraPose {
    pub centre: Vec3,
    /// World-to-camera rotation (rows: camera x right, y down, z forward).
    pub r: Mat3,
    pub k: Mat3,
}

impl CameraModel {
    pub fn new(spec: &CameraSpec, width: u32, height: u32, seed: u64) -> Self {
        let f = (width as f64 / 2.0) / (spec.hfov_deg.to_radians() / 2.0).tan();
        let mut rng = Rng::new(seed, 0xCA3E);
        let mut jitter = [(0.0, 0.0); 6];
        for j in jitter.iter_mut() {
            *j = (rng.range(0.0, std::f64::consts::TAU), rng.range(0.05, 0.25));
        }
        CameraModel {
            spec: spec.clone(),
            width,
            height,
            f,
            jitter,
        }
    }

    fn wobble(&self, i: usize, t: f64) -> f64 {
        let (phase, freq) = self.jitter[i];
        (std::f64::consts::TAU * freq * t + phase).sin()
    }

    pub fn intrinsics(&self) -> Mat3 {
        [
            [self.f, 0.0, self.width as f64 / 2.0],
            [0.0, self.f, self.height as f64 / 2.0],
            [0.0, 0.0, 1.0],
        ]
    }

    /// Pose at `t` seconds: only UAVs drift, yaw and jitter; fixed cameras stay put.
    pub fn pose(&self, t: f64) -> CameraPose {
        let s = &self.spec;
        let moving = s.kind == "uav";
        let (mut c, mut yaw, mut tilt) = (s.position_m, s.yaw_deg, s.tilt_deg);
        if moving {
            for (i, ci) in c.iter_mut().enumerate() {
                *ci += s.drift_m_s[i] * t + s.wobble_m * self.wobble(i, t);
            }
            yaw += s.yaw_rate_deg_s * t + s.wobble_deg * self.wobble(3, t);
            tilt += s.wobble_deg * self.wobble(4, t);
        }
        CameraPose {
            centre: c,
            r: rotation(yaw.to_radians(), tilt.to_radians()),
            k: self.intrinsics(),
        }
    }
}

/// World-to-camera rotation for a camera whose optical axis points along heading `yaw`
/// (counter-clockwise from +x), tilted `tilt` from straight down toward that heading.
pub fn rotation(yaw: f64, tilt: f64) -> Mat3 {
    let (sy, cy) = yaw.sin_cos();
    let (st, ct) = tilt.sin_cos();
    let x = [sy, -cy, 0.0];
    let y = [-cy * ct, -sy * ct, -st];
    let z = [cy * st, sy * st, -ct];
    [x, y, z]
}

impl CameraPose {
    /// Camera-frame coordinates of a world point.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        geometry::apply(&self.r, geometry::sub(p, self.centre))
    }

    /// Pixel of a world point, or None when it is behind the camera.
    pub fn project(&self, p: Vec3) -> Option<(f64, f64)> {
        let c = self.to_camera(p);
        if c[2] <= 1e-6 {
            return None;
        }
        let u = self.k[0][0] * c[0] / c[2] + self.k[0][2];
        let v = self.k[1][1] * c[1] / c[2] + self.k[1][2];
        Some((u, v))
    }

    /// Homography mapping ground-plane metres (X, Y, 1) to pixels.
    pub fn ground_to_image(&self) -> Mat3 {
        let t = geometry::apply(&self.r, [-self.centre[0], -self.centre[1], -self.centre[2]]);
        let rt = [
            [self.r[0][0], self.r[0][1], t[0]],
            [self.r[1][0], self.r[1][1], t[1]],
            [self.r[2][0], self.r[2][1], t[2]],
        ];
        normalize(&mul(&self.k, &rt))
    }

    /// Homography mapping pixels to ground-plane metres, normalized to h33 = 1.
    pub fn image_to_ground(&self) -> Option<Mat3> {
        invert(&self.ground_to_image()).map(|m| normalize(&m))
    }

    /// Ground point seen at pixel (u, v), or None when that ray does not hit the ground.
    pub fn ray_to_ground(&self, u: f64, v: f64) -> Option<(f64, f64)> {
        let d_cam = [
            (u - self.k[0][2]) / self.k[0][0],
            (v - self.k[1][2]) / self.k[1][1],
            1.0,
        ];
        let d = geometry::apply(&geometry::transpose(&self.r), d_cam);
        if d[2] >= -1e-9 {
            return None;
        }
        let s = -self.centre[2] / d[2];
        Some((self.centre[0] + s * d[0], self.centre[1] + s * d[1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(tilt: f64) -> CameraSpec {
        CameraSpec {
            name: "c".into(),
            kind: "uav".into(),
            hfov_deg: 60.0,
            position_m: [1.0, -2.0, 25.0],
            yaw_deg: 30.0,
            tilt_deg: tilt,
            drift_m_s: [0.1, 0.0, 0.0],
            yaw_rate_deg_s: 1.0,
            wobble_m: 0.2,
            wobble_deg: 0.3,
        }
    }

    #[test]
    fn rotation_is_orthonormal() {
        let r = rotation(0.7, 0.4);
        let rrt = mul(&r, &geometry::transpose(&r));
        for (i, row) in rrt.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                assert!((v - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        assert!((geometry::det(&r) - 1.0).abs() < 1e-12, "right-handed");
    }

    #[test]
    fn homography_agrees_with_projection_and_back_projection() {
        let cam = CameraModel::new(&spec(35.0), 1280, 720, 3);
        let pose = cam.pose(4.2);
        let h = pose.ground_to_image();
        let hi = pose.image_to_ground().expect("invertible");
        for (x, y) in [(0.0, 0.0), (5.0, 7.5), (-3.0, 12.0)] {
            let (u, v) = pose.project([x, y, 0.0]).expect("in front");
            let (hu, hv) = geometry::map_point(&h, x, y);
            assert!((u - hu).abs() < 1e-9 && (v - hv).abs() < 1e-9);
            let (bx, by) = geometry::map_point(&hi, u, v);
            assert!((bx - x).abs() < 1e-9 && (by - y).abs() < 1e-9);
            let (rx, ry) = pose.ray_to_ground(u, v).expect("hits ground");
            assert!((rx - x).abs() < 1e-9 && (ry - y).abs() < 1e-9);
        }
    }

    #[test]
    fn a_camera_looking_at_the_horizon_misses_the_ground_at_the_top() {
        let cam = CameraModel::new(&spec(89.0), 1280, 720, 3);
        assert!(cam.pose(0.0).ray_to_ground(640.0, 0.0).is_none());
    }
}
