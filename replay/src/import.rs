//! `sitecap models import`: a user's ONNX detector described from the file itself (its
//! graph's tensors and, for Ultralytics exports, the metadata Ultralytics writes) and copied
//! into the registry beside the card that says so. What cannot be described is refused with
//! the tensor named: sitecap runs no model whose outputs it would have to guess at.

use crate::onnx_graph::{self, Graph, Tensor};
use crate::registry::{KeypointsSpec, ModelRef, Registry};
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("{path}: {message}")]
    Model { path: String, message: String },
    #[error("{path}: {message}")]
    Classes { path: String, message: String },
    #[error("{dir} already exists: a registry version is never overwritten; import under another --version")]
    Exists { dir: String },
    #[error("model name {name:?} or version {version:?}: letters, digits, '-', '_' and '.' only")]
    BadName { name: String, version: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// What `import` is asked to do. It is also `sitecap models import`'s options (one
/// declaration, not two; see docs/decisions.md, "A thin program").
#[derive(Debug, Clone, clap::Args)]
pub struct ImportRequest {
    /// The ONNX file.
    pub model: PathBuf,
    #[arg(long)]
    pub name: String,
    #[arg(long)]
    pub version: String,
    /// Class names, one a line, in output order (replacing or standing in for the model's
    /// `names`).
    #[arg(long, value_name = "FILE")]
    pub classes: Option<PathBuf>,
    /// A keypoint model's keypoint order (`coco17`, `h36m17`, or a name of your own);
    /// 17 keypoints are taken as `coco17` (Ultralytics' pose models) when not given.
    #[arg(long, value_name = "ORDER")]
    pub keypoint_order: Option<String>,
}

/// The keypoint orders sitecap knows, with their keypoint counts.
pub const KEYPOINT_ORDERS: [(&str, usize); 2] = [("coco17", 17), ("h36m17", 17)];

/// The decoded output layout of a detector, as its card names it.
pub const LAYOUTS: [&str; 3] = ["yolov8", "yolov5", "end2end"];

/// A card as `import` writes it (the registry reads the fields it needs from it).
#[derive(Debug, Serialize)]
pub struct ImportedCard {
    pub name: String,
    pub version: String,
    pub sha256: String,
    pub task: String,
    pub description: String,
    pub classes: Vec<String>,
    /// Where the class names came from: the model's `names` metadata or a file.
    pub classes_from: String,
    pub precision: String,
    pub size_bytes: u64,
    pub opset: i64,
    pub input: CardInput,
    pub output: CardOutput,
    pub source: CardSource,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<KeypointsSpec>,
}

#[derive(Debug, Serialize)]
pub struct CardInput {
    pub name: String,
    /// N, C, H, W; -1 for a dynamic batch axis; H, W from `imgsz` when the graph leaves them open.
    pub shape: Vec<i64>,
    pub dims: Vec<String>,
    pub dtype: String,
    /// "ultralytics": Ultralytics' LetterBox (square, centred, pad 114, its rounding);
    /// "letterbox": sitecap's own.
    pub preprocess: String,
    pub stride: i64,
}

#[derive(Debug, Serialize)]
pub struct CardOutput {
    pub name: String,
    pub shape: Vec<i64>,
    pub dims: Vec<String>,
    pub dtype: String,
    pub layout: String,
}

#[derive(Debug, Serialize)]
pub struct CardSource {
    pub file: String,
    pub producer: String,
    pub ir_version: i64,
    pub imported_by: String,
    /// The model's metadata properties, verbatim.
    pub metadata: BTreeMap<String, String>,
}

/// Describes the ONNX file at `req.model` (refusing what is not a detector it understands)
/// without touching the registry.
pub fn describe(req: &ImportRequest, bytes: &[u8]) -> Result<ImportedCard, ImportError> {
    let path = req.model.display().to_string();
    let bad = |message: String| ImportError::Model {
        path: path.clone(),
        message,
    };
    let g = onnx_graph::parse(bytes).map_err(bad)?;
    let (classes, classes_from) = class_names(req, &g)?;
    let kpt = keypoint_shape(&g).map_err(bad)?;
    if kpt.is_none() {
        check_task(&g).map_err(bad)?;
    }
    let input = the_input(&g).map_err(bad)?;
    let output = the_output(&g).map_err(bad)?;
    let (h, w) = input_size(&g, input).map_err(bad)?;
    let stride = meta_int(&g, "stride").map_err(bad)?.unwrap_or(32);
    let layout = match kpt {
        Some((k, d)) => pose_layout(&g, output, classes.len(), k, d).map_err(bad)?,
        None => detect_layout(&g, output, classes.len(), &classes_from).map_err(bad)?,
    };
    let keypoints = kpt
        .map(|(k, d)| keypoints_spec(req, k, d))
        .transpose()
        .map_err(bad)?;
    check_anchors(output, layout, h, w, meta_int(&g, "stride").ok().flatten()).map_err(bad)?;
    check_batch(&g, input).map_err(bad)?;
    let ultralytics = g.metadata("imgsz").is_some()
        || g.metadata("author")
            .is_some_and(|a| a.contains("Ultralytics"));
    let batch = input.dims[0].size();
    let classes_len = classes.len() as i64;
    Ok(ImportedCard {
        name: req.name.clone(),
        version: req.version.clone(),
        sha256: hex::encode(Sha256::digest(bytes)),
        task: if keypoints.is_some() {
            "keypoints"
        } else {
            "detect"
        }
        .into(),
        description: format!(
            "imported by `sitecap models import` from {}",
            file_name(&req.model)
        ),
        classes,
        classes_from,
        precision: if input.dtype == "float16" {
            "fp16"
        } else {
            "fp32"
        }
        .into(),
        size_bytes: bytes.len() as u64,
        opset: g.opset,
        input: CardInput {
            name: input.name.clone(),
            shape: vec![if batch == 1 { 1 } else { -1 }, 3, h, w],
            dims: input.dims.iter().map(|d| d.to_string()).collect(),
            dtype: input.dtype.into(),
            preprocess: if ultralytics {
                "ultralytics"
            } else {
                "letterbox"
            }
            .into(),
            stride,
        },
        output: CardOutput {
            name: output.name.clone(),
            shape: resolved_shape(output, layout, classes_len, kpt),
            dims: output.dims.iter().map(|d| d.to_string()).collect(),
            dtype: output.dtype.into(),
            layout: layout.into(),
        },
        source: CardSource {
            file: file_name(&req.model),
            producer: g.producer.clone(),
            ir_version: g.ir_version,
            imported_by: format!("sitecap {}", schemas::SITECAP_VERSION),
            metadata: g.metadata.iter().cloned().collect(),
        },
        keypoints,
    })
}

/// Describes the model and copies it, with its card, into `registry` as
/// `<name>/<version>/`: both are written into a temporary folder beside it and renamed into
/// place at once, so a version is either whole or absent. An existing version is refused.
pub fn import(registry: &Registry, req: &ImportRequest) -> Result<PathBuf, ImportError> {
    let reference: ModelRef = format!("{}@{}", req.name, req.version)
        .parse()
        .map_err(|_| ImportError::BadName {
            name: req.name.clone(),
            version: req.version.clone(),
        })?;
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |source| ImportError::Io { path, source }
    };
    let bytes = std::fs::read(&req.model).map_err(io(&req.model))?;
    let card = describe(req, &bytes)?;
    let parent = registry.root.join(&reference.name);
    let dir = parent.join(&reference.version);
    if dir.exists() {
        return Err(ImportError::Exists {
            dir: dir.display().to_string(),
        });
    }
    std::fs::create_dir_all(&parent).map_err(io(&parent))?;
    let tmp = parent.join(format!(
        ".{}.import-{}",
        reference.version,
        std::process::id()
    ));
    let written = write_version(&tmp, &bytes, &card_text(&card)).and_then(|()| {
        if dir.exists() {
            return Err(ImportError::Exists {
                dir: dir.display().to_string(),
            });
        }
        std::fs::rename(&tmp, &dir).map_err(io(&dir))
    });
    if written.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    written.map(|()| dir)
}

fn write_version(tmp: &Path, model: &[u8], card: &str) -> Result<(), ImportError> {
    let io = |p: PathBuf| {
        move |source| ImportError::Io {
            path: p.display().to_string(),
            source,
        }
    };
    std::fs::create_dir(tmp).map_err(io(tmp.to_path_buf()))?;
    for (name, data) in [("model.onnx", model), ("card.toml", card.as_bytes())] {
        let p = tmp.join(name);
        let f = std::fs::File::create(&p).map_err(io(p.clone()))?;
        std::io::Write::write_all(&mut &f, data).map_err(io(p.clone()))?;
        f.sync_all().map_err(io(p))?;
    }
    Ok(())
}

/// The card's TOML, with a header saying where it came from.
pub fn card_text(card: &ImportedCard) -> String {
    let body = toml::to_string(card).unwrap_or_default();
    format!(
        "# Written by `sitecap models import` from the model itself; see docs/models.md.\n{body}"
    )
}

/// The line `sitecap models import` prints once a model is in, read back from the card the
/// registry now holds (so it says what a replay will load, not what was asked for).
pub fn imported_line(
    registry: &Registry,
    req: &ImportRequest,
) -> Result<String, crate::registry::RegistryError> {
    let reference = ModelRef {
        name: req.name.clone(),
        version: req.version.clone(),
    };
    let (card, _) = registry.card(&reference)?;
    Ok(format!("imported {reference}: {}", summary(&card)))
}

/// One line about an imported card: layout, classes, keypoints, input, preprocessing.
pub fn summary(card: &crate::registry::Card) -> String {
    let keypoints = card
        .keypoints
        .as_ref()
        .map(|k| format!(", {} keypoints ({})", k.count, k.order))
        .unwrap_or_default();
    format!(
        "{} layout, {} classes{keypoints}, input {} {:?}, preprocess {}",
        card.output.layout,
        card.classes.len(),
        card.input.name,
        card.input.shape,
        card.input.preprocess
    )
}

/// A card's TOML as JSON (`sitecap models show --json`).
pub fn card_json(text: &str) -> Result<String, toml::de::Error> {
    let t: toml::Table = toml::from_str(text)?;
    Ok(serde_json::to_string_pretty(&t).unwrap_or_default())
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn class_names(req: &ImportRequest, g: &Graph) -> Result<(Vec<String>, String), ImportError> {
    if let Some(file) = req.classes.as_deref() {
        let path = file.display().to_string();
        let text = std::fs::read_to_string(file).map_err(|source| ImportError::Io {
            path: path.clone(),
            source,
        })?;
        let names: Vec<String> = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(String::from)
            .collect();
        if names.is_empty() {
            return Err(ImportError::Classes {
                path,
                message: "no class names (one a line)".into(),
            });
        }
        return Ok((names, format!("--classes {}", file_name(file))));
    }
    let model = req.model.display().to_string();
    let Some(raw) = g.metadata("names") else {
        return Err(ImportError::Model {
            path: model,
            message: "has no `names` metadata to take class names from; give --classes FILE (one name a line, in output order)".into(),
        });
    };
    let names = parse_names(raw).map_err(|m| ImportError::Model {
        path: model,
        message: format!("metadata `names` {m}"),
    })?;
    Ok((names, "metadata names".into()))
}

/// Ultralytics' `names` metadata: a Python dict repr, `{0: 'person', 1: 'bicycle'}`, whose
/// keys must be 0, 1, … in order.
pub fn parse_names(raw: &str) -> Result<Vec<String>, String> {
    let body = raw
        .trim()
        .strip_prefix('{')
        .and_then(|s| s.strip_suffix('}'))
        .ok_or_else(|| format!("{raw:.60?} is not a {{id: 'name'}} dict"))?;
    let mut names = Vec::new();
    let mut rest = body.trim_start();
    while !rest.is_empty() {
        let (key, after) = rest
            .split_once(':')
            .ok_or_else(|| format!("has no ':' after entry {}", names.len()))?;
        let id: usize = key
            .trim()
            .parse()
            .map_err(|_| format!("key {:?} is not a class id", key.trim()))?;
        if id != names.len() {
            return Err(format!(
                "key {id} is out of order (expected {})",
                names.len()
            ));
        }
        let (name, after) = python_string(after.trim_start())?;
        names.push(name);
        rest = after.trim_start();
        rest = rest.strip_prefix(',').unwrap_or(rest).trim_start();
    }
    if names.is_empty() {
        return Err("is empty".into());
    }
    Ok(names)
}

/// A quoted Python string literal at the start of `s`, and what follows it.
fn python_string(s: &str) -> Result<(String, &str), String> {
    let quote = s
        .chars()
        .next()
        .filter(|c| *c == '\'' || *c == '"')
        .ok_or_else(|| format!("value {:.20?} is not a quoted string", s))?;
    let mut out = String::new();
    let mut chars = s.char_indices().skip(1);
    while let Some((i, c)) = chars.next() {
        match c {
            '\\' => match chars.next() {
                Some((_, 'n')) => out.push('\n'),
                Some((_, 't')) => out.push('\t'),
                Some((_, e)) => out.push(e),
                None => break,
            },
            c if c == quote => return Ok((out, &s[i + 1..])),
            c => out.push(c),
        }
    }
    Err(format!("string {:.20?} is not closed", s))
}

fn meta_int(g: &Graph, key: &str) -> Result<Option<i64>, String> {
    g.metadata(key)
        .map(|v| {
            v.trim()
                .parse::<i64>()
                .map_err(|_| format!("metadata `{key}` {v:?} is not an integer"))
        })
        .transpose()
}

fn check_task(g: &Graph) -> Result<(), String> {
    let out = g
        .outputs
        .first()
        .map(|o| format!("{} {:?}", o.name, o.shape()))
        .unwrap_or_default();
    if let Some(task) = g.metadata("task").filter(|t| *t != "detect") {
        return Err(format!(
            "metadata task {task:?} is not detection (output {out}); sitecap imports detectors"
        ));
    }
    if let Some(k) = g.metadata("kpt_shape") {
        return Err(format!(
            "metadata kpt_shape {k} says it is a keypoint model (output {out}), not a detector"
        ));
    }
    Ok(())
}

/// Ultralytics' `kpt_shape` metadata, `[K, D]` (keypoints, values per keypoint: 2 or 3),
/// which makes a model a keypoint model; a pose task without it is refused.
fn keypoint_shape(g: &Graph) -> Result<Option<(i64, i64)>, String> {
    let Some(raw) = g.metadata("kpt_shape") else {
        return match g.metadata("task") {
            Some("pose") => Err(
                "metadata task \"pose\" has no kpt_shape [keypoints, values] to read its output by"
                    .into(),
            ),
            _ => Ok(None),
        };
    };
    let nums: Vec<i64> = raw
        .trim()
        .trim_start_matches('[')
        .trim_end_matches(']')
        .split(',')
        .map(|s| s.trim().parse::<i64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("metadata kpt_shape {raw:?} is not [keypoints, values]"))?;
    match nums.as_slice() {
        [k, d] if *k > 0 && (*d == 2 || *d == 3) => Ok(Some((*k, *d))),
        _ => Err(format!(
            "metadata kpt_shape {raw:?} is not [keypoints, 2 or 3 values]"
        )),
    }
}

/// A YOLO-pose output, `[1, 4 + C + K*D, N]`: box, class scores, then K keypoints of D
/// values per anchor.
fn pose_layout(g: &Graph, out: &Tensor, c: usize, k: i64, d: i64) -> Result<&'static str, String> {
    let s = out.shape();
    let want = 4 + c as i64 + k * d;
    if s.len() != 3 || !(s[0] == 1 || s[0] < 0) {
        return Err(format!(
            "output {} {} cannot be a keypoint model's: sitecap knows [1, 4+C+K*D, N] (YOLO-pose)",
            out.name,
            dims_text(out)
        ));
    }
    let ultralytics = g
        .metadata("author")
        .is_some_and(|a| a.contains("Ultralytics"));
    if s[1] == want || (s[1] < 0 && ultralytics) {
        return Ok("yolov8-pose");
    }
    let rest = s[1] - 4 - c as i64;
    let fits = if s[1] > 0 && rest > 0 && rest % d == 0 {
        format!(", which fits {} keypoints", rest / d)
    } else {
        String::new()
    };
    Err(format!(
        "output {} {} disagrees with metadata kpt_shape [{k}, {d}] and {c} classes: a YOLO-pose output has 4 + {c} + {k}x{d} = {want} rows{fits}",
        out.name,
        dims_text(out)
    ))
}

/// The card's `[keypoints]`: the order given, or `coco17` for 17 keypoints; a known order
/// must have the model's keypoint count.
fn keypoints_spec(req: &ImportRequest, k: i64, d: i64) -> Result<KeypointsSpec, String> {
    let order = match (&req.keypoint_order, k) {
        (Some(o), _) => o.clone(),
        (None, 17) => "coco17".into(),
        (None, _) => {
            return Err(format!(
                "has {k} keypoints, which is no order sitecap knows; name their order with --keypoint-order"
            ))
        }
    };
    if let Some((_, n)) = KEYPOINT_ORDERS.iter().find(|(o, _)| *o == order) {
        if *n as i64 != k {
            return Err(format!(
                "keypoint order {order} has {n} keypoints, but metadata kpt_shape says {k}"
            ));
        }
    }
    Ok(KeypointsSpec {
        count: k as usize,
        dims: d as usize,
        order,
    })
}

fn the_input(g: &Graph) -> Result<&Tensor, String> {
    let [input] = g.inputs.as_slice() else {
        return Err(format!(
            "has {} inputs ({}); a detector has one image input",
            g.inputs.len(),
            describe_all(&g.inputs)
        ));
    };
    let channels_ok = input.dims.get(1).is_some_and(|d| d.size() == 3);
    if input.dims.len() != 4 || !channels_ok {
        return Err(format!(
            "input {} {} is not an image batch [N, 3, H, W]",
            input.name,
            dims_text(input)
        ));
    }
    if !matches!(input.dtype, "float32" | "float16") {
        return Err(format!(
            "input {} is {}; sitecap feeds float32 or float16 images",
            input.name, input.dtype
        ));
    }
    Ok(input)
}

fn the_output(g: &Graph) -> Result<&Tensor, String> {
    let [output] = g.outputs.as_slice() else {
        return Err(format!(
            "has {} outputs ({}); sitecap knows detectors with one output ([1, 4+C, N], [1, N, 5+C] or [1, K, 6])",
            g.outputs.len(),
            describe_all(&g.outputs)
        ));
    };
    if !matches!(output.dtype, "float32" | "float16") {
        return Err(format!(
            "output {} is {}, not float32 or float16",
            output.name, output.dtype
        ));
    }
    Ok(output)
}

fn describe_all(ts: &[Tensor]) -> String {
    ts.iter()
        .map(|t| format!("{} {}", t.name, dims_text(t)))
        .collect::<Vec<_>>()
        .join(", ")
}

fn dims_text(t: &Tensor) -> String {
    let d: Vec<String> = t.dims.iter().map(|d| d.to_string()).collect();
    format!("[{}]", d.join(", "))
}

/// The input's height and width: the graph's, or `imgsz` where the graph leaves them open;
/// both must agree where both are given.
fn input_size(g: &Graph, input: &Tensor) -> Result<(i64, i64), String> {
    let imgsz = g.metadata("imgsz").map(parse_imgsz).transpose()?;
    let (gh, gw) = (input.dims[2].size(), input.dims[3].size());
    match imgsz {
        Some((h, w)) if (gh > 0 && gh != h) || (gw > 0 && gw != w) => Err(format!(
            "metadata imgsz [{h}, {w}] disagrees with input {} {}",
            input.name,
            dims_text(input)
        )),
        Some(hw) => Ok(hw),
        None if gh > 0 && gw > 0 => Ok((gh, gw)),
        None => Err(format!(
            "input {} {} leaves the image size open and there is no imgsz metadata",
            input.name,
            dims_text(input)
        )),
    }
}

fn parse_imgsz(v: &str) -> Result<(i64, i64), String> {
    let nums: Vec<i64> = v
        .trim()
        .trim_start_matches('[')
        .trim_end_matches(']')
        .split(',')
        .map(|s| s.trim().parse::<i64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("metadata imgsz {v:?} is not [H, W]"))?;
    match nums.as_slice() {
        [s] if *s > 0 => Ok((*s, *s)),
        [h, w] if *h > 0 && *w > 0 => Ok((*h, *w)),
        _ => Err(format!("metadata imgsz {v:?} is not [H, W]")),
    }
}

/// Which of the three layouts the output has, for `c` classes.
fn detect_layout(g: &Graph, out: &Tensor, c: usize, from: &str) -> Result<&'static str, String> {
    let s = out.shape();
    let c = c as i64;
    let known = "[1, 4+C, N] (YOLOv8/YOLO11), [1, N, 5+C] (YOLOv5) or [1, K, 6] (end-to-end)";
    if s.len() != 3 || !(s[0] == 1 || s[0] < 0) {
        return Err(format!(
            "output {} {} cannot be a detector's: sitecap knows {known}",
            out.name,
            dims_text(out)
        ));
    }
    let end2end = g.metadata("end2end").is_some_and(|v| v == "True");
    let (a, b) = (s[1], s[2]);
    if end2end {
        return if b == 6 {
            Ok("end2end")
        } else {
            Err(format!(
                "metadata end2end is True but output {} {} is not [1, K, 6]",
                out.name,
                dims_text(out)
            ))
        };
    }
    if a == 4 + c && (b < 0 || b > a) {
        return Ok("yolov8");
    }
    // Ultralytics' dynamic exports leave even the row axis open (`Concatoutput0_dim_1`); its
    // detection heads (v8, 11, and v5u) all write [batch, 4+C, anchors].
    let ultralytics = g
        .metadata("author")
        .is_some_and(|a| a.contains("Ultralytics"));
    if a < 0 && b < 0 && ultralytics {
        return Ok("yolov8");
    }
    if b == 5 + c && (a < 0 || a > b) {
        return Ok("yolov5");
    }
    if b == 6 && a > 0 && a <= 1000 {
        return Ok("end2end");
    }
    let fits = if a > 4 && (b < 0 || b > a) {
        format!(", which fits {} classes in the YOLOv8 layout", a - 4)
    } else if b > 5 && a > b {
        format!(", which fits {} classes in the YOLOv5 layout", b - 5)
    } else {
        format!("; sitecap knows {known}")
    };
    Err(format!(
        "output {} {} disagrees with the {c} class names ({from}){fits}",
        out.name,
        dims_text(out)
    ))
}

/// The anchor count of a fixed YOLOv8/YOLOv5 output against the input size and stride
/// (levels 8, 16, … up to the stride), when the metadata gives the stride.
fn check_anchors(
    out: &Tensor,
    layout: &str,
    h: i64,
    w: i64,
    stated: Option<i64>,
) -> Result<(), String> {
    let Some(stride) = stated.filter(|s| *s >= 8) else {
        return Ok(());
    };
    if h % stride != 0 || w % stride != 0 {
        return Err(format!(
            "input size {h}x{w} is not a multiple of the metadata stride {stride}"
        ));
    }
    let s = out.shape();
    let n = match layout {
        "yolov8" | "yolov8-pose" => s[2],
        "yolov5" => s[1],
        _ => return Ok(()),
    };
    let mut levels = Vec::new();
    let mut l = 8;
    while l <= stride {
        levels.push(l);
        l *= 2;
    }
    let per_level: i64 = levels.iter().map(|l| (h / l) * (w / l)).sum();
    let want = if layout == "yolov5" {
        3 * per_level
    } else {
        per_level
    };
    if n > 0 && n != want {
        return Err(format!(
            "output {} {} has {n} anchors, but a {h}x{w} input at strides {levels:?} (metadata stride {stride}) gives {want}",
            out.name,
            dims_text(out)
        ));
    }
    Ok(())
}

/// The output's shape with the class axis filled in where the graph leaves it open.
fn resolved_shape(out: &Tensor, layout: &str, c: i64, kpt: Option<(i64, i64)>) -> Vec<i64> {
    let mut s = out.shape();
    match layout {
        "yolov8-pose" if s[1] < 0 => s[1] = 4 + c + kpt.map_or(0, |(k, d)| k * d),
        "yolov8" if s[1] < 0 => s[1] = 4 + c,
        "yolov5" if s[2] < 0 => s[2] = 5 + c,
        _ => {}
    }
    s
}

fn check_batch(g: &Graph, input: &Tensor) -> Result<(), String> {
    let (Ok(Some(batch)), n) = (meta_int(g, "batch"), input.dims[0].size()) else {
        return Ok(());
    };
    if n > 0 && n != batch {
        return Err(format!(
            "metadata batch {batch} disagrees with input {} {}",
            input.name,
            dims_text(input)
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_dict_names_parse() {
        let n = parse_names("{0: 'person', 1: \"it's\", 2: 'a\\'b'}").expect("parses");
        assert_eq!(n, vec!["person", "it's", "a'b"]);
        assert!(parse_names("{1: 'x'}")
            .unwrap_err()
            .contains("out of order"));
        assert!(parse_names("[0, 1]").is_err());
    }

    #[test]
    fn imgsz_parses() {
        assert_eq!(parse_imgsz("[640, 640]"), Ok((640, 640)));
        assert_eq!(parse_imgsz("[384, 640]"), Ok((384, 640)));
        assert!(parse_imgsz("big").is_err());
    }
}
