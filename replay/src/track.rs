//! The track stage: SORT-style association of detections over time. Each track carries a
//! constant-velocity Kalman filter per box coordinate (centre x, centre y, width, height);
//! detections are matched to the tracks' predicted boxes greedily by IoU (same class, best
//! overlap first, ties in a fixed order), so ids survive short occlusions while a track coasts
//! on its prediction. Stateful: frames go through in order.

use crate::detect::Detection;
use schemas::geometry::iou;

#[derive(Debug, Clone)]
pub struct TrackParams {
    /// Lowest IoU between a prediction and a detection to match them.
    pub iou_threshold: f64,
    /// Frames a track may go unmatched before it is dropped.
    pub max_misses: u32,
    /// Lowest score that starts a new track.
    pub birth_score: f64,
    /// Process and measurement noise of the filters (pixels).
    pub process_noise: f64,
    pub measurement_noise: f64,
}

impl Default for TrackParams {
    fn default() -> Self {
        TrackParams {
            iou_threshold: 0.3,
            max_misses: 10,
            birth_score: 0.5,
            process_noise: 2.0,
            measurement_noise: 2.0,
        }
    }
}

/// A constant-velocity Kalman filter of one coordinate: state (position, velocity).
#[derive(Debug, Clone, Copy)]
struct Cv1 {
    x: [f64; 2],
    p: [[f64; 2]; 2],
}

impl Cv1 {
    fn new(z: f64, r: f64) -> Self {
        Cv1 {
            x: [z, 0.0],
            p: [[r * r, 0.0], [0.0, 100.0 * r * r]],
        }
    }

    fn predict(&mut self, q: f64) {
        // x' = F x with F = [[1, 1], [0, 1]] (one frame); P' = F P F^T + Q.
        let [p00, p01] = self.p[0];
        let [p10, p11] = self.p[1];
        self.x = [self.x[0] + self.x[1], self.x[1]];
        self.p = [
            [p00 + p01 + p10 + p11 + q * q / 4.0, p01 + p11 + q * q / 2.0],
            [p10 + p11 + q * q / 2.0, p11 + q * q],
        ];
    }

    fn update(&mut self, z: f64, r: f64) {
        let s = self.p[0][0] + r * r;
        let k = [self.p[0][0] / s, self.p[1][0] / s];
        let y = z - self.x[0];
        self.x = [self.x[0] + k[0] * y, self.x[1] + k[1] * y];
        let [p00, p01] = self.p[0];
        self.p = [
            [(1.0 - k[0]) * p00, (1.0 - k[0]) * p01],
            [self.p[1][0] - k[1] * p00, self.p[1][1] - k[1] * p01],
        ];
    }
}

#[derive(Debug, Clone)]
struct Track {
    id: u32,
    class_id: usize,
    f: [Cv1; 4],
    misses: u32,
    score: f64,
}

impl Track {
    fn bbox(&self) -> [f64; 4] {
        let (cx, cy, w, h) = (
            self.f[0].x[0],
            self.f[1].x[0],
            self.f[2].x[0].max(1.0),
            self.f[3].x[0].max(1.0),
        );
        [cx - w / 2.0, cy - h / 2.0, w, h]
    }
}

fn measure(b: &[f64; 4]) -> [f64; 4] {
    [b[0] + b[2] / 2.0, b[1] + b[3] / 2.0, b[2], b[3]]
}

/// A tracked detection of this frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracked {
    pub track_id: u32,
    pub detection: Detection,
}

pub struct Tracker {
    params: TrackParams,
    tracks: Vec<Track>,
    next_id: u32,
}

impl Tracker {
    pub fn new(params: TrackParams) -> Self {
        Tracker {
            params,
            tracks: Vec::new(),
            next_id: 1,
        }
    }

    /// Associates this frame's detections; returns them with their track ids (a detection too
    /// weak to start a track and matched to none gets id 0).
    pub fn step(&mut self, dets: &[Detection]) -> Vec<Tracked> {
        let q = self.params.process_noise;
        for t in &mut self.tracks {
            t.f.iter_mut().for_each(|f| f.predict(q));
        }
        // Every (track, detection) pair of the same class above the threshold, best first.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (ti, t) in self.tracks.iter().enumerate() {
            let tb = t.bbox();
            for (di, d) in dets.iter().enumerate() {
                if d.class_id == t.class_id {
                    let v = iou(&tb, &d.bbox);
                    if v >= self.params.iou_threshold {
                        pairs.push((v, ti, di));
                    }
                }
            }
        }
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let (mut track_used, mut det_track) =
            (vec![false; self.tracks.len()], vec![None; dets.len()]);
        for (_, ti, di) in pairs {
            if !track_used[ti] && det_track[di].is_none() {
                track_used[ti] = true;
                det_track[di] = Some(ti);
            }
        }
        let r = self.params.measurement_noise;
        for (di, ti) in det_track.iter().enumerate() {
            if let Some(ti) = ti {
                let z = measure(&dets[di].bbox);
                let t = &mut self.tracks[*ti];
                for (f, v) in t.f.iter_mut().zip(z) {
                    f.update(v, r);
                }
                t.misses = 0;
                t.score = dets[di].score;
            }
        }
        for (ti, t) in self.tracks.iter_mut().enumerate() {
            if !track_used[ti] {
                t.misses += 1;
            }
        }
        let mut out = Vec::with_capacity(dets.len());
        for (di, d) in dets.iter().enumerate() {
            let id = match det_track[di] {
                Some(ti) => self.tracks[ti].id,
                None if d.score >= self.params.birth_score => {
                    let z = measure(&d.bbox);
                    let id = self.next_id;
                    self.next_id += 1;
                    self.tracks.push(Track {
                        id,
                        class_id: d.class_id,
                        f: z.map(|v| Cv1::new(v, r)),
                        misses: 0,
                        score: d.score,
                    });
                    id
                }
                None => 0,
            };
            out.push(Tracked {
                track_id: id,
                detection: d.clone(),
            });
        }
        let max = self.params.max_misses;
        self.tracks.retain(|t| t.misses <= max);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(x: f64, y: f64, class_id: usize) -> Detection {
        Detection {
            bbox: [x, y, 20.0, 40.0],
            class_id,
            score: 0.9,
        }
    }

    #[test]
    fn ids_survive_crossing_and_a_short_occlusion() {
        let mut t = Tracker::new(TrackParams::default());
        let mut ids_a = Vec::new();
        let mut ids_b = Vec::new();
        for f in 0..30 {
            let (xa, xb) = (10.0 + 6.0 * f as f64, 200.0 - 6.0 * f as f64);
            // Object a is hidden for frames 12-14; b is another class, crossing a's path.
            let mut dets = vec![det(xb, 100.0, 1)];
            if !(12..15).contains(&f) {
                dets.insert(0, det(xa, 100.0, 0));
            }
            for tr in t.step(&dets) {
                if tr.detection.class_id == 0 {
                    ids_a.push(tr.track_id);
                } else {
                    ids_b.push(tr.track_id);
                }
            }
        }
        assert!(
            ids_a.iter().all(|&i| i == ids_a[0]),
            "a keeps its id through the gap: {ids_a:?}"
        );
        assert!(ids_b.iter().all(|&i| i == ids_b[0]), "{ids_b:?}");
        assert_ne!(ids_a[0], ids_b[0]);
    }

    #[test]
    fn lost_tracks_end_and_new_objects_get_new_ids() {
        let mut t = Tracker::new(TrackParams {
            max_misses: 2,
            ..TrackParams::default()
        });
        let first = t.step(&[det(0.0, 0.0, 0)])[0].track_id;
        for _ in 0..4 {
            t.step(&[]);
        }
        let again = t.step(&[det(0.0, 0.0, 0)])[0].track_id;
        assert_ne!(
            first, again,
            "a track gone longer than max_misses is not revived"
        );
        let weak = t.step(&[Detection {
            bbox: [500.0, 500.0, 10.0, 10.0],
            class_id: 2,
            score: 0.1,
        }]);
        assert_eq!(weak[0].track_id, 0, "too weak to start a track");
    }
}
