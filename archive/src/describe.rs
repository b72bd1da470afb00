//! What a stored file says about itself, and nothing else: the catalog is built from this.
//!
//! - a session: its `sitecap` layer record, `/session/info` (site, cameras and their
//!   kinds) and its time range (the summary's statistics);
//! - an annotation layer: `/gt/info` (session, name, source format);
//! - a run: `/run/info` (run id, session, pipeline sha256, models, input layers);
//! - a metrics, compare or report directory: its manifest (kind, inputs, outputs, signer).
//!
//! Files with a summary are read in place (the summary, the metadata record, the chunks
//! holding the info topic); files without one are read front to back.

use crate::layout::Kind;
use crate::remote::{LocalFile, McapIndex, RangeSource, SequentialRead};
use crate::ArchiveError;
use prost::Message;
use schemas::layer::{Layer, LAYER_RECORD};
use schemas::topics::{GT_INFO, RUN_INFO, SESSION_INFO};
use std::path::Path;

/// What a file says, by kind.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Described {
    pub kind: Kind,
    pub session: Option<SessionFacts>,
    pub annotations: Option<AnnotationFacts>,
    pub run: Option<RunFacts>,
    pub dir: Option<DirFacts>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SessionFacts {
    pub site_id: String,
    pub site_name: String,
    pub start_ns: u64,
    pub end_ns: u64,
    /// (camera name, camera kind)
    pub cameras: Vec<(String, String)>,
    pub message_count: u64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AnnotationFacts {
    pub session_id: String,
    pub name: String,
    pub source_format: String,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelFact {
    pub stage: String,
    pub name: String,
    pub version: String,
    pub sha256: String,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunFacts {
    pub run_id: String,
    pub session_id: String,
    pub pipeline_sha256: String,
    pub models: Vec<ModelFact>,
    /// (role, sha256) of the annotation layers the run read.
    pub inputs: Vec<(String, String)>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct InputFact {
    pub role: String,
    pub sha256: String,
    pub note: String,
    pub path: String,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DirFacts {
    /// "metrics", "compare" or "report".
    pub kind: String,
    pub signed: bool,
    pub inputs: Vec<InputFact>,
    /// (path, sha256, bytes)
    pub outputs: Vec<(String, String, u64)>,
}

/// What the three info topics and the layer record hold.
#[derive(Default)]
struct Found {
    layer: Option<String>,
    session_info: Option<Vec<u8>>,
    gt_info: Option<Vec<u8>>,
    run_info: Option<Vec<u8>>,
    start_ns: u64,
    end_ns: u64,
    messages: u64,
}

/// Describes a local MCAP layer file.
pub fn describe_file(path: &Path) -> Result<Described, ArchiveError> {
    describe_source(&LocalFile::open(path)?)
}

/// Describes an MCAP layer file read through `source`, in place when it has a summary.
pub fn describe_source(source: &dyn RangeSource) -> Result<Described, ArchiveError> {
    let found = match McapIndex::open(source)? {
        Some(index) => from_index(source, &index)?,
        None => from_stream(source)?,
    };
    facts(source, found)
}

fn from_index(source: &dyn RangeSource, index: &McapIndex) -> Result<Found, ArchiveError> {
    let mut found = Found::default();
    for record in index.metadata(source, LAYER_RECORD)? {
        found.layer = found.layer.or_else(|| record.get("layer").cloned());
    }
    if let Some(stats) = &index.summary.stats {
        found.start_ns = stats.message_start_time;
        found.end_ns = stats.message_end_time;
        found.messages = stats.message_count;
    }
    index.messages(
        source,
        &[SESSION_INFO, GT_INFO, RUN_INFO],
        |topic, _, data| {
            keep_info(&mut found, topic, data);
            Ok(true)
        },
    )?;
    Ok(found)
}

fn keep_info(found: &mut Found, topic: &str, data: &[u8]) {
    let slot = match topic {
        SESSION_INFO => &mut found.session_info,
        GT_INFO => &mut found.gt_info,
        RUN_INFO => &mut found.run_info,
        _ => return,
    };
    if slot.is_none() {
        *slot = Some(data.to_vec());
    }
}

fn from_stream(source: &dyn RangeSource) -> Result<Found, ArchiveError> {
    use mcap::records::Record;
    use schemas::reader::{scan_data, DataItem, Flow};
    let mut found = Found {
        start_ns: u64::MAX,
        ..Default::default()
    };
    let end = scan_data(SequentialRead::new(source), |item| {
        match item {
            DataItem::Message(m) => {
                found.messages += 1;
                found.start_ns = found.start_ns.min(m.header.log_time);
                found.end_ns = found.end_ns.max(m.header.log_time);
                keep_info(&mut found, m.topic, m.data);
            }
            DataItem::Record(Record::Metadata(m)) if m.name == LAYER_RECORD => {
                found.layer = found
                    .layer
                    .take()
                    .or_else(|| m.metadata.get("layer").cloned());
            }
            DataItem::Record(_) => {}
        }
        Ok::<_, ()>(Flow::Continue)
    });
    if let Ok(Err(e)) = end {
        return Err(ArchiveError::Other(format!("{}: {e}", source.name())));
    }
    if found.messages == 0 {
        found.start_ns = 0;
    }
    Ok(found)
}

fn decode<M: Message + Default>(
    source: &dyn RangeSource,
    topic: &str,
    data: Option<Vec<u8>>,
) -> Result<M, ArchiveError> {
    let data = data.ok_or_else(|| {
        ArchiveError::Other(format!(
            "{}: no {topic} message; the file is not a complete sitecap layer",
            source.name()
        ))
    })?;
    M::decode(data.as_slice()).map_err(|e| {
        ArchiveError::Other(format!("{}: {topic} does not decode: {e}", source.name()))
    })
}

fn facts(source: &dyn RangeSource, found: Found) -> Result<Described, ArchiveError> {
    let not_sitecap = || {
        ArchiveError::Other(format!(
            "{}: not a sitecap session, annotation layer or run (no `{LAYER_RECORD}` metadata record naming its layer); the archive holds only files sitecap wrote",
            source.name()
        ))
    };
    let layer = found
        .layer
        .as_deref()
        .and_then(Layer::parse)
        .ok_or_else(not_sitecap)?;
    let mut d = Described {
        kind: Kind::Session,
        session: None,
        annotations: None,
        run: None,
        dir: None,
    };
    match layer {
        Layer::Session => {
            let info: schemas::proto::SessionInfo =
                decode(source, SESSION_INFO, found.session_info)?;
            d.session = Some(SessionFacts {
                site_id: info.site_id,
                site_name: info.site_name,
                start_ns: found.start_ns,
                end_ns: found.end_ns,
                cameras: info.cameras.into_iter().map(|c| (c.name, c.kind)).collect(),
                message_count: found.messages,
            });
        }
        Layer::Annotations => {
            let info: schemas::proto::AnnotationInfo = decode(source, GT_INFO, found.gt_info)?;
            d.kind = Kind::Annotations;
            d.annotations = Some(AnnotationFacts {
                session_id: info.session_id,
                name: info.name,
                source_format: info.source_format,
            });
        }
        Layer::Run => {
            let info: schemas::proto::RunInfo = decode(source, RUN_INFO, found.run_info)?;
            d.kind = Kind::Run;
            d.run = Some(RunFacts {
                run_id: info.run_id,
                session_id: info.session_id,
                pipeline_sha256: info.pipeline_sha256,
                models: info
                    .models
                    .into_iter()
                    .map(|m| ModelFact {
                        stage: m.stage,
                        name: m.name,
                        version: m.version,
                        sha256: m.sha256,
                    })
                    .collect(),
                inputs: info
                    .inputs
                    .into_iter()
                    .map(|i| (i.role, i.sha256))
                    .collect(),
            });
        }
        Layer::Foreign => return Err(not_sitecap()),
    }
    Ok(d)
}

/// Describes a directory by its manifest.
pub fn describe_manifest(manifest: &audit::Manifest) -> Described {
    Described {
        kind: Kind::Dir,
        session: None,
        annotations: None,
        run: None,
        dir: Some(DirFacts {
            kind: manifest.kind.clone(),
            signed: manifest.public_key.is_some(),
            inputs: manifest
                .inputs
                .iter()
                .map(|i| InputFact {
                    role: i.role.clone(),
                    sha256: i.sha256.clone(),
                    note: i.note.clone(),
                    path: i.path.clone(),
                })
                .collect(),
            outputs: manifest
                .outputs
                .iter()
                .map(|o| (o.path.clone(), o.sha256.clone(), o.bytes))
                .collect(),
        }),
    }
}
