//! Hazard verdicts against ground truth: the confusion of safe / cautious / hazardous, per
//! roadmap phase (the phase that decided the predicted verdict) and overall; the
//! missed-hazard rate, the false-alarm rate and the warning lead time.
//!
//! * missed-hazard rate = frames truly hazardous but not predicted hazardous / frames
//!   truly hazardous;
//! * false-alarm rate = frames predicted hazardous but not truly hazardous / frames not
//!   truly hazardous;
//! * lead time, per hazard episode (a maximal run of truly hazardous frames of one pair):
//!   onset time minus the start of the warning (a predicted cautious-or-hazardous run)
//!   in force at the onset; when the warning only comes during the episode the lead is
//!   negative; an episode with no warning at all is "unwarned" and has no lead.

use crate::error::{Error, Result};
use crate::state::Mergeable;
use crate::sum::Mean;
use std::collections::BTreeMap;

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum Level {
    Safe = 0,
    Cautious = 1,
    Hazardous = 2,
}

#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub enum Phase {
    Proximity = 0,
    Relation = 1,
    Pose = 2,
}

pub const PHASES: [Phase; 3] = [Phase::Proximity, Phase::Relation, Phase::Pose];

/// `confusion[truth][predicted]`.
pub type Confusion = [[u64; 3]; 3];

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Frame {
    truth: Level,
    predicted: Level,
    phase: Phase,
}

/// Mergeable verdict state: every (pair, frame time) judged.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VerdictState {
    #[serde(with = "crate::state::pairs")]
    frames: BTreeMap<(String, i64), Frame>,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VerdictSummary {
    pub frames: u64,
    pub confusion: Confusion,
    pub per_phase: BTreeMap<String, Confusion>,
    pub missed_hazard_rate: Option<f64>,
    pub false_alarm_rate: Option<f64>,
    pub episodes: u64,
    pub unwarned_episodes: u64,
    /// Seconds.
    pub mean_lead_time_s: Option<f64>,
    pub min_lead_time_s: Option<f64>,
}

impl VerdictState {
    /// Adds the verdict for one (worker, machine) pair at one frame time (ns).
    pub fn add(
        &mut self,
        pair: &str,
        time_ns: i64,
        truth: Level,
        predicted: Level,
        phase: Phase,
    ) -> Result<()> {
        let f = Frame {
            truth,
            predicted,
            phase,
        };
        if self.frames.insert((pair.to_string(), time_ns), f).is_some() {
            return Err(Error::Invalid(format!(
                "pair {pair} time {time_ns} judged twice"
            )));
        }
        Ok(())
    }

    pub fn summarize(&self) -> VerdictSummary {
        let mut confusion = [[0u64; 3]; 3];
        let mut per_phase: BTreeMap<String, Confusion> = BTreeMap::new();
        for f in self.frames.values() {
            confusion[f.truth as usize][f.predicted as usize] += 1;
            per_phase
                .entry(format!("{:?}", f.phase).to_lowercase())
                .or_default()[f.truth as usize][f.predicted as usize] += 1;
        }
        let h = Level::Hazardous as usize;
        let truly: u64 = confusion[h].iter().sum();
        let not_truly: u64 = confusion[..h].iter().flatten().sum();
        let false_alarms: u64 = confusion[..h].iter().map(|r| r[h]).sum();
        let rate = |a: u64, b: u64| (b > 0).then(|| a as f64 / b as f64);
        let (episodes, unwarned, leads) = self.lead_times();
        VerdictSummary {
            frames: self.frames.len() as u64,
            confusion,
            per_phase,
            missed_hazard_rate: rate(truly - confusion[h][h], truly),
            false_alarm_rate: rate(false_alarms, not_truly),
            episodes,
            unwarned_episodes: unwarned,
            mean_lead_time_s: leads.value().map(|ns| ns / 1e9),
            min_lead_time_s: self.min_lead(),
        }
    }

    /// (time, frame) per pair, in time order.
    fn pairs(&self) -> BTreeMap<&str, Vec<(i64, Frame)>> {
        let mut m: BTreeMap<&str, Vec<(i64, Frame)>> = BTreeMap::new();
        for ((p, t), f) in &self.frames {
            m.entry(p.as_str()).or_default().push((*t, *f));
        }
        m
    }

    /// Lead of every episode, in ns (None: unwarned).
    fn leads(&self) -> Vec<Option<i64>> {
        let mut out = Vec::new();
        for frames in self.pairs().values() {
            let warned = |i: usize| frames[i].1.predicted >= Level::Cautious;
            let mut i = 0;
            while i < frames.len() {
                if frames[i].1.truth != Level::Hazardous
                    || (i > 0 && frames[i - 1].1.truth == Level::Hazardous)
                {
                    i += 1;
                    continue;
                }
                let onset = frames[i].0;
                let end = (i..frames.len())
                    .find(|&j| frames[j].1.truth != Level::Hazardous)
                    .unwrap_or(frames.len());
                let lead = if warned(i) {
                    let mut s = i;
                    while s > 0 && warned(s - 1) {
                        s -= 1;
                    }
                    Some(onset - frames[s].0)
                } else {
                    (i..end).find(|&j| warned(j)).map(|j| onset - frames[j].0)
                };
                out.push(lead);
                i = end;
            }
        }
        out
    }

    fn lead_times(&self) -> (u64, u64, Mean) {
        let leads = self.leads();
        let mut m = Mean::default();
        leads.iter().flatten().for_each(|&l| m.add(l as f64));
        let unwarned = leads.iter().filter(|l| l.is_none()).count() as u64;
        (leads.len() as u64, unwarned, m)
    }

    fn min_lead(&self) -> Option<f64> {
        self.leads()
            .into_iter()
            .flatten()
            .min()
            .map(|ns| ns as f64 / 1e9)
    }
}

impl Mergeable for VerdictState {
    fn merge(&mut self, other: Self) -> Result<()> {
        for ((p, t), f) in other.frames {
            self.add(&p, t, f.truth, f.predicted, f.phase)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::Level::*;
    use super::*;

    #[test]
    fn rates_and_lead_time() {
        let mut s = VerdictState::default();
        let s1 = 1_000_000_000i64;
        // Pair a: warned from t=1 s, hazardous from t=3 s: lead 2 s.
        let a = [
            (0, Safe, Safe),
            (1, Safe, Cautious),
            (2, Cautious, Cautious),
            (3, Hazardous, Hazardous),
            (4, Hazardous, Cautious),
        ];
        for (t, truth, pred) in a {
            s.add("a", t * s1, truth, pred, Phase::Relation).unwrap();
        }
        // Pair b: hazardous at 1 s, never warned; false alarm at 3 s.
        let b = [
            (0, Safe, Safe),
            (1, Hazardous, Safe),
            (2, Safe, Safe),
            (3, Safe, Hazardous),
        ];
        for (t, truth, pred) in b {
            s.add("b", t * s1, truth, pred, Phase::Proximity).unwrap();
        }
        let r = s.summarize();
        assert_eq!(r.frames, 9);
        assert_eq!(r.confusion[2], [1, 1, 1]);
        assert_eq!(r.missed_hazard_rate, Some(2.0 / 3.0));
        assert_eq!(r.false_alarm_rate, Some(1.0 / 6.0));
        assert_eq!((r.episodes, r.unwarned_episodes), (2, 1));
        assert_eq!(r.mean_lead_time_s, Some(2.0));
        assert_eq!(r.per_phase["proximity"][2][0], 1);
        assert!(s.add("a", 0, Safe, Safe, Phase::Pose).is_err());
    }
}
