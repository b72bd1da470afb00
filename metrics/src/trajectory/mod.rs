//! Trajectory prediction: ADE and FDE per agent and per prediction step; APE and FPE
//! (seed eqs. 3.1, 3.2: the same on predicted worker–machine distances); best-of-K.
//!
//! Best-of-K comes in two kinds, both reported:
//! * per agent (`min_ade_agent`): each agent takes its own best sample;
//! * per scene (`min_ade_scene`), as Social GAN's `evaluate_model.py` does: the errors of
//!   all agents of a scene are summed per sample and the scene takes its best sample, then
//!   ADE = Σ scenes / (agents × steps), FDE = Σ scenes / agents. ADE and FDE each take
//!   their own minimum.

pub mod csv;

use crate::error::{Error, Result};
use crate::state::Mergeable;
use crate::sum::ExactSum;
use std::collections::{BTreeMap, BTreeSet};

/// (scene, agent).
pub type AgentKey = (String, String);

/// One agent's ground-truth future and its K predicted futures, step by step.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentTrack {
    pub frames: Vec<i64>,
    pub gt: Vec<[f64; 2]>,
    /// `samples[k][step]`.
    pub samples: Vec<Vec<[f64; 2]>>,
}

impl AgentTrack {
    fn dist(&self, k: usize, s: usize) -> f64 {
        let (p, g) = (self.samples[k][s], self.gt[s]);
        ((p[0] - g[0]).powi(2) + (p[1] - g[1]).powi(2)).sqrt()
    }

    /// Σ over steps of the displacement of sample k (Social GAN's "raw" ADE).
    fn sum_dist(&self, k: usize) -> ExactSum {
        let mut s = ExactSum::new();
        (0..self.frames.len()).for_each(|i| s.add(self.dist(k, i)));
        s
    }

    fn final_dist(&self, k: usize) -> f64 {
        self.dist(k, self.frames.len() - 1)
    }
}

/// Mergeable trajectory state: every agent's track (sessions hold disjoint agents).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrajState {
    samples: Option<usize>,
    #[serde(with = "crate::state::pairs")]
    agents: BTreeMap<AgentKey, AgentTrack>,
}

/// One agent's numbers.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AgentRow {
    pub scene: String,
    pub agent: String,
    pub steps: usize,
    /// Mean over samples.
    pub ade: f64,
    pub fde: f64,
    /// Best sample of this agent.
    pub min_ade: f64,
    pub min_fde: f64,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TrajSummary {
    pub samples: usize,
    pub agents: usize,
    pub points: usize,
    /// Over all samples: Σ displacement / (K × points); FDE: mean final displacement.
    pub ade: f64,
    pub fde: f64,
    pub min_ade_agent: f64,
    pub min_fde_agent: f64,
    pub min_ade_scene: f64,
    pub min_fde_scene: f64,
    /// Mean displacement at prediction step 1, 2, ... (over agents and samples).
    pub per_step: Vec<f64>,
    pub per_agent: Vec<AgentRow>,
}

/// APE / FPE of one pair of agents.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PairRow {
    pub scene: String,
    pub a: String,
    pub b: String,
    pub steps: usize,
    /// Mean over samples of Σ|Pg − Pp| / n (eq. 3.1) and |Pgf − Ppf| (eq. 3.2).
    pub ape: f64,
    pub fpe: f64,
    pub min_ape: f64,
    pub min_fpe: f64,
}

fn check_points(pts: &[[f64; 2]], what: &str) -> Result<()> {
    match pts.iter().flatten().find(|v| !v.is_finite()) {
        Some(v) => Err(Error::Invalid(format!(
            "{what}: position is not finite ({v})"
        ))),
        None => Ok(()),
    }
}

impl TrajState {
    /// Adds one agent: its frames (strictly increasing), ground truth and K ≥ 1 samples.
    pub fn add_agent(&mut self, key: AgentKey, track: AgentTrack) -> Result<()> {
        let n = track.frames.len();
        let name = format!("agent {} (scene {:?})", key.1, key.0);
        if n == 0 || track.gt.len() != n || track.samples.is_empty() {
            return Err(Error::Invalid(format!("{name}: empty or mismatched track")));
        }
        if track.frames.windows(2).any(|w| w[0] >= w[1]) {
            return Err(Error::Invalid(format!("{name}: frames are not increasing")));
        }
        if track.samples.iter().any(|s| s.len() != n) {
            return Err(Error::Invalid(format!(
                "{name}: a sample does not cover every frame"
            )));
        }
        check_points(&track.gt, &name)?;
        track
            .samples
            .iter()
            .try_for_each(|s| check_points(s, &name))?;
        match self.samples {
            Some(k) if k != track.samples.len() => {
                return Err(Error::Invalid(format!(
                    "{name}: {} samples, others have {k}",
                    track.samples.len()
                )))
            }
            _ => self.samples = Some(track.samples.len()),
        }
        if self.agents.insert(key, track).is_some() {
            return Err(Error::Merge(format!("{name} added twice")));
        }
        Ok(())
    }

    pub fn agent(&self, key: &AgentKey) -> Option<&AgentTrack> {
        self.agents.get(key)
    }

    pub fn summarize(&self) -> Option<TrajSummary> {
        let k = self.samples?;
        let points: usize = self.agents.values().map(|t| t.frames.len()).sum();
        let n_agents = self.agents.len();
        let (mut ade, mut fde) = (ExactSum::new(), ExactSum::new());
        let (mut min_ade, mut min_fde) = (ExactSum::new(), ExactSum::new());
        let mut steps: Vec<(ExactSum, u64)> = Vec::new();
        let mut per_agent = Vec::with_capacity(n_agents);
        for ((scene, agent), t) in &self.agents {
            let sums: Vec<f64> = (0..k).map(|s| t.sum_dist(s).value()).collect();
            let finals: Vec<f64> = (0..k).map(|s| t.final_dist(s)).collect();
            (0..k).for_each(|s| ade.merge(&t.sum_dist(s)));
            finals.iter().for_each(|&f| fde.add(f));
            let best_sum = sums.iter().copied().fold(f64::INFINITY, f64::min);
            let best_final = finals.iter().copied().fold(f64::INFINITY, f64::min);
            min_ade.add(best_sum);
            min_fde.add(best_final);
            if steps.len() < t.frames.len() {
                steps.resize(t.frames.len(), (ExactSum::new(), 0));
            }
            for (i, st) in steps.iter_mut().enumerate().take(t.frames.len()) {
                (0..k).for_each(|s| st.0.add(t.dist(s, i)));
                st.1 += k as u64;
            }
            let n = t.frames.len() as f64;
            let mut sa = ExactSum::new();
            sums.iter().for_each(|&x| sa.add(x));
            let mut sf = ExactSum::new();
            finals.iter().for_each(|&x| sf.add(x));
            per_agent.push(AgentRow {
                scene: scene.clone(),
                agent: agent.clone(),
                steps: t.frames.len(),
                ade: sa.value() / (k as f64 * n),
                fde: sf.value() / k as f64,
                min_ade: best_sum / n,
                min_fde: best_final,
            });
        }
        let (scene_ade, scene_fde) = self.scene_minimum(k);
        let kp = (k * points) as f64;
        Some(TrajSummary {
            samples: k,
            agents: n_agents,
            points,
            ade: ade.value() / kp,
            fde: fde.value() / (k * n_agents) as f64,
            min_ade_agent: min_ade.value() / points as f64,
            min_fde_agent: min_fde.value() / n_agents as f64,
            min_ade_scene: scene_ade / points as f64,
            min_fde_scene: scene_fde / n_agents as f64,
            per_step: steps.iter().map(|(s, n)| s.value() / *n as f64).collect(),
            per_agent,
        })
    }

    /// Social GAN's `evaluate_helper`: per scene, Σ agents per sample, min over samples;
    /// summed over scenes.
    fn scene_minimum(&self, k: usize) -> (f64, f64) {
        let scenes: BTreeSet<&String> = self.agents.keys().map(|(s, _)| s).collect();
        let (mut ade, mut fde) = (ExactSum::new(), ExactSum::new());
        for scene in scenes {
            let tracks: Vec<&AgentTrack> = self
                .agents
                .iter()
                .filter(|((s, _), _)| s == scene)
                .map(|(_, t)| t)
                .collect();
            let per_sample = |f: &dyn Fn(&AgentTrack, usize) -> ExactSum| {
                (0..k)
                    .map(|s| {
                        let mut acc = ExactSum::new();
                        tracks.iter().for_each(|t| acc.merge(&f(t, s)));
                        acc.value()
                    })
                    .fold(f64::INFINITY, f64::min)
            };
            ade.add(per_sample(&|t, s| t.sum_dist(s)));
            fde.add(per_sample(&|t, s| {
                let mut e = ExactSum::new();
                e.add(t.final_dist(s));
                e
            }));
        }
        (ade.value(), fde.value())
    }

    /// APE and FPE of the distance between agents `a` and `b` of `scene`, over the frames
    /// both have, for every sample.
    pub fn pair(&self, scene: &str, a: &str, b: &str) -> Result<PairRow> {
        let get = |x: &str| {
            self.agents
                .get(&(scene.to_string(), x.to_string()))
                .ok_or_else(|| Error::Invalid(format!("no agent {x} in scene {scene:?}")))
        };
        let (ta, tb) = (get(a)?, get(b)?);
        let common: Vec<(usize, usize)> = ta
            .frames
            .iter()
            .enumerate()
            .filter_map(|(i, f)| tb.frames.binary_search(f).ok().map(|j| (i, j)))
            .collect();
        if common.is_empty() {
            return Err(Error::Invalid(format!("agents {a} and {b} share no frame")));
        }
        let d = |p: [f64; 2], q: [f64; 2]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
        let k = ta.samples.len();
        let mut apes = Vec::with_capacity(k);
        let mut fpes = Vec::with_capacity(k);
        for s in 0..k {
            let mut sum = ExactSum::new();
            let mut last = 0.0;
            for &(i, j) in &common {
                let e = (d(ta.gt[i], tb.gt[j]) - d(ta.samples[s][i], tb.samples[s][j])).abs();
                sum.add(e);
                last = e;
            }
            apes.push(sum.value() / common.len() as f64);
            fpes.push(last);
        }
        let mean = |v: &[f64]| {
            let mut s = ExactSum::new();
            v.iter().for_each(|&x| s.add(x));
            s.value() / v.len() as f64
        };
        let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        Ok(PairRow {
            scene: scene.to_string(),
            a: a.to_string(),
            b: b.to_string(),
            steps: common.len(),
            ape: mean(&apes),
            fpe: mean(&fpes),
            min_ape: min(&apes),
            min_fpe: min(&fpes),
        })
    }
}

impl Mergeable for TrajState {
    fn merge(&mut self, other: Self) -> Result<()> {
        for (key, t) in other.agents {
            self.add_agent(key, t)?;
        }
        Ok(())
    }
}

/// Builds the state from ground-truth and prediction rows (see [`csv`]). Every ground-truth
/// point needs a prediction in every sample, and every prediction a ground-truth point.
/// `gt_file` and `pred_file` name the files in error messages.
pub fn from_rows(
    gt: &[csv::Row],
    pred: &[csv::Row],
    gt_file: &std::path::Path,
    pred_file: &std::path::Path,
) -> Result<TrajState> {
    let mut gts: BTreeMap<AgentKey, BTreeMap<i64, [f64; 2]>> = BTreeMap::new();
    for r in gt {
        let key = (r.scene.clone(), r.agent.clone());
        if gts.entry(key).or_default().insert(r.frame, r.xy).is_some() {
            return Err(Error::input(
                gt_file,
                format!(
                    "line {}: agent {} frame {} given twice",
                    r.line, r.agent, r.frame
                ),
            ));
        }
    }
    let sample_ids: BTreeSet<i64> = pred.iter().map(|r| r.sample).collect();
    let index: BTreeMap<i64, usize> = sample_ids
        .iter()
        .enumerate()
        .map(|(i, &s)| (s, i))
        .collect();
    let mut preds: BTreeMap<AgentKey, BTreeMap<(usize, i64), [f64; 2]>> = BTreeMap::new();
    for r in pred {
        let key = (r.scene.clone(), r.agent.clone());
        if !gts.get(&key).is_some_and(|g| g.contains_key(&r.frame)) {
            return Err(Error::input(
                pred_file,
                format!(
                    "line {}: agent {} frame {} has no ground truth",
                    r.line, r.agent, r.frame
                ),
            ));
        }
        let k = index[&r.sample];
        if preds
            .entry(key)
            .or_default()
            .insert((k, r.frame), r.xy)
            .is_some()
        {
            return Err(Error::input(
                pred_file,
                format!(
                    "line {}: agent {} frame {} sample {} given twice",
                    r.line, r.agent, r.frame, r.sample
                ),
            ));
        }
    }
    if pred.is_empty() {
        return Err(Error::input(pred_file, "no predictions"));
    }
    let mut st = TrajState::default();
    for (key, g) in gts {
        let frames: Vec<i64> = g.keys().copied().collect();
        let p = preds.get(&key);
        let mut samples = Vec::with_capacity(sample_ids.len());
        for (k, sid) in sample_ids.iter().enumerate() {
            let s: Option<Vec<[f64; 2]>> = frames
                .iter()
                .map(|f| p.and_then(|p| p.get(&(k, *f))).copied())
                .collect();
            samples.push(s.ok_or_else(|| {
                Error::input(
                    pred_file,
                    format!(
                        "agent {} (scene {:?}) sample {sid}: a ground-truth frame has no prediction",
                        key.1, key.0
                    ),
                )
            })?);
        }
        st.add_agent(
            key,
            AgentTrack {
                frames,
                gt: g.values().copied().collect(),
                samples,
            },
        )?;
    }
    Ok(st)
}
