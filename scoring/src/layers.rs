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

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(session: &str, run_id: &str) -> Annotations {
        Annotations {
            session_id: session.into(),
            run_id: run_id.into(),
            ..Default::default()
        }
    }

    #[test]
    fn runs_are_scored_in_the_order_given_against_their_sessions() {
        let truths = vec![
            ("a.gt.mcap".to_string(), layer("a", "")),
            ("b.gt.mcap".to_string(), layer("b", "")),
        ];
        let runs = vec![
            ("rb.mcap".to_string(), layer("b", "rb")),
            ("ra.mcap".to_string(), layer("a", "ra")),
        ];
        let records = score_runs(&runs, &truths).unwrap();
        let got: Vec<(&str, &str, &str)> = records
            .iter()
            .map(|r| (r.run.as_str(), r.gt.as_str(), r.scores.run_id.as_str()))
            .collect();
        assert_eq!(
            got,
            [
                ("rb.mcap", "b.gt.mcap", "rb"),
                ("ra.mcap", "a.gt.mcap", "ra")
            ]
        );
    }

    #[test]
    fn a_run_without_its_sessions_annotations_is_refused_by_name() {
        let truths = vec![("a.gt.mcap".to_string(), layer("a", ""))];
        let runs = vec![("rc.mcap".to_string(), layer("c", "rc"))];
        let e = score_runs(&runs, &truths)
            .err()
            .expect("refused")
            .to_string();
        assert!(
            e.contains("rc.mcap") && e.contains("a.gt.mcap (session a)"),
            "{e}"
        );
        let e = read_layers(&[PathBuf::from("/no/such.mcap")]).unwrap_err();
        assert!(e.to_string().starts_with("reading /no/such.mcap"), "{e}");
    }
}
