//! Proximity accuracy of worker–machine distances against ground truth (or a benchmark):
//! MADE (seed eq. 2.8), MAPE (eq. 2.9) and rectification accuracy = 100% − MAPE (eq. 2.7).

use crate::error::{finite, Error, Result};
use crate::state::Mergeable;
use crate::sum::Mean;
use std::collections::BTreeMap;

#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
struct Group {
    abs: Mean,
    pct: Mean,
}

/// Mergeable proximity state, by group (e.g. the pair's classes, "worker-excavator").
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ProximityState {
    groups: BTreeMap<String, Group>,
}

/// The three numbers of one group (or all groups).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ProximityStats {
    pub n: u64,
    /// Mean absolute distance error, metres.
    pub made: f64,
    /// Mean absolute percentage error, percent.
    pub mape: f64,
    /// 100 − MAPE, percent.
    pub accuracy: f64,
}

impl ProximityState {
    /// Adds one distance: the reference (ground truth or benchmark, > 0) and the estimate.
    pub fn add(&mut self, group: &str, reference: f64, estimate: f64) -> Result<()> {
        finite(reference, "reference distance")?;
        finite(estimate, "estimated distance")?;
        if reference <= 0.0 {
            return Err(Error::Invalid(format!(
                "reference distance {reference} must be positive (MAPE divides by it)"
            )));
        }
        let g = self.groups.entry(group.to_string()).or_default();
        let e = (reference - estimate).abs();
        g.abs.add(e);
        g.pct.add(e / reference * 100.0);
        Ok(())
    }

    fn stats_of(g: &Group) -> Option<ProximityStats> {
        let mape = g.pct.value()?;
        Some(ProximityStats {
            n: g.abs.count,
            made: g.abs.value()?,
            mape,
            accuracy: 100.0 - mape,
        })
    }

    pub fn group(&self, group: &str) -> Option<ProximityStats> {
        self.groups.get(group).and_then(Self::stats_of)
    }

    pub fn overall(&self) -> Option<ProximityStats> {
        let mut all = Group::default();
        for g in self.groups.values() {
            all.abs.merge(&g.abs);
            all.pct.merge(&g.pct);
        }
        Self::stats_of(&all)
    }

    pub fn groups(&self) -> impl Iterator<Item = (&str, Option<ProximityStats>)> {
        self.groups
            .iter()
            .map(|(k, g)| (k.as_str(), Self::stats_of(g)))
    }
}

impl Mergeable for ProximityState {
    fn merge(&mut self, other: Self) -> Result<()> {
        for (k, g) in other.groups {
            let mine = self.groups.entry(k).or_default();
            mine.abs.merge(&g.abs);
            mine.pct.merge(&g.pct);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn made_mape_and_accuracy() {
        let mut s = ProximityState::default();
        s.add("w-e", 10.0, 9.0).unwrap(); // 1 m, 10 %
        s.add("w-e", 20.0, 21.0).unwrap(); // 1 m, 5 %
        let st = s.group("w-e").unwrap();
        assert_eq!(st.made, 1.0);
        assert_eq!(st.mape, 7.5);
        assert_eq!(st.accuracy, 92.5);
        assert!(s.add("w-e", 0.0, 1.0).is_err());
    }
}
