//! 2D keypoints: PCK at a fraction of the torso and the mean pixel error, per keypoint and
//! over all of them. A predicted keypoint is correct when its distance to the true one is
//! at most `alpha` times the person's torso length, the distance between the true shoulder
//! midpoint and the true hip midpoint (PCK "of the torso"; alpha 0.1 by default).
//!
//! People are counted too: those scored, and those with a true pose but no predicted
//! keypoints (`missed`), so a detector that finds few people cannot look good on PCK alone.

use crate::error::{Error, Result};
use crate::state::Mergeable;
use crate::sum::Mean;

/// A 2D point in pixels; `None` where a side has no finite value.
pub type Point = Option<[f64; 2]>;

/// The running state of one keypoint.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct PerKeypoint {
    correct: u64,
    error_px: Mean,
}

/// PCK and pixel-error state over any number of people, frames and sessions.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct KeypointState {
    alpha: f64,
    names: Vec<String>,
    per_keypoint: Vec<PerKeypoint>,
    people: u64,
    missed: u64,
}

/// The summary of a [`KeypointState`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct KeypointSummary {
    pub alpha: f64,
    /// Share of correct keypoints over every scored keypoint (None when none was scored).
    pub pck: Option<f64>,
    pub pixel_error_px: Option<f64>,
    /// (keypoint name, PCK, mean pixel error, keypoints scored).
    pub per_keypoint: Vec<(String, Option<f64>, Option<f64>, u64)>,
    pub people: u64,
    pub missed: u64,
}

impl KeypointState {
    /// An empty state for keypoints `names` (in order), correct within `alpha` torsos.
    pub fn new(alpha: f64, names: &[&str]) -> Result<Self> {
        if !(alpha.is_finite() && alpha > 0.0) {
            return Err(Error::Invalid(format!("PCK alpha {alpha} is not positive")));
        }
        Ok(KeypointState {
            alpha,
            names: names.iter().map(|n| n.to_string()).collect(),
            per_keypoint: vec![PerKeypoint::default(); names.len()],
            people: 0,
            missed: 0,
        })
    }

    /// Scores one person: `pred[k]` against `truth[k]` for every keypoint both have, with
    /// the person's torso length in pixels.
    pub fn add_person(&mut self, pred: &[Point], truth: &[Point], torso_px: f64) -> Result<()> {
        if pred.len() != self.names.len() || truth.len() != self.names.len() {
            return Err(Error::Invalid(format!(
                "{} predicted and {} true keypoints for {} names",
                pred.len(),
                truth.len(),
                self.names.len()
            )));
        }
        if !(torso_px.is_finite() && torso_px > 0.0) {
            return Err(Error::Invalid(format!("torso length {torso_px} px")));
        }
        for (k, (p, t)) in pred.iter().zip(truth).enumerate() {
            let (Some(p), Some(t)) = (p, t) else { continue };
            let d = ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2)).sqrt();
            let slot = &mut self.per_keypoint[k];
            slot.error_px.add(d);
            slot.correct += u64::from(d <= self.alpha * torso_px);
        }
        self.people += 1;
        Ok(())
    }

    /// Counts a person with a true pose and no predicted keypoints.
    pub fn add_missed(&mut self) {
        self.missed += 1;
    }

    pub fn summarize(&self) -> KeypointSummary {
        let mut all = Mean::default();
        let mut correct = 0;
        let per_keypoint = self
            .names
            .iter()
            .zip(&self.per_keypoint)
            .map(|(n, k)| {
                all.merge(&k.error_px);
                correct += k.correct;
                let n_scored = k.error_px.count;
                let pck = (n_scored > 0).then(|| k.correct as f64 / n_scored as f64);
                (n.clone(), pck, k.error_px.value(), n_scored)
            })
            .collect();
        KeypointSummary {
            alpha: self.alpha,
            pck: (all.count > 0).then(|| correct as f64 / all.count as f64),
            pixel_error_px: all.value(),
            per_keypoint,
            people: self.people,
            missed: self.missed,
        }
    }
}

impl Mergeable for KeypointState {
    fn merge(&mut self, other: Self) -> Result<()> {
        if self.alpha != other.alpha || self.names != other.names {
            return Err(Error::Merge(format!(
                "keypoint states of different keypoints or alpha ({:?} at {} vs {:?} at {})",
                self.names, self.alpha, other.names, other.alpha
            )));
        }
        for (a, b) in self.per_keypoint.iter_mut().zip(&other.per_keypoint) {
            a.correct += b.correct;
            a.error_px.merge(&b.error_px);
        }
        self.people += other.people;
        self.missed += other.missed;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pck_counts_keypoints_within_alpha_torsos() {
        let mut s = KeypointState::new(0.1, &["a", "b"]).unwrap();
        // Torso 100 px: 10 px is correct, 10.5 px is not; a missing truth is not scored.
        s.add_person(
            &[Some([10.0, 0.0]), Some([0.0, 10.5])],
            &[Some([0.0; 2]); 2],
            100.0,
        )
        .unwrap();
        s.add_person(
            &[Some([3.0, 4.0]), Some([0.0, 0.0])],
            &[Some([0.0; 2]), None],
            100.0,
        )
        .unwrap();
        s.add_missed();
        let m = s.summarize();
        assert_eq!(m.pck, Some(2.0 / 3.0));
        assert_eq!(m.pixel_error_px, Some((10.0 + 10.5 + 5.0) / 3.0));
        assert_eq!(m.per_keypoint[0], ("a".into(), Some(1.0), Some(7.5), 2));
        assert_eq!(m.per_keypoint[1], ("b".into(), Some(0.0), Some(10.5), 1));
        assert_eq!((m.people, m.missed), (2, 1));
    }

    #[test]
    fn states_merge_to_the_single_pass_and_refuse_other_keypoints() {
        let person = |s: &mut KeypointState, d: f64| {
            s.add_person(&[Some([d, 0.0])], &[Some([0.0, 0.0])], 50.0)
                .unwrap()
        };
        let (mut one, mut a, mut b) = (
            KeypointState::new(0.1, &["a"]).unwrap(),
            KeypointState::new(0.1, &["a"]).unwrap(),
            KeypointState::new(0.1, &["a"]).unwrap(),
        );
        for d in [0.1, 7.0, 2.5] {
            person(&mut one, d);
        }
        person(&mut a, 0.1);
        person(&mut b, 7.0);
        person(&mut b, 2.5);
        a.merge(b).unwrap();
        assert_eq!(a.summarize(), one.summarize());
        let other = KeypointState::new(0.2, &["a"]).unwrap();
        assert!(a.merge(other).is_err());
        assert!(KeypointState::new(0.0, &["a"]).is_err());
        assert!(one.add_person(&[None], &[None], f64::NAN).is_err());
    }
}
