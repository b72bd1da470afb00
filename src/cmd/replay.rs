//! `sitecap replay`: re-run a pipeline over archived sessions.

use anyhow::Result;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use replay::batch::{BatchRequest, Watch};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Run a pipeline (detect, track, rectify, localize, proximity, and predict, relate, pose and
/// the force check where the pipeline has them) over sessions into run files.
///
/// Writes DIR/<run-id>.mcap per session: every stage's output per frame on /run/<camera>/...,
/// a Foxglove image overlay on /cam/<camera>/overlay and a ground-plane scene on
/// /run/<camera>/scene, and the run's provenance (run id, session id, the pipeline verbatim
/// and its sha256, every model's name, version and sha256, sitecap version and git commit,
/// ONNX Runtime version, threads). The run id hashes session, pipeline, models and sitecap
/// version, so the same inputs name the same run, and the file is the same byte for byte at
/// any thread count. Sessions run in parallel (RAYON_NUM_THREADS sets the pool; frames of a
/// session are decoded and detected on the same pool). The last line of stdout lists the run
/// files.
#[derive(clap::Args)]
pub struct Args {
    /// Session files to replay.
    #[arg(long = "session", value_name = "S.mcap", required = true, num_args = 1..)]
    sessions: Vec<PathBuf>,
    /// Pipeline configuration (TOML); see examples/pipeline-v1.toml.
    #[arg(long, value_name = "P.toml")]
    pipeline: PathBuf,
    /// Directory for the run files.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// Print one JSON object per run (paths, frames, seconds, frames per second, seconds per
    /// stage) before the last line.
    #[arg(long)]
    json: bool,
    /// Take the tracks (boxes, classes, track ids, world positions) from this annotation
    /// layer of the session instead of detect, track, rectify and localize: to score the
    /// later stages (a predictor, say) alone. One session only.
    #[arg(long, value_name = "GT.mcap")]
    tracks_from: Option<PathBuf>,
    /// The 2D keypoints of the pose stage (`[pose] keypoints = "annotations"`), from this
    /// annotation layer of the session, matched to the run's workers by box overlap. One
    /// session only.
    #[arg(long, value_name = "GT.mcap")]
    keypoints_from: Option<PathBuf>,
    /// Replay only this camera (repeatable); a stored session is then read in place.
    #[arg(long = "camera", value_name = "C")]
    cameras: Vec<String>,
    /// Also push the run files into this store (local directory or s3://; docs/archive.md).
    #[arg(long, value_name = "URI")]
    archive: Option<String>,
}

pub fn default_models() -> PathBuf {
    replay::registry::default_root(Path::new(env!("CARGO_MANIFEST_DIR")))
}

/// A progress bar per session on stderr (hidden when stderr is not a terminal).
struct Bars(MultiProgress);

impl Watch for Bars {
    type Token = ProgressBar;

    fn start(&self, session: &Path) -> ProgressBar {
        let len = std::fs::metadata(session).map(|m| m.len()).unwrap_or(0);
        let bar = self.0.add(ProgressBar::new(len));
        if let Ok(style) = ProgressStyle::with_template(
            "{spinner} replay {msg} [{bar:30}] {bytes}/{total_bytes} {bytes_per_sec} eta {eta}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        let name = session.file_name().unwrap_or_default().to_string_lossy();
        bar.set_message(name.chars().take(16).collect::<String>());
        bar
    }

    fn read(&self, bar: &ProgressBar, bytes: u64) {
        bar.set_position(bytes);
    }

    fn finish(&self, bar: ProgressBar) {
        bar.finish_and_clear();
    }
}

pub fn run(a: Args) -> Result<ExitCode> {
    let mut sink = archive::output::Sink::open(a.archive.as_deref())?;
    let req = BatchRequest {
        sessions: a.sessions,
        pipeline: a.pipeline,
        models: a.models.unwrap_or_else(default_models),
        out_dir: a.out,
        git_commit: env!("SITECAP_GIT_COMMIT").to_string(),
        tracks_from: archive::input::local_opt(a.tracks_from)?,
        keypoints_from: archive::input::local_opt(a.keypoints_from)?,
        cameras: a.cameras,
    };
    let bars = MultiProgress::new();
    if !std::io::stderr().is_terminal() {
        bars.set_draw_target(ProgressDrawTarget::hidden());
    }
    let mut paths = Vec::new();
    let (mut failed, mut total) = (0, 0);
    for r in replay::batch::run(&req, &Bars(bars))? {
        total += 1;
        match r {
            Ok(t) => {
                eprintln!("{}", t.summary());
                if a.json {
                    println!("{}", t.json());
                }
                paths.push(t.run.path.display().to_string());
            }
            Err(e) => {
                eprintln!("error: {:#}", anyhow::Error::from(e));
                failed += 1;
            }
        }
    }
    if failed > 0 {
        anyhow::bail!("{failed} of {total} sessions failed to replay (each is named above)");
    }
    sink.push(&paths)?;
    println!("{}", paths.join(" "));
    Ok(ExitCode::SUCCESS)
}
