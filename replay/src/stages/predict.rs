//! The predict stage: each placed agent's future (constant velocity, or the pipeline's
//! trajectory model) and the predicted worker–machine distances over the horizon.

use crate::frame::FrameContext;
use crate::pipeline::PredictConfig;
use crate::predict::{self, PredictParams, Predictor};
use crate::stage::{Stage, StageError};
use crate::trajectory_model::TrajectoryModel;
use schemas::proto;
use std::collections::BTreeMap;

pub struct Predict {
    params: PredictParams,
    /// Seconds the model observes (0 without one); a camera's history covers it too.
    window_s: f64,
    model: Option<TrajectoryModel>,
    predictors: BTreeMap<String, Predictor>,
}

impl Predict {
    pub fn new(config: &PredictConfig, model: Option<TrajectoryModel>) -> Predict {
        let window_s = model.as_ref().map_or(0.0, |m| {
            m.contract.step_s * (m.contract.observed - 1) as f64
        });
        Predict {
            params: PredictParams {
                observe_s: config.observe_s,
                horizon_s: config.horizon_s,
                step_s: config.step_s,
            },
            window_s,
            model,
            predictors: BTreeMap::new(),
        }
    }
}

impl Stage for Predict {
    fn name(&self) -> &'static str {
        "predict"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        let (params, window_s) = (self.params, self.window_s);
        let pr = self
            .predictors
            .entry(ctx.frame.camera.clone())
            .or_insert_with(|| Predictor::new(params).observing(window_s));
        let fr = &ctx.frame;
        let agents = pr.step(
            u64::from(fr.frame_index),
            fr.timestamp_ns,
            &ctx.placed,
            self.model.as_mut(),
        )?;
        let predicted =
            predict::proximities(&ctx.placed, &agents, ctx.site.buffer_m, pr.params.step_s);
        ctx.trajectories = Some(proto::FrameTrajectories {
            frame: Some(fr.clone()),
            agents,
            proximities: predicted,
        });
        Ok(())
    }
}
