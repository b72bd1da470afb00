//! `sitecap verify`: re-run a run from its provenance and compare, byte for byte.

use anyhow::{bail, Context, Result};
use prost::Message;
use replay::engine::ReplayOptions;
use replay::pipeline::LoadedPipeline;
use replay::registry::{ModelRef, Registry};
use schemas::proto::RunInfo;
use schemas::reader::{self, Flow};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Re-run a run from its provenance (the same session, pipeline and models) and say whether
/// it reproduces.
///
/// Reads the run's `sitecap.RunInfo`, finds its session (by id: `<session-id>.mcap` beside the
/// run, in the run's parent directory or its subdirectories, or `--session`), checks every
/// model it names is in the registry with the same sha256, replays into a temporary
/// directory and compares: "reproduced bit for bit", or the first message that differs.
/// Exit code 1 when it does not reproduce or cannot be re-run.
#[derive(clap::Args)]
pub struct Args {
    /// The run file to verify.
    #[arg(value_name = "RUN.mcap")]
    run: PathBuf,
    /// The session file (default: found by its id near the run).
    #[arg(long, value_name = "S.mcap")]
    session: Option<PathBuf>,
    /// Model registry (default: models/ of the sitecap checkout).
    #[arg(long, value_name = "DIR")]
    models: Option<PathBuf>,
    /// The annotation layer the run took its tracks from (default: found by its recorded
    /// file name near the run or the session, and checked against its recorded sha256).
    #[arg(long, value_name = "GT.mcap")]
    tracks_from: Option<PathBuf>,
    /// The annotation layer the run took its 2D keypoints from (found likewise).
    #[arg(long, value_name = "GT.mcap")]
    keypoints_from: Option<PathBuf>,
}

/// The run's `sitecap.RunInfo` (its provenance).
pub fn run_info(path: &Path) -> Result<RunInfo> {
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let mut info = None;
    let end = reader::scan(file, |_, rec| {
        match rec {
            mcap::records::Record::Channel(c) => {
                channels.insert(c.id, c.topic.clone());
            }
            mcap::records::Record::Message { header, data }
                if channels.get(&header.channel_id).map(String::as_str)
                    == Some(schemas::topics::RUN_INFO) =>
            {
                info = Some(RunInfo::decode(&data[..]).map_err(|e| {
                    anyhow::anyhow!("{}: unreadable /run/info: {e}", path.display())
                })?);
                return Ok::<_, anyhow::Error>(Flow::Stop);
            }
            _ => {}
        }
        Ok(Flow::Continue)
    })?;
    if info.is_none() {
        end.map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    }
    info.ok_or_else(|| {
        anyhow::anyhow!(
            "{} has no /run/info record: it is not a sitecap run file",
            path.display()
        )
    })
}

/// `<session-id>.mcap` beside the run, in its parent, or in the parent's subdirectories.
fn find_session(run: &Path, id: &str) -> Option<PathBuf> {
    find_near(run, &format!("{id}.mcap"))
}

/// A file called `name` beside `near`, in its parent, or in the parent's subdirectories.
fn find_near(near: &Path, name: &str) -> Option<PathBuf> {
    let run = std::fs::canonicalize(near).ok()?;
    let here = run.parent().unwrap_or(Path::new("."));
    let parent = here.parent().unwrap_or(Path::new(".."));
    let mut dirs = vec![here.to_path_buf(), parent.to_path_buf()];
    if let Ok(rd) = std::fs::read_dir(parent) {
        let mut subs: Vec<PathBuf> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect();
        subs.sort();
        dirs.extend(subs);
    }
    dirs.into_iter().map(|d| d.join(name)).find(|p| p.is_file())
}

/// The annotation layer the run read in `role`: the one given, or the recorded file name
/// near the run or the session; its sha256 must be the recorded one.
fn input_layer(
    info: &RunInfo,
    role: &str,
    given: Option<PathBuf>,
    run: &Path,
    session: &Path,
) -> Result<Option<PathBuf>> {
    let Some(rec) = info.inputs.iter().find(|i| i.role == role) else {
        if given.is_some() {
            bail!("--{role}-from is given, but the run read no {role} from an annotation layer");
        }
        return Ok(None);
    };
    let path = given
        .or_else(|| find_near(run, &rec.path))
        .or_else(|| find_near(session, &rec.path))
        .ok_or_else(|| {
            anyhow::anyhow!(
                "the run took its {role} from annotation layer {} (sha256 {}), which is not near the run or the session; give it with --{role}-from",
                rec.path,
                rec.sha256
            )
        })?;
    let actual = schemas::writer::sha256_file(&path)
        .with_context(|| format!("reading {}", path.display()))?;
    if actual != rec.sha256 {
        bail!(
            "{} has sha256 {actual}, but the run read its {role} from a layer with sha256 {}",
            path.display(),
            rec.sha256
        );
    }
    Ok(Some(path))
}

/// Every model the provenance names must be in the registry, with the recorded sha256.
fn check_models(info: &RunInfo, registry: &Registry) -> Result<()> {
    for m in &info.models {
        let r: ModelRef = format!("{}@{}", m.name, m.version).parse()?;
        let located = registry.locate(&r).with_context(|| {
            format!(
                "the run's provenance names model {r} (stage {}, sha256 {}), which the registry {} cannot provide; cannot reproduce the run, stopping",
                m.stage,
                m.sha256,
                registry.root.display()
            )
        })?;
        if located.card.sha256 != m.sha256 {
            bail!(
                "model {r} in the registry has sha256 {}, but the run used {}: a different model under the same version; cannot reproduce the run, stopping",
                located.card.sha256,
                m.sha256
            );
        }
    }
    Ok(())
}

pub fn run(a: Args) -> Result<ExitCode> {
    let info = run_info(&a.run)?;
    let session = match a.session {
        Some(s) => s,
        None => find_session(&a.run, &info.session_id).ok_or_else(|| {
            anyhow::anyhow!(
                "session {} of run {} is not beside the run or in its parent directories; give it with --session",
                info.session_id,
                a.run.display()
            )
        })?,
    };
    let actual = schemas::writer::sha256_file(&session)
        .with_context(|| format!("reading {}", session.display()))?;
    if actual != info.session_id {
        bail!(
            "{} is session {actual}, but the run is of session {}",
            session.display(),
            info.session_id
        );
    }
    let registry = Registry::new(a.models.unwrap_or_else(super::replay::default_models));
    check_models(&info, &registry)?;
    let tmp = tempfile::tempdir().context("creating a temporary directory")?;
    let pipeline_path = tmp.path().join("pipeline.toml");
    std::fs::write(&pipeline_path, &info.pipeline_toml)
        .with_context(|| format!("writing {}", pipeline_path.display()))?;
    let pipeline = LoadedPipeline::load(&pipeline_path)?;
    let opts = ReplayOptions {
        git_commit: env!("SITECAP_GIT_COMMIT").to_string(),
        progress: None,
        tracks_from: input_layer(&info, "tracks", a.tracks_from, &a.run, &session)?,
        keypoints_from: input_layer(&info, "keypoints", a.keypoints_from, &a.run, &session)?,
    };
    let again = replay::engine::replay(
        &session,
        &pipeline,
        &registry,
        &tmp.path().join("run"),
        &opts,
    )?;
    let (want, got) = (std::fs::read(&a.run)?, std::fs::read(&again.path)?);
    if want == got {
        println!(
            "reproduced bit for bit: run {} of session {} ({} frames)",
            info.run_id, info.session_id, again.frames
        );
        return Ok(ExitCode::SUCCESS);
    }
    bail!(
        "not reproduced: run {} differs from its re-run: {}",
        info.run_id,
        first_difference(&want, &got)?
    )
}

/// The leading `FrameRef frame = 1` every per-frame sitecap message has (other fields skipped).
#[derive(Clone, PartialEq, prost::Message)]
struct FrameOnly {
    #[prost(message, optional, tag = "1")]
    frame: Option<schemas::proto::FrameRef>,
}

/// "frame N of camera C" where the message is a per-frame record.
fn frame_of(m: &mcap::Message) -> String {
    let is_sitecap = m
        .channel
        .schema
        .as_ref()
        .is_some_and(|s| s.name.starts_with("sitecap."));
    match FrameOnly::decode(&m.data[..]).ok().and_then(|f| f.frame) {
        Some(f) if is_sitecap => format!(" (frame {} of camera {})", f.frame_index, f.camera),
        _ => String::new(),
    }
}

/// The first message (or metadata record) where two run files differ.
fn first_difference(a: &[u8], b: &[u8]) -> Result<String> {
    let topic = |m: &mcap::Message| m.channel.topic.clone();
    let (mut ia, mut ib) = (mcap::MessageStream::new(a)?, mcap::MessageStream::new(b)?);
    let mut n = 0u64;
    loop {
        match (ia.next().transpose()?, ib.next().transpose()?) {
            (None, None) => break,
            (Some(x), None) => {
                return Ok(format!(
                    "the re-run ends before message {n} ({} at {} ns)",
                    topic(&x),
                    x.log_time
                ))
            }
            (None, Some(y)) => {
                return Ok(format!(
                    "the re-run has more messages from message {n} ({} at {} ns)",
                    topic(&y),
                    y.log_time
                ))
            }
            (Some(x), Some(y)) => {
                if topic(&x) != topic(&y) || x.log_time != y.log_time || x.data != y.data {
                    return Ok(format!(
                        "message {n}: {} at {} ns{} in the run, {} at {} ns in the re-run{}",
                        topic(&x),
                        x.log_time,
                        frame_of(&x),
                        topic(&y),
                        y.log_time,
                        if x.data != y.data {
                            " (contents differ)"
                        } else {
                            ""
                        }
                    ));
                }
            }
        }
        n += 1;
    }
    let meta = |bytes: &[u8]| -> Result<BTreeMap<String, BTreeMap<String, String>>> {
        let s = mcap::Summary::read(bytes)?;
        let mut out = BTreeMap::new();
        if let Some(s) = s {
            for idx in &s.metadata_indexes {
                let m = mcap::read::metadata(bytes, idx)?;
                out.insert(m.name, m.metadata);
            }
        }
        Ok(out)
    };
    let (ma, mb) = (meta(a)?, meta(b)?);
    for (name, kv) in &ma {
        let other = mb.get(name).cloned().unwrap_or_default();
        for (k, v) in kv {
            if other.get(k) != Some(v) {
                return Ok(format!(
                    "every message is identical; metadata {name}.{k} is {v:?} in the run, {:?} in the re-run",
                    other.get(k).cloned().unwrap_or_default()
                ));
            }
        }
    }
    Ok("every message and metadata record is identical, but the files' bytes differ (layout or compression)".into())
}

/// What an auditor needs to know of a run beside its file's hash: its session, pipeline and
/// models with their sha256, and the binary that made it.
pub fn run_note(run: &annotate::Annotations) -> String {
    // Run layers written by other tools may lack the record; their hash still stands.
    let Some(i) = &run.run_info else {
        return "a run layer without a /run/info provenance record".into();
    };
    let models: Vec<String> = i
        .models
        .iter()
        .map(|m| format!("{}@{} sha256 {}", m.name, m.version, m.sha256))
        .collect();
    format!(
        "run {} of session {}; pipeline sha256 {}; models {}; sitecap {} commit {}",
        i.run_id,
        i.session_id,
        i.pipeline_sha256,
        models.join(", "),
        i.sitecap_version,
        if i.git_commit.is_empty() {
            "unknown"
        } else {
            &i.git_commit
        }
    )
}
