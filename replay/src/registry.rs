//! The model registry: `models/<name>/<version>/{model.onnx, card.toml}`. Pipelines name
//! models as `name@version`; the card states the model's contract (input and output names
//! and shapes, layout, classes) and its sha256, which is checked before the model is used.

use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    #[error("model reference {0:?} is not name@version (e.g. detector@v1)")]
    BadReference(String),
    #[error("model {reference} is not in {root} (available: {available})")]
    Missing {
        reference: String,
        root: String,
        available: String,
    },
    #[error("model card {path}: {message}")]
    Card { path: String, message: String },
    #[error("model {path}: its sha256 is {actual} but its card says {expected}; the file changed since the card was written")]
    Sha {
        path: String,
        actual: String,
        expected: String,
    },
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
}

/// `name@version`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelRef {
    pub name: String,
    pub version: String,
}

impl std::str::FromStr for ModelRef {
    type Err = RegistryError;
    fn from_str(s: &str) -> Result<Self, RegistryError> {
        let ok = |p: &str| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        };
        match s.split_once('@') {
            Some((n, v)) if ok(n) && ok(v) => Ok(ModelRef {
                name: n.into(),
                version: v.into(),
            }),
            _ => Err(RegistryError::BadReference(s.into())),
        }
    }
}

impl std::fmt::Display for ModelRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}@{}", self.name, self.version)
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<i64>,
    #[serde(default)]
    pub layout: String,
    /// `float32` (also when unset) or `float16`.
    #[serde(default)]
    pub dtype: String,
    /// The input's preprocessing: `ultralytics` (Ultralytics' LetterBox and its
    /// post-processing) or, when unset, sitecap's own letterbox.
    #[serde(default)]
    pub preprocess: String,
    /// A lifter's input keypoint order (`coco17`, `h36m17`); unset: Human3.6M-17, as
    /// `pose@v1` takes.
    #[serde(default)]
    pub keypoints: String,
}

/// A keypoint model's keypoints (the card's `[keypoints]`): how many per person, values per
/// keypoint (x, y and a visibility score: 3), and their order by name.
#[derive(Debug, Clone, Deserialize, serde::Serialize, PartialEq, Eq)]
pub struct KeypointsSpec {
    pub count: usize,
    pub dims: usize,
    pub order: String,
}

/// The parts of a card sitecap relies on; cards may say more (training, validation).
#[derive(Debug, Clone, Deserialize)]
pub struct Card {
    pub name: String,
    pub version: String,
    pub sha256: String,
    pub task: String,
    pub input: TensorSpec,
    pub output: TensorSpec,
    #[serde(default)]
    pub classes: Vec<String>,
    /// Where the model came from, for imported models (`sitecap models import`).
    #[serde(default)]
    pub source: Option<toml::Table>,
    /// A keypoint model's keypoints (`task = "keypoints"`).
    #[serde(default)]
    pub keypoints: Option<KeypointsSpec>,
}

/// One registry entry as `sitecap models ls` lists it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Entry {
    pub reference: String,
    pub task: String,
    pub classes: usize,
    pub layout: String,
    pub input: Vec<i64>,
    pub sha256: String,
    pub imported: bool,
}

/// A model found in the registry, its card checked against the file.
#[derive(Debug, Clone)]
pub struct Located {
    pub reference: ModelRef,
    pub model_path: PathBuf,
    pub card_path: PathBuf,
    pub card: Card,
    pub card_text: String,
}

/// The registry a command uses when none is named: `models/` of the working directory when
/// there is one, else `models/` of the sitecap checkout at `checkout`.
pub fn default_root(checkout: &Path) -> PathBuf {
    let cwd = PathBuf::from("models");
    if cwd.is_dir() {
        return cwd;
    }
    checkout.join("models")
}

pub struct Registry {
    pub root: PathBuf,
}

impl std::fmt::Display for Entry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:<24} {:<7} {:<8} {:>3} classes  input {:?}  sha256 {:.12}{}",
            self.reference,
            self.task,
            self.layout,
            self.classes,
            self.input,
            self.sha256,
            if self.imported { "  (imported)" } else { "" }
        )
    }
}

impl Registry {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Registry { root: root.into() }
    }

    /// Every `name@version` with a card, sorted.
    pub fn available(&self) -> Vec<String> {
        let mut out = Vec::new();
        for n in std::fs::read_dir(&self.root)
            .into_iter()
            .flatten()
            .flatten()
        {
            for v in std::fs::read_dir(n.path()).into_iter().flatten().flatten() {
                if v.path().join("card.toml").is_file() {
                    out.push(format!(
                        "{}@{}",
                        n.file_name().to_string_lossy(),
                        v.file_name().to_string_lossy()
                    ));
                }
            }
        }
        out.sort();
        out
    }

    /// Every model with a readable card, sorted; cards that do not parse are listed by the
    /// error (the file and why) rather than hidden.
    pub fn entries(&self) -> Vec<Result<Entry, RegistryError>> {
        self.available()
            .iter()
            .filter_map(|r| r.parse::<ModelRef>().ok())
            .map(|r| {
                let (card, _) = self.card(&r)?;
                Ok(Entry {
                    reference: r.to_string(),
                    task: card.task,
                    classes: card.classes.len(),
                    layout: card.output.layout,
                    input: card.input.shape,
                    sha256: card.sha256,
                    imported: card.source.is_some(),
                })
            })
            .collect()
    }

    /// A model's card, parsed, and its text (without checking the model file).
    pub fn card(&self, r: &ModelRef) -> Result<(Card, String), RegistryError> {
        let card_path = self.root.join(&r.name).join(&r.version).join("card.toml");
        if !card_path.is_file() {
            return Err(self.missing(r));
        }
        let card_text =
            std::fs::read_to_string(&card_path).map_err(|source| RegistryError::Read {
                path: card_path.display().to_string(),
                source,
            })?;
        let card: Card = toml::from_str(&card_text).map_err(|e| RegistryError::Card {
            path: card_path.display().to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        Ok((card, card_text))
    }

    fn missing(&self, r: &ModelRef) -> RegistryError {
        let available = self.available();
        RegistryError::Missing {
            reference: r.to_string(),
            root: self.root.display().to_string(),
            available: if available.is_empty() {
                "none".into()
            } else {
                available.join(", ")
            },
        }
    }

    /// Finds a model, parses its card, and checks the file's sha256 against it.
    pub fn locate(&self, r: &ModelRef) -> Result<Located, RegistryError> {
        let dir = self.root.join(&r.name).join(&r.version);
        let (model_path, card_path) = (dir.join("model.onnx"), dir.join("card.toml"));
        if !model_path.is_file() {
            return Err(self.missing(r));
        }
        let (card, card_text) = self.card(r)?;
        if card.name != r.name || card.version != r.version {
            return Err(RegistryError::Card {
                path: card_path.display().to_string(),
                message: format!("describes {}@{}, not {r}", card.name, card.version),
            });
        }
        let actual = sha256_of(&model_path)?;
        if !actual.eq_ignore_ascii_case(&card.sha256) {
            return Err(RegistryError::Sha {
                path: model_path.display().to_string(),
                actual,
                expected: card.sha256.clone(),
            });
        }
        Ok(Located {
            reference: r.clone(),
            model_path,
            card_path,
            card,
            card_text,
        })
    }
}

fn sha256_of(path: &Path) -> Result<String, RegistryError> {
    schemas::writer::sha256_file(path).map_err(|source| RegistryError::Read {
        path: path.display().to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::{Digest, Sha256};

    fn card(sha: &str) -> String {
        format!("name = \"det\"\nversion = \"v1\"\nsha256 = \"{sha}\"\ntask = \"detect\"\nclasses = [\"a\", \"b\"]\n[input]\nname = \"images\"\nshape = [1, 3, 384, 640]\n[output]\nname = \"output0\"\nshape = [1, 6, -1]\nlayout = \"yolov8\"\n[training]\nseed = 1\n")
    }

    #[test]
    fn references_parse() {
        assert_eq!(
            "detector@v1".parse::<ModelRef>().expect("ok"),
            ModelRef {
                name: "detector".into(),
                version: "v1".into()
            }
        );
        assert!("detector".parse::<ModelRef>().is_err());
        assert!("../x@v1".parse::<ModelRef>().is_err(), "no path tricks");
    }

    #[test]
    fn cards_are_checked_against_their_files() {
        let tmp = tempfile::tempdir().expect("tmp");
        let dir = tmp.path().join("det/v1");
        std::fs::create_dir_all(&dir).expect("mkdir");
        std::fs::write(dir.join("model.onnx"), b"not really a model").expect("write");
        let sha = hex::encode(Sha256::digest(b"not really a model"));
        std::fs::write(dir.join("card.toml"), card(&sha)).expect("write");
        let reg = Registry::new(tmp.path());
        let m = reg.locate(&"det@v1".parse().expect("ref")).expect("found");
        assert_eq!(m.card.output.layout, "yolov8");
        std::fs::write(dir.join("card.toml"), card(&"0".repeat(64))).expect("write");
        let e = reg
            .locate(&"det@v1".parse().expect("ref"))
            .expect_err("sha differs")
            .to_string();
        assert!(e.contains(&sha) && e.contains("card says"), "{e}");
        let e = reg
            .locate(&"det@v9".parse().expect("ref"))
            .expect_err("absent")
            .to_string();
        assert!(
            e.contains("det@v9") && e.contains("available: det@v1"),
            "{e}"
        );
    }
}
