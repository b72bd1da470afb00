//! Scoring run layers against annotation layers, as a library: what `sitecap metrics --run
//! --gt` and `sitecap compare` compute, callable without the command line (the live
//! monitor, the archive, distributed workers).
//!
//! A run is joined with the annotation layer of its session on (camera, frame time) and
//! scored family by family into a [`SessionState`]: detection (COCO [.5:.95] and VOC
//! 11-point), localization (ALE), worker–machine proximity, verdicts, prediction, pose and
//! relations (Recall@5). A state encodes to versioned bytes and back exactly; states gather
//! in a [`ScoreSet`], whose merge is exact and order-free, and whose pooled state scores
//! every session as one pass over all of them would. [`SessionState::evaluate`] gives typed
//! results ([`RunScores`]), and [`tables::write_run`] their Parquet tables.
//!
//! Codemap:
//! - [`join`]: categories over layers, greedy one-to-one matching, the run in the truth's
//!   track ids, per-class boxes, verdict levels.
//! - [`families`]: per-frame ALE, proximity (with pair counts), verdicts, the pair table.
//! - [`prediction`]: predicted trajectories against the truth's future (ADE/FDE/APE/FPE).
//! - [`pose`]: 3D poses against true poses (MPJPE, P-MPJPE per action).
//! - [`relation`]: Recall@5 of worker–machine relation triplets, overall and per class.
//! - [`session`]: [`SessionState`] (scoring one run), [`ScoreSet`] (merging, pooling).
//! - [`encoding`]: the stable byte encoding of states, exact for every float.
//! - [`results`]: [`RunScores`], the typed numbers and table rows of a state.
//! - [`tables`]: the Parquet tables of a run.
//! - [`compare`]: A/B sides, the bootstrap's per-frame scores, per-frame regressions.
//! - [`compare_dir`]: a comparison's files and the inputs of its manifest.
//! - [`layers`]: run files scored against annotation files, as `sitecap metrics` does.
//! - [`files`]: the standalone evaluators of COCO files, trajectory CSVs and pose arrays.
//!
//! No module imports one that imports it: `join` is at the bottom, `families`,
//! `prediction`, `pose` and `relation` use it, `session` uses those, `results` and
//! `tables` read sessions; `layers` uses `session` and `results`; `compare` and `files` stand
//! beside them, and `compare_dir` uses `compare`.
//!
//! ```
//! use annotate::Annotations;
//! use scoring::{ScoreSet, SessionState};
//! let (mut run, gt) = (Annotations::default(), Annotations::default());
//! run.session_id = "s1".into();
//! let state = SessionState::score(&run, &gt, "run-1")?;
//! // Ship the bytes anywhere; decode and merge them into a set.
//! let mut set = ScoreSet::default();
//! set.insert(SessionState::from_bytes(&state.to_bytes()?)?)?;
//! let pooled = set.pooled()?.evaluate();
//! assert_eq!(pooled.session_id, "s1");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod compare;
pub mod compare_dir;
pub mod encoding;
pub mod error;
pub mod families;
pub mod files;
pub mod join;
pub mod keypoints;
pub mod layers;
pub mod pose;
pub mod prediction;
pub mod relation;
pub mod results;
pub mod session;
pub mod tables;

pub use error::{Error, Result};
pub use results::{RunRecord, RunScores};
pub use session::{FrameCounts, ScoreSet, SessionState};

/// The id of a run: the one its layer records, or else its file's name without extension.
pub fn run_id_of(run: &annotate::Annotations, file: &std::path::Path) -> String {
    if !run.run_id.is_empty() {
        return run.run_id.clone();
    }
    let stem = file.file_stem().map(|s| s.to_string_lossy().into_owned());
    stem.unwrap_or_default()
}

/// Finds the annotation layer of a run's session among `truths` (`(file name, layer)`),
/// naming every layer offered when none is; a run without a session is refused.
pub fn truth_of<'a>(
    run_file: &str,
    run: &annotate::Annotations,
    truths: &'a [(String, annotate::Annotations)],
) -> Result<&'a (String, annotate::Annotations)> {
    if run.session_id.is_empty() {
        return Err(Error::Input(format!(
            "{run_file} is not a run layer of a session (its `sitecap` metadata names no session_id)"
        )));
    }
    truths.iter().find(|(_, g)| g.session_id == run.session_id).ok_or_else(|| {
        let have: Vec<String> = truths
            .iter()
            .map(|(p, g)| {
                let s = if g.session_id.is_empty() { "none" } else { &g.session_id };
                format!("{p} (session {s})")
            })
            .collect();
        Error::Input(format!(
            "run {run_file} is of session {}, but no --gt annotation layer is: {}; give the annotations of that session",
            run.session_id,
            have.join(", ")
        ))
    })
}
