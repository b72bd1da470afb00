//! Finding and loading everything a report shows: the runs of a metrics directory (one
//! subdirectory per run, or the directory itself for a standalone `sitecap metrics coco`),
//! the tables of a compare directory, and their manifests.

use crate::error::ReportError;
use crate::manifest::{self, Manifest};
use crate::tables::*;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

type Result<T> = std::result::Result<T, ReportError>;

/// One evaluated run: its summary numbers and the optional per-frame tables.
#[derive(Clone, Debug)]
pub struct Run {
    /// The run's directory relative to the metrics directory (`.` for the directory itself).
    pub dir: String,
    pub run_id: String,
    /// A short name, unique among the report's runs, for legends and column heads.
    pub label: String,
    pub sessions: BTreeSet<String>,
    pub models: BTreeSet<String>,
    pub summary: Vec<SummaryRow>,
    pub pairs: Option<Vec<PairRow>>,
    pub pr: Option<Vec<PrPoint>>,
    pub trajectory: Option<Vec<TrajStep>>,
}

impl Run {
    /// The dataset-wide value of `family`/`metric` (the row without a category).
    pub fn overall(&self, family: &str, metric: &str) -> Option<f64> {
        self.rows(family, metric)
            .find(|r| r.category_id.is_none() && r.category_name.is_none())
            .and_then(|r| r.value)
    }

    pub fn rows<'a>(
        &'a self,
        family: &'a str,
        metric: &'a str,
    ) -> impl Iterator<Item = &'a SummaryRow> + 'a {
        self.summary
            .iter()
            .filter(move |r| r.family == family && r.metric == metric)
    }

    pub fn model(&self) -> String {
        join(&self.models)
    }
}

pub fn join(set: &BTreeSet<String>) -> String {
    set.iter().cloned().collect::<Vec<_>>().join(", ")
}

#[derive(Clone, Debug)]
pub struct MetricsDir {
    pub path: PathBuf,
    pub runs: Vec<Run>,
    pub manifest: Option<Manifest>,
}

#[derive(Clone, Debug)]
pub struct CompareDir {
    pub path: PathBuf,
    pub summary: Vec<CompareRow>,
    pub regressions: Option<Vec<Regression>>,
    pub manifest: Option<Manifest>,
}

fn check_dir(path: &Path, what: &'static str) -> Result<()> {
    if !path.exists() {
        return Err(ReportError::MissingDir {
            path: path.to_path_buf(),
            what,
        });
    }
    if !path.is_dir() {
        return Err(ReportError::NotADir {
            path: path.to_path_buf(),
            what,
        });
    }
    Ok(())
}

/// Reads `path` with `read` if the file exists (the table is optional).
fn optional<T>(path: PathBuf, read: fn(&Path) -> Result<T>) -> Result<Option<T>> {
    if path.exists() {
        read(&path).map(Some)
    } else {
        Ok(None)
    }
}

/// The run directories of `dir`, in name order so the report does not depend on the
/// order the file system lists them in.
fn run_dirs(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut found = Vec::new();
    if dir.join(SUMMARY_FILE).is_file() {
        found.push((".".to_string(), dir.to_path_buf()));
    }
    let mut subs = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(|e| ReportError::io(dir, e))? {
        let entry = entry.map_err(|e| ReportError::io(dir, e))?;
        let p = entry.path();
        if p.join(SUMMARY_FILE).is_file() {
            subs.insert(entry.file_name().to_string_lossy().into_owned(), p);
        }
    }
    found.extend(subs);
    Ok(found)
}

fn load_run(name: String, dir: &Path) -> Result<Run> {
    let summary = read_summary(&dir.join(SUMMARY_FILE))?;
    let nonempty = |f: fn(&SummaryRow) -> &String| -> BTreeSet<String> {
        summary
            .iter()
            .map(f)
            .filter(|s| !s.is_empty())
            .cloned()
            .collect()
    };
    let run_ids = nonempty(|r| &r.run_id);
    let run_id = if run_ids.is_empty() {
        name.clone()
    } else {
        join(&run_ids)
    };
    Ok(Run {
        sessions: nonempty(|r| &r.session_id),
        models: nonempty(|r| &r.model_version),
        pairs: optional(dir.join(PAIRS_FILE), read_pairs)?,
        pr: optional(dir.join(PR_FILE), read_pr)?,
        trajectory: optional(dir.join(TRAJECTORY_FILE), read_trajectory)?,
        label: String::new(),
        dir: name,
        run_id,
        summary,
    })
}

fn short(id: &str) -> String {
    id.chars().take(12).collect()
}

/// Gives every run a label: its model version, made unique with the run id and then the
/// directory where two runs share it (two runs of one model are the usual A/B case).
fn label_runs(runs: &mut [Run]) {
    let base = |r: &Run| {
        let m = r.model();
        if m.is_empty() {
            short(&r.run_id)
        } else {
            m
        }
    };
    let with_id = |r: &Run| format!("{} · {}", base(r), short(&r.run_id));
    let with_dir = |r: &Run| format!("{} · {}", with_id(r), r.dir);
    for r in runs.iter_mut() {
        r.label = base(r);
    }
    for next in [&with_id as &dyn Fn(&Run) -> String, &with_dir] {
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for r in runs.iter() {
            *counts.entry(r.label.clone()).or_default() += 1;
        }
        for r in runs.iter_mut() {
            if counts.get(&r.label).copied().unwrap_or(0) > 1 {
                r.label = next(r);
            }
        }
    }
}

pub fn load_metrics(path: &Path) -> Result<MetricsDir> {
    check_dir(path, "metrics")?;
    let dirs = run_dirs(path)?;
    if dirs.is_empty() {
        return Err(ReportError::NoRuns {
            path: path.to_path_buf(),
            file: SUMMARY_FILE,
        });
    }
    let mut runs = dirs
        .into_iter()
        .map(|(name, dir)| load_run(name, &dir))
        .collect::<Result<Vec<_>>>()?;
    // Model version first: A/B runs then read in version order, not in run-hash order.
    runs.sort_by_cached_key(|r| (r.model(), r.run_id.clone(), r.dir.clone()));
    label_runs(&mut runs);
    Ok(MetricsDir {
        path: path.to_path_buf(),
        runs,
        manifest: manifest::load(path)?,
    })
}

pub fn load_compare(path: &Path) -> Result<CompareDir> {
    check_dir(path, "compare")?;
    Ok(CompareDir {
        path: path.to_path_buf(),
        summary: read_compare(&path.join(COMPARE_FILE))?,
        regressions: optional(path.join(REGRESSIONS_FILE), read_regressions)?,
        manifest: manifest::load(path)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(dir: &str, id: &str, model: &str) -> Run {
        Run {
            dir: dir.into(),
            run_id: id.into(),
            label: String::new(),
            sessions: BTreeSet::new(),
            models: [model.to_string()]
                .into_iter()
                .filter(|m| !m.is_empty())
                .collect(),
            summary: vec![],
            pairs: None,
            pr: None,
            trajectory: None,
        }
    }

    #[test]
    fn labels_are_unique_and_short() {
        let mut runs = vec![
            run("a", "0123456789abcdef", "yolo-1"),
            run("b", "fedcba9876543210", "yolo-1"),
            run("c", "c0ffee", "yolo-2"),
            run("d", "d00d", ""),
        ];
        label_runs(&mut runs);
        let labels: Vec<&str> = runs.iter().map(|r| r.label.as_str()).collect();
        assert_eq!(
            labels,
            [
                "yolo-1 · 0123456789ab",
                "yolo-1 · fedcba987654",
                "yolo-2",
                "d00d"
            ]
        );
    }
}
