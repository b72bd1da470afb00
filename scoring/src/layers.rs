//! Scoring run files against annotation files, as `sitecap metrics --run --gt` does: each
//! run is scored into its session's state, the states are gathered in one [`ScoreSet`]
//! (merged in session-id order), and each run's results are evaluated from the set, in
//! the order the runs were given. Scoring one by one and scoring together are one path.

use crate::error::{Error, Result};
use crate::{run_id_of, truth_of, RunRecord, ScoreSet, SessionState};
use annotate::Annotations;
use std::path::{Path, PathBuf};

/// A layer and the name of its file.
pub type NamedLayer = (String, Annotations);

/// Reads layers, each with its file's name, naming the file that cannot be read.
pub fn read_layers(paths: &[PathBuf]) -> Result<Vec<NamedLayer>> {
    paths
        .iter()
        .map(|p| {
            let layer = Annotations::read(p).map_err(|source| Error::Read {
                path: p.display().to_string(),
                source,
            })?;
            Ok((p.display().to_string(), layer))
        })
        .collect()
}

/// Scores each run against the annotation layer of its session among `truths`.
pub fn score_runs(runs: &[NamedLayer], truths: &[NamedLayer]) -> Result<Vec<RunRecord>> {
    let (mut set, mut order) = (ScoreSet::default(), Vec::new());
    for (run_file, run) in runs {
        let (gt_file, gt) = truth_of(run_file, run, truths)?;
        let run_id = run_id_of(run, Path::new(run_file));
        set.insert(SessionState::score(run, gt, &run_id)?)?;
        order.push((run_file, gt_file, &run.session_id, run_id));
    }
    order
        .into_iter()
        .map(|(run, gt, session, id)| {
            let st = set
                .get(session, &id)
                .ok_or_else(|| Error::Input("a scored run left the set".into()))?;
            Ok(RunRecord {
                run: run.clone(),
                gt: gt.clone(),
                scores: st.evaluate(),
            })
        })
        .collect()
}

/// What a metrics directory of `runs` was made from: each run, then its session's
/// annotation layer, hashed.
pub fn inputs(runs: &[NamedLayer], truths: &[NamedLayer]) -> Result<Vec<audit::InputEntry>> {
    let mut v = Vec::new();
    for (run_file, run) in runs {
        let (gt_file, _) = truth_of(run_file, run, truths)?;
        let note = run.provenance_note();
        v.push(audit::InputEntry::of("run", Path::new(run_file), &note)?);
        let note = format!("annotations of session {}", run.session_id);
        v.push(audit::InputEntry::of("gt", Path::new(gt_file), &note)?);
    }
    Ok(v)
}
