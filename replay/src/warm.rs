//! Models kept loaded from one run to the next, for a process that replays session after
//! session (the fleet's long-lived worker, `sitecap fleet-worker`): the detector's and the
//! keypoint model's per-thread sessions, the bulk of a run's set-up, are loaded once per
//! pipeline and models and handed to each run's engine, then taken back.
//!
//! They hold no state from one frame to the next (each frame's detection stands alone), so
//! a run on kept sessions writes the same bytes as a run on fresh ones. The stateful
//! stages' models (trajectory, relation, lifter) live inside their stages with the
//! per-camera state and are loaded afresh for each run.

use crate::models::{DetectorPool, KeypointPool, LocatedModels};
use crate::pipeline::LoadedPipeline;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;

/// At most this many pipelines' models are kept (a worker usually serves one).
const KEEP: usize = 4;

/// The stateless model sessions of a run, loaded or to be loaded.
#[derive(Default)]
pub struct Pools {
    pub detector: Option<DetectorPool>,
    pub keypoints: Option<KeypointPool>,
}

/// Kept [`Pools`] by what they were loaded from.
#[derive(Default)]
pub struct ModelCache {
    kept: BTreeMap<String, Pools>,
    /// Runs that found their models kept, and runs that loaded them.
    pub hits: u64,
    pub misses: u64,
}

/// What the pools of a run depend on: the pipeline's text, each model's card (its text and
/// its model's sha256, which `Registry::locate` has checked against the file), whether the
/// run detects at all, and the frame pool's size (a session per thread).
pub fn key(p: &LoadedPipeline, located: &LocatedModels, detect: bool) -> String {
    let mut h = Sha256::new();
    h.update(p.sha256.as_bytes());
    for m in located.all() {
        h.update([0]);
        h.update(m.card.sha256.as_bytes());
        h.update([0]);
        h.update(Sha256::digest(m.card_text.as_bytes()));
    }
    h.update([u8::from(detect)]);
    h.update(rayon::current_num_threads().to_le_bytes());
    hex::encode(h.finalize())
}

impl ModelCache {
    /// The pools kept under `key` (empty ones when none are: the run loads its own).
    pub fn take(&mut self, key: &str) -> Pools {
        match self.kept.remove(key) {
            Some(pools) => {
                self.hits += 1;
                pools
            }
            None => {
                self.misses += 1;
                Pools::default()
            }
        }
    }

    /// Keeps a run's pools for the next run with the same `key`.
    pub fn put(&mut self, key: String, pools: Pools) {
        if pools.detector.is_none() && pools.keypoints.is_none() {
            return;
        }
        if self.kept.len() >= KEEP && !self.kept.contains_key(&key) {
            // Rarely more than one pipeline per worker: dropping them all is simplest.
            self.kept.clear();
        }
        self.kept.insert(key, pools);
    }
}
