//! The predict stage: each tracked agent's future ground positions from its recent past, and
//! the predicted worker–machine distances with the minimum over the horizon and the time until
//! a worker enters a machine's hazard zone. Observation and prediction are sampled every
//! `step_s` (seed: 3.96 s observed, 5.28 s predicted, every 0.66 s: 6 and 8 points). The
//! built-in predictor is constant velocity: the mean velocity over the observation window,
//! carried forward. A track with less than the observation window behind it is reported as
//! "not enough history", frame by frame.

use crate::localize::Placed;
use crate::onnx_model::ModelError;
use crate::trajectory_model::{resample, TrajectoryModel};
use schemas::proto::{Point2, PredictedProximity, Trajectory, TrajectorySample};
use std::collections::{BTreeMap, VecDeque};

/// What a track without a full observation window is reported as.
pub const NOT_ENOUGH_HISTORY: &str = "not enough history";

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictParams {
    pub observe_s: f64,
    pub horizon_s: f64,
    pub step_s: f64,
}

impl Default for PredictParams {
    fn default() -> Self {
        PredictParams {
            observe_s: 3.96,
            horizon_s: 5.28,
            step_s: 0.66,
        }
    }
}

impl PredictParams {
    /// Observed points, including the current one (seed: 6).
    pub fn observed(&self) -> usize {
        (self.observe_s / self.step_s).round() as usize
    }

    /// Predicted points (seed: 8).
    pub fn predicted(&self) -> usize {
        (self.horizon_s / self.step_s).round() as usize
    }
}

/// A track's ground positions over time, newest last.
#[derive(Debug, Default)]
struct History {
    class_name: String,
    points: VecDeque<(u64, (f64, f64))>,
}

/// The stage's memory of every track's recent positions.
pub struct Predictor {
    pub params: PredictParams,
    tracks: BTreeMap<u32, History>,
    /// Seconds of history kept: the observation window of the method in use.
    window_s: f64,
}

impl Predictor {
    pub fn new(params: PredictParams) -> Self {
        Predictor {
            params,
            tracks: BTreeMap::new(),
            window_s: params.observe_s,
        }
    }

    /// Keeps enough history for a model observing `span_s` seconds as well.
    pub fn observing(mut self, span_s: f64) -> Self {
        self.window_s = self.window_s.max(span_s);
        self
    }

    /// Records the frame's positions and predicts every placed agent: by constant
    /// velocity, or by the trajectory model when there is one.
    pub fn step(
        &mut self,
        frame: u64,
        ts: u64,
        placed: &[Placed],
        model: Option<&mut TrajectoryModel>,
    ) -> Result<Vec<Trajectory>, ModelError> {
        self.record(ts, placed);
        match model {
            None => Ok(placed
                .iter()
                .map(|p| self.predict(ts, p.track_id))
                .collect()),
            Some(m) => self.predict_with(m, frame, ts, placed),
        }
    }

    fn record(&mut self, ts: u64, placed: &[Placed]) {
        let keep_ns = ((self.window_s + self.params.step_s) * 1e9) as u64;
        for p in placed {
            let h = self.tracks.entry(p.track_id).or_default();
            h.class_name = p.class_name.clone();
            h.points.push_back((ts, p.position));
            while h.points.front().is_some_and(|(t, _)| ts - t > keep_ns) {
                h.points.pop_front();
            }
        }
        // Tracks not seen for a whole window are gone.
        self.tracks
            .retain(|_, h| h.points.back().is_some_and(|(t, _)| ts - t <= keep_ns));
    }

    /// Every agent with the model's observation window behind it, predicted in one batch.
    fn predict_with(
        &self,
        m: &mut TrajectoryModel,
        frame: u64,
        ts: u64,
        placed: &[Placed],
    ) -> Result<Vec<Trajectory>, ModelError> {
        let c = m.contract;
        let observed: Vec<Option<Vec<(f64, f64)>>> = placed
            .iter()
            .map(|p| self.sampled(ts, p.track_id, c.step_s, c.observed))
            .collect();
        let ready: Vec<Vec<(f64, f64)>> = observed.iter().flatten().cloned().collect();
        let futures = m.predict(frame, ts, &ready)?;
        let (p, n) = (&self.params, self.params.predicted());
        let mut next = 0;
        Ok(placed
            .iter()
            .zip(&observed)
            .map(|(agent, obs)| {
                let mut t = self.blank(agent.track_id);
                let Some(obs) = obs else {
                    t.status = NOT_ENOUGH_HISTORY.into();
                    return t;
                };
                let a = next;
                next += 1;
                let origin = obs[obs.len() - 1];
                t.observed = obs.iter().map(|&(x, y)| Point2 { x, y }).collect();
                let k = futures.len().max(1) as f64;
                t.samples = futures
                    .iter()
                    .filter_map(|f| resample(origin, &f[a], c.step_s, p.step_s, n))
                    .map(|points| TrajectorySample {
                        points: points.into_iter().map(|(x, y)| Point2 { x, y }).collect(),
                        probability: 1.0 / k,
                    })
                    .collect();
                t.status = "ok".into();
                t
            })
            .collect())
    }

    fn blank(&self, track: u32) -> Trajectory {
        Trajectory {
            track_id: track,
            class_name: self
                .tracks
                .get(&track)
                .map(|h| h.class_name.clone())
                .unwrap_or_default(),
            step_s: self.params.step_s,
            ..Default::default()
        }
    }

    /// The observed samples at `ts - k * step` (nearest recorded position within half a
    /// step), oldest first, or None when the window is not covered.
    fn observed(&self, ts: u64, track: u32) -> Option<Vec<(f64, f64)>> {
        self.sampled(ts, track, self.params.step_s, self.params.observed())
    }

    /// `n` positions `step_s` apart ending at `ts`, oldest first.
    fn sampled(&self, ts: u64, track: u32, step_s: f64, n: usize) -> Option<Vec<(f64, f64)>> {
        let h = self.tracks.get(&track)?;
        let step_ns = step_s * 1e9;
        (0..n)
            .rev()
            .map(|k| {
                let want = ts as f64 - k as f64 * step_ns;
                h.points
                    .iter()
                    .map(|(t, p)| ((*t as f64 - want).abs(), *p))
                    .filter(|(d, _)| *d <= step_ns / 2.0)
                    .min_by(|a, b| a.0.total_cmp(&b.0))
                    .map(|(_, p)| p)
            })
            .collect()
    }

    fn predict(&self, ts: u64, track: u32) -> Trajectory {
        let p = &self.params;
        let mut t = self.blank(track);
        let Some(obs) = self.observed(ts, track).filter(|o| o.len() >= 2) else {
            t.status = NOT_ENOUGH_HISTORY.into();
            return t;
        };
        let (first, last) = (obs[0], obs[obs.len() - 1]);
        let span = (obs.len() - 1) as f64 * p.step_s;
        let v = ((last.0 - first.0) / span, (last.1 - first.1) / span);
        t.observed = obs.iter().map(|&(x, y)| Point2 { x, y }).collect();
        t.samples = vec![TrajectorySample {
            points: (1..=p.predicted())
                .map(|j| {
                    let dt = j as f64 * p.step_s;
                    Point2 {
                        x: last.0 + v.0 * dt,
                        y: last.1 + v.1 * dt,
                    }
                })
                .collect(),
            probability: 1.0,
        }];
        t.status = "ok".into();
        t
    }
}

/// Predicted worker–machine distances: per predicted step, the smallest over the worker's
/// and the machine's samples (a machine without a prediction stays where it is), their
/// minimum, and the seconds until the worker is first inside the zone (-1: never within the
/// horizon; 0: inside now).
pub fn proximities(
    placed: &[Placed],
    trajectories: &[Trajectory],
    buffer_m: f64,
    step_s: f64,
) -> Vec<PredictedProximity> {
    let by_id: BTreeMap<u32, &Trajectory> = trajectories.iter().map(|t| (t.track_id, t)).collect();
    let n = trajectories
        .iter()
        .flat_map(|t| t.samples.first())
        .map(|s| s.points.len())
        .max()
        .unwrap_or(0);
    // Each agent's expected future, once: the mean of its samples step by step; a machine
    // without a prediction stays where it is; a worker without one has none.
    let futures: BTreeMap<u32, Vec<(f64, f64)>> = placed
        .iter()
        .filter_map(|p| match by_id.get(&p.track_id) {
            Some(t) if !t.samples.is_empty() => Some((p.track_id, mean_future(&t.samples))),
            _ if p.kind != "worker" => Some((p.track_id, vec![p.position; n])),
            _ => None,
        })
        .collect();
    let mut out = Vec::new();
    for w in placed.iter().filter(|o| o.kind == "worker") {
        let Some(wf) = futures.get(&w.track_id) else {
            continue;
        };
        for m in placed
            .iter()
            .filter(|o| o.kind == "machine" || o.kind == "robot")
        {
            let Some(mf) = futures.get(&m.track_id) else {
                continue;
            };
            let zone = m.action_radius_m + buffer_m;
            let distances: Vec<f64> = (0..n)
                .map(|k| match (wf.get(k), mf.get(k)) {
                    (Some(a), Some(b)) => dist(*a, *b),
                    _ => f64::INFINITY,
                })
                .collect();
            let now = dist(w.position, m.position);
            let entry = if now <= zone {
                Some(0.0)
            } else {
                distances
                    .iter()
                    .position(|d| *d <= zone)
                    .map(|k| (k + 1) as f64 * step_s)
            };
            out.push(PredictedProximity {
                worker_track_id: w.track_id,
                machine_track_id: m.track_id,
                min_distance_m: distances.iter().copied().fold(f64::INFINITY, f64::min),
                distances_m: distances,
                time_to_entry_s: entry.unwrap_or(-1.0),
            });
        }
    }
    out.sort_by_key(|p| (p.worker_track_id, p.machine_track_id));
    out
}

/// The samples' mean position at each step (every sample has the same steps).
fn mean_future(samples: &[TrajectorySample]) -> Vec<(f64, f64)> {
    let n = samples.iter().map(|s| s.points.len()).min().unwrap_or(0);
    let k = samples.len() as f64;
    (0..n)
        .map(|i| {
            let (x, y) = samples.iter().fold((0.0, 0.0), |(x, y), s| {
                (x + s.points[i].x, y + s.points[i].y)
            });
            (x / k, y / k)
        })
        .collect()
}

fn dist(a: (f64, f64), b: (f64, f64)) -> f64 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn placed(id: u32, kind: &str, x: f64) -> Placed {
        Placed {
            track_id: id,
            class_name: kind.into(),
            kind: kind.into(),
            action_radius_m: if kind == "worker" { 2.0 } else { 5.8 },
            position: (x, 0.0),
        }
    }

    #[test]
    fn constant_velocity_after_a_full_window_and_the_time_to_entry() {
        let mut p = Predictor::new(PredictParams::default());
        // 10 frames a second; the worker walks towards a static loader at 1.5 m/s.
        let mut last = Vec::new();
        for f in 0..=40u64 {
            let ts = f * 100_000_000;
            let x = -30.0 + 0.15 * f as f64;
            last = p
                .step(
                    f,
                    ts,
                    &[placed(1, "worker", x), placed(2, "machine", 0.0)],
                    None,
                )
                .expect("constant velocity");
            // Six points 0.66 s apart span 3.3 s; each may be half a step off its time.
            let expect_ok = f >= 30;
            assert_eq!(last[0].status == "ok", expect_ok, "frame {f}");
        }
        let w = &last[0];
        assert_eq!(w.status, "ok");
        assert_eq!((w.observed.len(), w.samples[0].points.len()), (6, 8));
        // At 4.0 s the worker is at -24 m; 5.28 s later at -16.08 m.
        let end = w.samples[0].points[7].x;
        assert!((end - (-24.0 + 1.5 * 5.28)).abs() < 1e-9, "{end}");
        let pp = proximities(
            &[placed(1, "worker", -24.0), placed(2, "machine", 0.0)],
            &last,
            1.0,
            0.66,
        );
        // Zone 6.8 m: never reached within 5.28 s (16.08 m away at the end).
        assert_eq!(pp[0].time_to_entry_s, -1.0);
        assert!((pp[0].min_distance_m - 16.08).abs() < 1e-9);
        let near = proximities(
            &[placed(1, "worker", -10.0), placed(2, "machine", 0.0)],
            &[Trajectory {
                track_id: 1,
                samples: w
                    .samples
                    .iter()
                    .map(|s| TrajectorySample {
                        points: s
                            .points
                            .iter()
                            .map(|q| Point2 {
                                x: q.x + 14.0,
                                y: q.y,
                            })
                            .collect(),
                        probability: 1.0,
                    })
                    .collect(),
                ..w.clone()
            }],
            1.0,
            0.66,
        );
        // From -10 m at 0.99 m a step the 6.8 m zone is entered at the 4th step (6.04 m).
        assert_eq!(near[0].time_to_entry_s, 4.0 * 0.66);
    }

    #[test]
    fn a_worker_without_history_has_no_predicted_proximity() {
        let mut p = Predictor::new(PredictParams::default());
        let placed = [placed(1, "worker", 0.0), placed(2, "machine", 10.0)];
        let t = p.step(0, 0, &placed, None).expect("constant velocity");
        assert!(t.iter().all(|t| t.status == NOT_ENOUGH_HISTORY));
        assert!(proximities(&placed, &t, 1.0, 0.66).is_empty());
    }
}
