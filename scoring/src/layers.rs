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

/// One run scored apart from the others, to be merged later (a fleet task's result,
/// `sitecap metrics --state-out`): its state, the names of its two files and the manifest
/// entries of both, hashed where they were read. The bytes ([`Scored::to_bytes`]) are the
/// versioned encoding of [`crate::encoding`], every float exact.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scored {
    pub run: String,
    pub gt: String,
    pub inputs: Vec<audit::InputEntry>,
    pub state: SessionState,
}

impl Scored {
    /// The stable, versioned bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        crate::encoding::encode(self)
    }

    /// A `Scored` from [`Scored::to_bytes`], naming `origin` when the bytes are not one.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<Scored> {
        crate::encoding::decode(bytes)
            .map_err(|e| Error::Input(format!("{origin} is not a scored-run state file: {e}")))
    }

    /// Records the two files under other names (a store URI where a worker read a fetched
    /// copy), keeping their hashes.
    pub fn recorded_as(mut self, run: Option<&str>, gt: Option<&str>) -> Scored {
        for (name, role) in [(run, "run"), (gt, "gt")] {
            let Some(name) = name else { continue };
            self.inputs
                .iter_mut()
                .filter(|i| i.role == role)
                .for_each(|i| i.path = name.into());
            if role == "run" {
                self.run = name.into()
            } else {
                self.gt = name.into()
            }
        }
        self
    }
}

/// Writes `s` to `path` whole or not at all (a hidden sibling, then renamed).
pub fn write_scored(path: &Path, s: &Scored) -> Result<()> {
    let name = path.file_name().unwrap_or_default().to_string_lossy();
    let tmp = path.with_file_name(format!(".{name}.{}.partial", std::process::id()));
    let io = |source| Error::Write {
        dir: path.display().to_string(),
        source,
    };
    std::fs::write(&tmp, s.to_bytes()?).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
}

/// Reads state files written by [`write_scored`], naming the one that cannot be read.
pub fn read_scored(paths: &[PathBuf]) -> Result<Vec<Scored>> {
    paths
        .iter()
        .map(|p| {
            let bytes = std::fs::read(p)
                .map_err(|e| Error::Input(format!("reading {}: {e}", p.display())))?;
            Scored::from_bytes(&bytes, &p.display().to_string())
        })
        .collect()
}

/// `sitecap metrics --state-out FILE`: scores the one run against its truth apart and
/// writes its state to `file`. A run or truth named by a store URI (`run_arg`, `gt_arg` as
/// given) is recorded under that URI rather than the local copy's path, so a merge of
/// states names the same inputs wherever each was scored.
pub fn write_apart(
    file: &Path,
    runs: &[NamedLayer],
    truths: &[NamedLayer],
    run_arg: &Path,
    gt_arg: &Path,
) -> Result<()> {
    let uri = |p: &'_ Path| p.to_str().filter(|s| s.contains("://")).map(str::to_owned);
    let scored = score_apart(runs, truths)?
        .into_iter()
        .next()
        .ok_or_else(|| Error::Input("no run to score".into()))?;
    write_scored(
        file,
        &scored.recorded_as(uri(run_arg).as_deref(), uri(gt_arg).as_deref()),
    )
}

/// Scores each run against its session's truth into a [`Scored`] of its own.
pub fn score_apart(runs: &[NamedLayer], truths: &[NamedLayer]) -> Result<Vec<Scored>> {
    runs.iter()
        .map(|named| {
            let (run_file, run) = named;
            let (gt_file, gt) = truth_of(run_file, run, truths)?;
            let run_id = run_id_of(run, Path::new(run_file));
            Ok(Scored {
                run: run_file.clone(),
                gt: gt_file.clone(),
                inputs: inputs(std::slice::from_ref(named), truths)?,
                state: SessionState::score(run, gt, &run_id)?,
            })
        })
        .collect()
}

/// Merges runs scored apart into what [`score_runs`] and [`inputs`] give for the same runs
/// in (session id, run id) order, whatever order they arrive in: the records and the
/// manifest's inputs. The same run twice counts once; twice differently is an error.
pub fn merge_scored(scored: Vec<Scored>) -> Result<(Vec<RunRecord>, Vec<audit::InputEntry>)> {
    let mut by_key: std::collections::BTreeMap<(String, String), Scored> = Default::default();
    for s in scored {
        let key = (s.state.session_id.clone(), s.state.run_id.clone());
        match by_key.get(&key) {
            Some(old) if *old != s => {
                return Err(Error::Input(format!(
                    "run {} of session {} was scored twice, differently ({} and {})",
                    key.1, key.0, old.run, s.run
                )))
            }
            _ => {
                by_key.insert(key, s);
            }
        }
    }
    let (mut records, mut entries) = (Vec::new(), Vec::new());
    for s in by_key.into_values() {
        records.push(RunRecord {
            run: s.run,
            gt: s.gt,
            scores: s.state.evaluate(),
        });
        entries.extend(s.inputs);
    }
    Ok((records, entries))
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

    #[test]
    fn runs_scored_apart_merge_in_session_order_to_what_scoring_together_gives() {
        let dir = tempfile::tempdir().unwrap();
        let file = |name: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, name).unwrap();
            p.display().to_string()
        };
        let truths = vec![
            (file("a.gt.mcap"), layer("a", "")),
            (file("b.gt.mcap"), layer("b", "")),
        ];
        let runs = vec![
            (file("ra.mcap"), layer("a", "ra")),
            (file("rb.mcap"), layer("b", "rb")),
        ];
        let together = score_runs(&runs, &truths).unwrap();
        let mut apart = score_apart(&runs, &truths).unwrap();
        apart.reverse();
        let apart: Vec<Scored> = apart
            .iter()
            .map(|s| Scored::from_bytes(&s.to_bytes().unwrap(), "test").unwrap())
            .collect();
        let twice = [apart.clone(), apart].concat();
        let (records, _) = merge_scored(twice).unwrap();
        let json = |r: &[RunRecord]| serde_json::to_string(r).unwrap();
        assert_eq!(json(&records), json(&together));
        let recorded = score_apart(&runs[..1], &truths).unwrap().remove(0);
        let recorded = recorded.recorded_as(Some("s3://b/runs/x.mcap"), None);
        assert_eq!(recorded.inputs[0].path, "s3://b/runs/x.mcap");
        assert_eq!(recorded.run, "s3://b/runs/x.mcap");
    }

    #[test]
    fn a_run_scored_twice_differently_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (gt, run) = (dir.path().join("a.gt.mcap"), dir.path().join("ra.mcap"));
        std::fs::write(&gt, "gt").unwrap();
        std::fs::write(&run, "run").unwrap();
        let truths = vec![(gt.display().to_string(), layer("a", ""))];
        let runs = vec![(run.display().to_string(), layer("a", "ra"))];
        let one = score_apart(&runs, &truths).unwrap().remove(0);
        let mut other = one.clone();
        other.state.images += 1;
        let e = merge_scored(vec![one, other])
            .err()
            .expect("refused")
            .to_string();
        assert!(e.contains("run ra of session a was scored twice"), "{e}");
        let e = Scored::from_bytes(b"{}", "x.state")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("x.state is not a scored-run state file"),
            "{e}"
        );
    }
}
