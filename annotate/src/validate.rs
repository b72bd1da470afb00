//! `annotate validate`: checks an annotation layer against its session: the session id, every
//! annotation on an existing frame, boxes inside the image, one class per track id, no track
//! id twice in a frame. (Source files are validated by importing them without writing.)

use crate::import::{collect, Source};
use crate::session_frames::SessionFrames;
use crate::{AnnotateError, Annotations, Problem};
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Check annotations against a session: a layer (GT.mcap), or source files with --format.
#[derive(Debug, Clone, clap::Args)]
pub struct ValidateRequest {
    #[arg(long, value_name = "S.mcap")]
    pub session: PathBuf,
    /// Validate source files of this format instead of an annotation layer.
    #[arg(long)]
    pub format: Option<String>,
    #[arg(long)]
    pub camera: Option<String>,
    #[arg(long, value_name = "MAP.toml")]
    pub classes: Option<PathBuf>,
    #[arg(required = true, value_name = "FILE")]
    pub files: Vec<PathBuf>,
}

/// Every problem found in `req.files` (empty: none). Source files are imported (at 25 fps,
/// unnamed classes as workers) without writing anything; layers are checked with
/// [`check_layer`]. A file that cannot be read at all is an error, not a problem.
///
/// ```no_run
/// use annotate::validate::{run, ValidateRequest};
/// let problems = run(&ValidateRequest {
///     session: "s.mcap".into(),
///     format: None,
///     camera: None,
///     classes: None,
///     files: vec!["s.gt.mcap".into()],
/// })?;
/// for p in &problems {
///     println!("{p}");
/// }
/// # Ok::<(), annotate::AnnotateError>(())
/// ```
pub fn run(req: &ValidateRequest) -> Result<Vec<Problem>, AnnotateError> {
    let session = SessionFrames::read(&req.session)?;
    match &req.format {
        Some(format) => check_sources(req, format, &session),
        None => check_layers(&req.files, &session),
    }
}

/// The problems an import of the request's files in `format` would report.
fn check_sources(
    req: &ValidateRequest,
    format: &str,
    session: &SessionFrames,
) -> Result<Vec<Problem>, AnnotateError> {
    let src = Source {
        format: format.to_string(),
        camera: req.camera.clone(),
        classes: req.classes.clone(),
        homography: None,
        fps: 25.0,
        default_class: "worker".into(),
        files: req.files.clone(),
    };
    match collect(&src, Some(session), &mut Annotations::default()) {
        Ok(()) => Ok(Vec::new()),
        Err(AnnotateError::Problems(p)) => Ok(p),
        Err(e) => Err(e),
    }
}

/// The problems of every layer in `files`, in order.
fn check_layers(files: &[PathBuf], session: &SessionFrames) -> Result<Vec<Problem>, AnnotateError> {
    let mut all = Vec::new();
    for f in files {
        let layer = Annotations::read(f)?;
        all.extend(check_layer(&f.display().to_string(), &layer, session));
    }
    Ok(all)
}

/// The problems of layer `a` (read from `path`) against session `s`.
pub fn check_layer(path: &str, a: &Annotations, s: &SessionFrames) -> Vec<Problem> {
    let mut problems = Vec::new();
    let p = |m: String| Problem {
        file: path.to_string(),
        line: None,
        message: m,
    };
    if a.session_id != s.session_id {
        problems.push(p(format!(
            "refers to session {}, but the session given is {}",
            if a.session_id.is_empty() {
                "(none)"
            } else {
                &a.session_id
            },
            s.session_id
        )));
    }
    let mut classes: BTreeMap<u32, (String, String)> = BTreeMap::new();
    for ((cam, ts), f) in &a.frames {
        let where_ = format!("frame {} of camera {cam} (t = {ts} ns)", f.frame_index);
        let Some(c) = s.cameras.iter().find(|c| &c.name == cam) else {
            problems.push(p(format!("{where_}: the session has no camera {cam}")));
            continue;
        };
        if !c.frames.iter().any(|fr| fr.timestamp_ns == *ts) {
            problems.push(p(format!(
                "{where_}: the session has no frame at this time"
            )));
        }
        let mut seen = BTreeMap::new();
        for o in &f.objects {
            if let Some(b) = &o.r#box {
                let (w, h) = (c.width as f64, c.height as f64);
                if b.x < -0.5
                    || b.y < -0.5
                    || b.x + b.width > w + 0.5
                    || b.y + b.height > h + 0.5
                    || b.width < 0.0
                    || b.height < 0.0
                {
                    problems.push(p(format!(
                        "{where_}: box {:?} of track {} lies outside the {w}x{h} image",
                        [b.x, b.y, b.width, b.height],
                        o.track_id
                    )));
                }
            }
            if o.track_id == 0 {
                continue;
            }
            if seen.insert(o.track_id, ()).is_some() {
                problems.push(p(format!(
                    "{where_}: track id {} appears twice",
                    o.track_id
                )));
            }
            match classes.get(&o.track_id) {
                Some((class, first)) if *class != o.class_name => problems.push(p(format!(
                    "{where_}: track {} is a {} here but a {class} at {first}",
                    o.track_id, o.class_name
                ))),
                Some(_) => {}
                None => {
                    classes.insert(o.track_id, (o.class_name.clone(), where_.clone()));
                }
            }
        }
    }
    problems
}
