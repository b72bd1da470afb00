//! YOLO labels: one `.txt` per image (`class cx cy w h`, normalized to the image size), named
//! like the image. Give label files or folders; class names come from a `data.yaml` (names as
//! a list or map) or `classes.txt` among them or beside the labels.

use super::{at, read_text, ImportContext};
use crate::{Annotations, Problem};
use std::path::{Path, PathBuf};

pub fn import(
    ctx: &ImportContext<'_>,
    inputs: &[PathBuf],
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    let mut labels = Vec::new();
    let mut names_file = None;
    for p in inputs {
        collect(p, &mut labels, &mut names_file);
    }
    labels.sort();
    let Some(names_path) = names_file else {
        problems.push(Problem {
            file: inputs
                .first()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            line: None,
            message: "YOLO class names are needed: give a data.yaml or classes.txt with the labels"
                .into(),
        });
        return;
    };
    let Some(names) = read_names(&names_path, problems) else {
        return;
    };
    let Some((w, h)) = ctx.image_size() else {
        problems.push(Problem {
            file: names_path.display().to_string(),
            line: None,
            message: "YOLO boxes are relative to the image: --session is needed".into(),
        });
        return;
    };
    for file in &labels {
        // The label's own name (`frame.txt`): its extension stands where the image's was.
        let Some(name) = file.file_name().and_then(|s| s.to_str()) else {
            continue;
        };
        let frame = match ctx.frame_named(name) {
            Ok(f) => f,
            Err(m) => {
                problems.push(Problem {
                    file: file.display().to_string(),
                    line: None,
                    message: m,
                });
                continue;
            }
        };
        let Some(text) = read_text(file, problems) else {
            continue;
        };
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            match record(ctx, line, &names, w, h) {
                Ok(obj) => out.frame(&frame.0, frame.1, frame.2).objects.push(obj),
                Err(m) => problems.push(at(file, i + 1, m)),
            }
        }
    }
}

fn collect(p: &Path, labels: &mut Vec<PathBuf>, names: &mut Option<PathBuf>) {
    let file_name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
    if p.is_dir() {
        if let Ok(rd) = std::fs::read_dir(p) {
            let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
            entries.sort();
            for e in entries {
                collect(&e, labels, names);
            }
        }
    } else if file_name == "data.yaml" || file_name == "classes.txt" {
        names.get_or_insert_with(|| p.to_path_buf());
    } else if p.extension().is_some_and(|x| x == "txt") {
        labels.push(p.to_path_buf());
    }
}

/// Class names from data.yaml (`names: [a, b]`, `names: ['a', 'b']` or a `names:` map of
/// `0: a` lines) or classes.txt (one per line).
fn read_names(path: &Path, problems: &mut Vec<Problem>) -> Option<Vec<String>> {
    let text = read_text(path, problems)?;
    let unquote = |s: &str| s.trim().trim_matches(|c| c == '\'' || c == '"').to_string();
    if path.file_name().is_some_and(|n| n == "classes.txt") {
        return Some(
            text.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty())
                .map(str::to_string)
                .collect(),
        );
    }
    let mut names = Vec::new();
    let mut in_map = false;
    for line in text.lines() {
        if let Some(rest) = line.trim_start().strip_prefix("names:") {
            let rest = rest.trim();
            if let Some(list) = rest.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
                return Some(
                    list.split(',')
                        .map(unquote)
                        .filter(|s| !s.is_empty())
                        .collect(),
                );
            }
            in_map = true;
            continue;
        }
        if in_map {
            match line.trim().split_once(':') {
                Some((k, v))
                    if line.starts_with([' ', '\t']) && k.trim().parse::<usize>().is_ok() =>
                {
                    names.push(unquote(v))
                }
                _ if line.trim().starts_with('-') && line.starts_with([' ', '\t']) => {
                    names.push(unquote(line.trim().trim_start_matches('-')))
                }
                _ => in_map = false,
            }
        }
    }
    if names.is_empty() {
        problems.push(Problem {
            file: path.display().to_string(),
            line: None,
            message: "no class names found (expected `names:`)".into(),
        });
        return None;
    }
    Some(names)
}

fn record(
    ctx: &ImportContext<'_>,
    line: &str,
    names: &[String],
    w: f64,
    h: f64,
) -> Result<schemas::proto::DetectedObject, String> {
    let f: Vec<&str> = line.split_whitespace().collect();
    if f.len() != 5 {
        return Err(format!(
            "{} fields; YOLO lines are `class cx cy w h`",
            f.len()
        ));
    }
    let class: usize = f[0]
        .parse()
        .map_err(|_| format!("class {:?} is not an index", f[0]))?;
    let name = names
        .get(class)
        .ok_or_else(|| format!("class {class} is beyond the {} names", names.len()))?;
    let v: Vec<f64> = f[1..]
        .iter()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| format!("{t:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let (bw, bh) = (v[2] * w, v[3] * h);
    ctx.object_from_box(
        [v[0] * w - bw / 2.0, v[1] * h - bh / 2.0, bw, bh],
        name,
        0,
        false,
    )
}
