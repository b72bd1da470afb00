//! Scoring a run's predicted trajectories against the truth's future: per prediction step,
//! ADE and FDE of the agents' positions and APE and FPE of the predicted worker–machine
//! distances (seed eqs. 3.1, 3.2, Fig. 3.7). A run from the reference object measures ground
//! positions in that object's own frame, so positions are first put in the site's frame by
//! the rigid motion (rotation, translation, possibly a reflection) that best fits every
//! matched object's run position to its true one; distances need no such alignment.

use crate::join::truth_ids;
use annotate::{Annotations, FrameAnnotations};
use metrics::geometry::{fit_rigid_2d, Rigid2};
use metrics::report::TrajectoryStep;
use metrics::trajectory::{AgentTrack, TrajState};
use metrics::{Mergeable, Result};
use std::collections::BTreeMap;

/// A ground-truth track: (time ns, position) in time order.
type Track = Vec<(u64, [f64; 2])>;

/// Mergeable prediction state of one run (or several, merged): every predicted agent with
/// its true future, and every predicted pair's distance errors per step.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PredictionState {
    pub agents: TrajState,
    /// Per predicted pair, the absolute distance error at each step it reached.
    pub pair_errors: Vec<Vec<f64>>,
    /// The prediction step of the last agent scored, seconds (the steps' horizon unit).
    pub step_s: f64,
}

impl PredictionState {
    /// Folds `other` in after `self`: its pairs follow, and its step wins when it scored one.
    pub fn append(&mut self, other: PredictionState) -> Result<()> {
        self.agents.merge(other.agents)?;
        self.pair_errors.extend(other.pair_errors);
        if other.step_s != 0.0 {
            self.step_s = other.step_s;
        }
        Ok(())
    }

    /// The errors per step of the horizon (empty when no prediction met a true future).
    pub fn steps(&self) -> Vec<TrajectoryStep> {
        let Some(summary) = self.agents.summarize() else {
            return Vec::new();
        };
        let step_s = self.step_s;
        summary
            .per_step
            .iter()
            .enumerate()
            .map(|(j, fde)| {
                let ade = summary.per_step[..=j].iter().sum::<f64>() / (j + 1) as f64;
                let reach: Vec<&Vec<f64>> =
                    self.pair_errors.iter().filter(|e| e.len() > j).collect();
                let n = reach.len();
                let mean = |f: &dyn Fn(&Vec<f64>) -> f64| {
                    (n > 0).then(|| reach.iter().map(|e| f(e)).sum::<f64>() / n as f64)
                };
                TrajectoryStep {
                    horizon_s: (j + 1) as f64 * step_s,
                    ade_m: ade,
                    fde_m: *fde,
                    ape_m: mean(&|e| e[..=j].iter().sum::<f64>() / (j + 1) as f64),
                    fpe_m: mean(&|e| e[j]),
                    agents: summary.agents as u64,
                    pairs: n as u64,
                }
            })
            .collect()
    }
}

fn truth_tracks(gt: &Annotations) -> BTreeMap<(String, u32), Track> {
    let mut t: BTreeMap<(String, u32), Track> = BTreeMap::new();
    for ((cam, ts), f) in &gt.frames {
        for o in &f.objects {
            if let (Some(w), true) = (&o.world_position, o.has_world_position) {
                t.entry((cam.clone(), o.track_id))
                    .or_default()
                    .push((*ts, [w.x, w.y]));
            }
        }
    }
    t
}

/// The track's position at `ts`, linear between its two samples around it.
fn at(track: &Track, ts: u64) -> Option<[f64; 2]> {
    let i = track.partition_point(|(t, _)| *t < ts);
    let (t1, p1) = *track.get(i)?;
    if t1 == ts {
        return Some(p1);
    }
    let (t0, p0) = *track.get(i.checked_sub(1)?)?;
    let a = (ts - t0) as f64 / (t1 - t0) as f64;
    Some([p0[0] + a * (p1[0] - p0[0]), p0[1] + a * (p1[1] - p0[1])])
}

/// A run position and the true position of the same object.
type Correspondence = ([f64; 2], [f64; 2]);

/// Run track id -> truth track id, per frame both layers have (matched once, used twice).
type FrameIds = BTreeMap<(String, u64), BTreeMap<u32, u32>>;

fn frame_ids(run: &Annotations, gt: &Annotations) -> FrameIds {
    run.frames
        .iter()
        .filter_map(|(key, r)| Some((key.clone(), truth_ids(gt.frames.get(key)?, r))))
        .collect()
}

/// Per camera, the rigid motion from the run's ground frame to the truth's.
fn alignments(run: &Annotations, gt: &Annotations, all_ids: &FrameIds) -> BTreeMap<String, Rigid2> {
    let mut pairs: BTreeMap<String, Vec<Correspondence>> = BTreeMap::new();
    for (key, r) in &run.frames {
        let (Some(g), Some(ids)) = (gt.frames.get(key), all_ids.get(key)) else {
            continue;
        };
        let truth: BTreeMap<u32, [f64; 2]> = world(g);
        for (id, p) in world(r) {
            if let Some(q) = ids.get(&id).and_then(|t| truth.get(t)) {
                pairs.entry(key.0.clone()).or_default().push((p, *q));
            }
        }
    }
    pairs
        .into_iter()
        .filter_map(|(cam, p)| Some((cam, fit_rigid_2d(&p)?)))
        .collect()
}

fn world(f: &FrameAnnotations) -> BTreeMap<u32, [f64; 2]> {
    f.objects
        .iter()
        .filter(|o| o.has_world_position && o.track_id != 0)
        .filter_map(|o| {
            Some((
                o.track_id,
                [o.world_position.as_ref()?.x, o.world_position.as_ref()?.y],
            ))
        })
        .collect()
}

/// The prediction state of one run, or None when the run predicts nothing. `scope`
/// prefixes the agents' scene keys, so that agents of different sessions never meet.
pub fn score(run: &Annotations, gt: &Annotations, scope: &str) -> Result<Option<PredictionState>> {
    if run.frames.values().all(|f| f.trajectories.is_none()) {
        return Ok(None);
    }
    let tracks = truth_tracks(gt);
    let all_ids = frame_ids(run, gt);
    let align = alignments(run, gt, &all_ids);
    let mut state = PredictionState::default();
    for ((cam, ts), r) in &run.frames {
        let (Some(t), Some(ids), Some(al)) = (
            &r.trajectories,
            all_ids.get(&(cam.clone(), *ts)),
            align.get(cam),
        ) else {
            continue;
        };
        let future = |id: u32, k: usize, step: f64| {
            let track = tracks.get(&(cam.clone(), *ids.get(&id)?))?;
            at(track, ts + (k as f64 * step * 1e9).round() as u64)
        };
        for a in &t.agents {
            let (Some(first), Some(gt_id)) = (a.samples.first(), ids.get(&a.track_id)) else {
                continue;
            };
            state.step_s = a.step_s;
            let truth: Option<Vec<[f64; 2]>> = (1..=first.points.len())
                .map(|k| future(a.track_id, k, a.step_s))
                .collect();
            let Some(truth) = truth else { continue };
            // Every sample of a multi-sample predictor; the per-step errors average them.
            let samples = a
                .samples
                .iter()
                .map(|s| s.points.iter().map(|p| al.apply([p.x, p.y])).collect())
                .collect();
            state.agents.add_agent(
                (format!("{scope}{cam}@{ts}"), gt_id.to_string()),
                AgentTrack {
                    frames: (1..=truth.len() as i64).collect(),
                    gt: truth,
                    samples,
                },
            )?;
        }
        let step_s = state.step_s;
        for p in &t.proximities {
            let errors: Option<Vec<f64>> = p
                .distances_m
                .iter()
                .enumerate()
                .map(|(k, d)| {
                    let (w, m) = (
                        future(p.worker_track_id, k + 1, step_s)?,
                        future(p.machine_track_id, k + 1, step_s)?,
                    );
                    Some((((w[0] - m[0]).powi(2) + (w[1] - m[1]).powi(2)).sqrt() - d).abs())
                })
                .collect();
            if let Some(e) = errors.filter(|e| !e.is_empty() && e.iter().all(|v| v.is_finite())) {
                state.pair_errors.push(e);
            }
        }
    }
    Ok(Some(state))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truth_positions_interpolate_between_frames() {
        let t: Track = vec![(0, [0.0, 0.0]), (100, [1.0, 2.0])];
        assert_eq!(at(&t, 50), Some([0.5, 1.0]));
        assert_eq!(at(&t, 100), Some([1.0, 2.0]));
        assert_eq!(at(&t, 101), None, "beyond the track's end");
    }

    #[test]
    fn a_run_without_predictions_has_no_state() {
        let a = Annotations::default();
        assert_eq!(score(&a, &a, "").unwrap(), None);
    }
}
