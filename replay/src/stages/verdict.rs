//! The verdict stage: one verdict per worker–machine pair by the roadmap's rules in
//! `schemas::hazard`. A pipeline with no predict, relate or pose stage has phase 1 alone;
//! otherwise every phase decides with the facts the frame has: predicted distances, the
//! relation, and phase 3's force check from the worker's body and the robot's telemetry
//! (or, without telemetry, the site file's robot parameters).

use crate::frame::{Bodies, FrameContext, Site};
use crate::localize::Placed;
use crate::pipeline::VerdictConfig;
use crate::pose;
use crate::stage::{Stage, StageError};
use schemas::hazard::{self, ForceCheck, PairFacts};
use schemas::proto::{self, rectification::Status};

pub struct Verdict {
    config: VerdictConfig,
}

impl Verdict {
    pub fn new(config: &VerdictConfig) -> Verdict {
        Verdict {
            config: config.clone(),
        }
    }
}

impl Stage for Verdict {
    fn name(&self) -> &'static str {
        "verdict"
    }

    fn run(&mut self, ctx: &mut FrameContext<'_>) -> Result<(), StageError> {
        ctx.verdicts =
            if ctx.trajectories.is_none() && ctx.relations.is_none() && ctx.poses.is_none() {
                ctx.proximities
                    .iter()
                    .map(|p| hazard::decide_phase1(&pair_facts(p)))
                    .collect()
            } else {
                let facts = Facts {
                    site: ctx.site,
                    placed: &ctx.placed,
                    predicted: ctx
                        .trajectories
                        .as_ref()
                        .map_or(&[][..], |t| &t.proximities[..]),
                    related: ctx.relations.as_ref().map_or(&[][..], |r| &r.relations[..]),
                    bodies: ctx.bodies.as_ref(),
                    verdict: &self.config,
                    // Telemetry is in the site's frame; so are positions from a calibrated
                    // camera or an annotation layer, but not those from a reference object.
                    telemetry: if matches!(
                        Status::try_from(ctx.rectification.status),
                        Ok(Status::Calibrated | Status::FromAnnotations)
                    ) {
                        ctx.telemetry
                    } else {
                        &[]
                    },
                };
                ctx.proximities.iter().map(|p| facts.decide(p)).collect()
            };
        Ok(())
    }
}

/// The facts of a pair that proximity alone gives.
fn pair_facts(p: &proto::Proximity) -> PairFacts {
    PairFacts {
        worker_track_id: p.worker_track_id,
        machine_track_id: p.machine_track_id,
        machine_class: p.machine_class.clone(),
        distance_m: p.distance_m,
        zone_radius_m: p.zone_radius_m,
        ..Default::default()
    }
}

/// Everything a frame's verdicts are decided from.
pub(crate) struct Facts<'a> {
    pub site: &'a Site,
    pub placed: &'a [Placed],
    pub predicted: &'a [proto::PredictedProximity],
    pub related: &'a [proto::Relation],
    pub bodies: Option<&'a Bodies>,
    pub verdict: &'a VerdictConfig,
    /// Robot telemetry in the run's ground frame (empty where the frames differ).
    pub telemetry: &'a [proto::RobotState],
}

impl Facts<'_> {
    /// The roadmap's verdict of a pair with its predicted distances, its relation and the
    /// force check (where the pipeline has those stages).
    pub fn decide(&self, p: &proto::Proximity) -> proto::Verdict {
        let relation = self.related.iter().find(|r| {
            r.subject_track_id == p.worker_track_id && r.object_track_id == p.machine_track_id
        });
        let pred = self.predicted.iter().find(|q| {
            q.worker_track_id == p.worker_track_id && q.machine_track_id == p.machine_track_id
        });
        let within = self.verdict.entry_within_s.unwrap_or(f64::INFINITY);
        let (force, force_unknown) = match self.force(p) {
            Ok(c) => (Some(c), String::new()),
            Err(why) => (None, why),
        };
        hazard::decide_with(
            &PairFacts {
                predicted_min_distance_m: pred.map(|q| q.min_distance_m),
                time_to_entry_s: pred
                    .map(|q| q.time_to_entry_s)
                    .filter(|t| *t >= 0.0 && *t <= within),
                p_coworking: relation.map(|r| r.p_coworking),
                force,
                force_unknown,
                ..pair_facts(p)
            },
            self.verdict.coworking_threshold,
        )
    }

    /// Phase 3's force check of a pair, or why it cannot be made.
    fn force(&self, p: &proto::Proximity) -> Result<ForceCheck, String> {
        let Some(bodies) = self.bodies else {
            return Err("the pipeline has no pose stage".into());
        };
        let at = |id: u32| {
            self.placed
                .iter()
                .find(|o| o.track_id == id)
                .map(|o| o.position)
        };
        let (Some(worker), Some(robot)) = (at(p.worker_track_id), at(p.machine_track_id)) else {
            return Err("the pair is not on the ground".into());
        };
        let body = || {
            bodies
                .get(&p.worker_track_id)
                .cloned()
                .unwrap_or_else(|| Err("no pose for this worker".into()))
                .map_err(|why| format!("no 3D pose: {why}"))
        };
        let unlisted = || "the nearest body region is not in the ISO/TS 15066 table".to_string();
        if let Some(state) = self.reporting(robot) {
            return pose::force_from_telemetry(&body()?, state).ok_or_else(unlisted);
        }
        let params = self.site.robots.get(&p.machine_class).ok_or_else(|| {
            format!(
                "unknown: no telemetry, and the site file gives no robot parameters for class {:?}",
                p.machine_class
            )
        })?;
        pose::force_check(&body()?, worker, robot, params).ok_or_else(unlisted)
    }

    /// The telemetry of the robot standing at `at`: the nearest reporting base within 1.5 m.
    fn reporting(&self, at: (f64, f64)) -> Option<&proto::RobotState> {
        self.telemetry
            .iter()
            .filter_map(|s| {
                let b = s.base.as_ref()?;
                let d = ((b.x - at.0).powi(2) + (b.y - at.1).powi(2)).sqrt();
                (d <= 1.5).then_some((d, s))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, s)| s)
    }
}
