//! An ONNX trajectory predictor (the S-GAN family's generator) and its contract, from the
//! model card: `observed` [N, T_obs, 2] — every agent of the frame, its last T_obs ground
//! positions every `step_s`, oldest first, minus its last observed position; `noise`
//! [K, N, D] standard normal, drawn here from a seeded generator so a run is reproducible;
//! `future` [K, N, T_pred, 2] — K sampled futures at `step_s` intervals, relative to the last
//! observed position. The predict stage resamples the futures onto the pipeline's grid.

use crate::onnx_model::{Expect, ModelError, OnnxModel};
use crate::registry::Located;
use schemas::rng::SplitMix64;
use serde::Deserialize;

/// The card's `[contract]` and `[noise]` tables.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contract {
    pub step_s: f64,
    pub observed: usize,
    pub predicted: usize,
    pub noise_dim: usize,
}

#[derive(Deserialize)]
struct CardExtra {
    contract: ContractTable,
    noise: NoiseTable,
}

#[derive(Deserialize)]
struct ContractTable {
    step_s: f64,
    observed: usize,
    predicted: usize,
}

#[derive(Deserialize)]
struct NoiseTable {
    name: String,
    shape: Vec<i64>,
}

/// Sampled futures, `[sample][agent][step]`, absolute ground positions.
pub type Futures = Vec<Vec<Vec<(f64, f64)>>>;

pub struct TrajectoryModel {
    model: OnnxModel,
    observed_input: String,
    noise_input: String,
    output: String,
    pub contract: Contract,
    samples: usize,
    seed: u64,
}

impl TrajectoryModel {
    /// Loads the model; refuses a card without the contract or a model whose tensors do
    /// not have the contract's shapes.
    pub fn load(
        m: &Located,
        threads: usize,
        samples: usize,
        seed: u64,
    ) -> Result<Self, ModelError> {
        let bad = |message: String| ModelError::Load {
            model: m.reference.to_string(),
            stage: "predict",
            message: format!("card {}: {message}", m.card_path.display()),
        };
        let extra: CardExtra = toml::from_str(&m.card_text).map_err(|e| {
            bad(format!(
                "needs [contract] step_s, observed, predicted and [noise] name, shape: {}",
                e.to_string().trim_end()
            ))
        })?;
        let c = &extra.contract;
        let noise_dim = match extra.noise.shape.as_slice() {
            [_, _, d] if *d > 0 => *d as usize,
            s => return Err(bad(format!("[noise] shape {s:?} is not [K, N, dim]"))),
        };
        if !(c.step_s.is_finite() && c.step_s > 0.0 && c.observed >= 2 && c.predicted >= 1) {
            return Err(bad(
                "[contract] needs step_s > 0, observed >= 2 and predicted >= 1".into(),
            ));
        }
        let contract = Contract {
            step_s: c.step_s,
            observed: c.observed,
            predicted: c.predicted,
            noise_dim,
        };
        let model = OnnxModel::load(
            m,
            "predict",
            threads,
            &[
                Expect {
                    name: &m.card.input.name,
                    shape: &[-1, c.observed as i64, 2],
                },
                Expect {
                    name: &extra.noise.name,
                    shape: &[-1, -1, noise_dim as i64],
                },
            ],
            &[Expect {
                name: &m.card.output.name,
                shape: &[-1, -1, c.predicted as i64, 2],
            }],
        )?;
        Ok(TrajectoryModel {
            model,
            observed_input: m.card.input.name.clone(),
            noise_input: extra.noise.name,
            output: m.card.output.name.clone(),
            contract,
            samples,
            seed,
        })
    }

    /// Seconds the model predicts ahead.
    pub fn horizon_s(&self) -> f64 {
        self.contract.step_s * self.contract.predicted as f64
    }

    /// K futures of each agent, absolute, `[k][agent][step]`. `observed[a]` holds the agent's
    /// T_obs positions, oldest first. The noise is drawn from the run's seed and the frame's
    /// time, so the same frame gets the same draws whatever else runs.
    pub fn predict(
        &mut self,
        frame: u64,
        ts: u64,
        observed: &[Vec<(f64, f64)>],
    ) -> Result<Futures, ModelError> {
        let (n, c) = (observed.len(), self.contract);
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut rel = Vec::with_capacity(n * c.observed * 2);
        for obs in observed {
            let last = obs.last().copied().unwrap_or((0.0, 0.0));
            for p in obs {
                rel.push((p.0 - last.0) as f32);
                rel.push((p.1 - last.1) as f32);
            }
        }
        // One sample is the model's central prediction (zero noise); more are drawn.
        let mut rng = SplitMix64(self.seed ^ ts.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let noise: Vec<f32> = (0..self.samples * n * c.noise_dim)
            .map(|_| {
                if self.samples == 1 {
                    0.0
                } else {
                    rng.normal() as f32
                }
            })
            .collect();
        let k = self.samples;
        let out = self.model.run(
            frame,
            vec![
                (self.observed_input.as_str(), vec![n, c.observed, 2], rel),
                (self.noise_input.as_str(), vec![k, n, c.noise_dim], noise),
            ],
            &self.output,
            k * n * c.predicted * 2,
        )?;
        Ok((0..k)
            .map(|s| {
                observed
                    .iter()
                    .enumerate()
                    .map(|(a, obs)| {
                        let last = obs.last().copied().unwrap_or((0.0, 0.0));
                        (0..c.predicted)
                            .map(|t| {
                                let i = ((s * n + a) * c.predicted + t) * 2;
                                (last.0 + f64::from(out[i]), last.1 + f64::from(out[i + 1]))
                            })
                            .collect()
                    })
                    .collect()
            })
            .collect())
    }
}

/// A future sampled every `from_step` (its first point `from_step` after `origin`) at the
/// times `to_step · 1..=n`, linearly between its points; None past its end.
pub fn resample(
    origin: (f64, f64),
    future: &[(f64, f64)],
    from_step: f64,
    to_step: f64,
    n: usize,
) -> Option<Vec<(f64, f64)>> {
    (1..=n)
        .map(|j| {
            let t = j as f64 * to_step / from_step;
            let i = t.floor() as usize;
            let frac = t - i as f64;
            let at = |k: usize| {
                if k == 0 {
                    Some(origin)
                } else {
                    future.get(k - 1).copied()
                }
            };
            let a = at(i)?;
            if frac < 1e-9 {
                return Some(a);
            }
            let b = at(i + 1)?;
            Some((a.0 + frac * (b.0 - a.0), a.1 + frac * (b.1 - a.1)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resampling_a_straight_walk_onto_another_grid() {
        // 1 m every 0.4 s along x, 14 points; onto 0.66 s steps, 8 points.
        let f: Vec<(f64, f64)> = (1..=14).map(|i| (i as f64, 0.0)).collect();
        let r = resample((0.0, 0.0), &f, 0.4, 0.66, 8).expect("within 5.6 s");
        for (j, p) in r.iter().enumerate() {
            let want = (j + 1) as f64 * 0.66 / 0.4;
            assert!((p.0 - want).abs() < 1e-9, "{j}: {p:?}");
        }
        assert!(
            resample((0.0, 0.0), &f, 0.4, 0.66, 9).is_none(),
            "5.94 s > 5.6 s"
        );
    }
}
