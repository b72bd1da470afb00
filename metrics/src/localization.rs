//! Localization: the average localization error (ALE, seed eq. 2.3), the mean over frames
//! of the scale coefficient SF times the pixel distance between the true and the estimated
//! object centre, in metres; and, apart from it, the ground-frame position error, where the
//! run's positions are in the truth's ground frame (docs/reports.md).

use crate::error::{finite, Error, Result};
use crate::state::Mergeable;
use crate::sum::Mean;
use std::collections::BTreeMap;

/// Mergeable ALE state, by object class.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AleState {
    classes: BTreeMap<String, Mean>,
}

impl AleState {
    /// Adds one object in one frame. Positions are in pixels (or any unit) and `scale`
    /// (the seed's SF) converts that unit to metres; pass 1.0 for positions in metres.
    pub fn add(&mut self, class: &str, gt: [f64; 2], est: [f64; 2], scale: f64) -> Result<()> {
        for v in gt.iter().chain(&est) {
            finite(*v, "position")?;
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::Invalid(format!("scale {scale} is not positive")));
        }
        let d = scale * ((gt[0] - est[0]).powi(2) + (gt[1] - est[1]).powi(2)).sqrt();
        self.classes.entry(class.to_string()).or_default().add(d);
        Ok(())
    }

    /// ALE of one class, in metres.
    pub fn class(&self, class: &str) -> Option<f64> {
        self.classes.get(class).and_then(Mean::value)
    }

    /// ALE over every object of every class.
    pub fn overall(&self) -> Option<f64> {
        let mut all = Mean::default();
        self.classes.values().for_each(|m| all.merge(m));
        all.value()
    }

    pub fn classes(&self) -> impl Iterator<Item = (&str, Option<f64>)> {
        self.classes.iter().map(|(c, m)| (c.as_str(), m.value()))
    }
}

impl Mergeable for AleState {
    fn merge(&mut self, other: Self) -> Result<()> {
        for (c, m) in other.classes {
            self.classes.entry(c).or_default().merge(&m);
        }
        Ok(())
    }
}

/// Everything localization scores, mergeable: ALE (eq. 2.3) by class, the ground-frame
/// position error by class (the same distance with positions in metres, so SF = 1), and the
/// matched objects ALE could not scale (no homography at the true ground point).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LocalizationState {
    pub ale: AleState,
    pub position: AleState,
    pub unscaled: u64,
}

impl Mergeable for LocalizationState {
    fn merge(&mut self, other: Self) -> Result<()> {
        self.ale.merge(other.ale)?;
        self.position.merge(other.position)?;
        self.unscaled += other.unscaled;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ale_is_the_scaled_mean_distance() {
        let mut s = AleState::default();
        s.add("worker", [0.0, 0.0], [3.0, 4.0], 0.1).unwrap(); // 5 px = 0.5 m
        s.add("worker", [1.0, 1.0], [1.0, 1.0], 0.1).unwrap(); // 0
        s.add("excavator", [0.0, 0.0], [0.0, 2.0], 1.0).unwrap(); // 2 m
        assert_eq!(s.class("worker"), Some(0.25));
        assert_eq!(s.class("excavator"), Some(2.0));
        assert_eq!(s.overall(), Some(2.5 / 3.0));
        assert!(s.add("worker", [f64::NAN, 0.0], [0.0, 0.0], 1.0).is_err());
    }

    #[test]
    fn localization_states_merge_family_by_family() {
        let mut a = LocalizationState::default();
        a.ale.add("worker", [0.0, 0.0], [3.0, 4.0], 0.1).unwrap();
        a.unscaled = 2;
        let mut b = LocalizationState::default();
        b.ale.add("worker", [0.0, 0.0], [0.0, 0.0], 0.1).unwrap();
        b.position
            .add("worker", [1.0, 0.0], [1.0, 2.0], 1.0)
            .unwrap();
        b.unscaled = 1;
        a.merge(b).unwrap();
        assert_eq!(a.ale.class("worker"), Some(0.25));
        assert_eq!(a.position.overall(), Some(2.0));
        assert_eq!(a.unscaled, 3);
    }
}
