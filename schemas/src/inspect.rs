//! `sitecap inspect`: what a file is and what it holds, from one streaming pass.

use crate::layer::{Layer, LAYER_RECORD};
use crate::reader::{self, Flow, ScanError};
use mcap::records::Record;
use serde::Serialize;
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, Read};
use std::path::Path;

#[derive(Debug, Serialize)]
pub struct TopicReport {
    pub topic: String,
    pub channel_id: u16,
    pub schema: String,
    pub schema_encoding: String,
    pub encoding: String,
    pub message_count: u64,
    pub first_ns: Option<u64>,
    pub last_ns: Option<u64>,
    /// Messages per second between the first and last message.
    pub rate_hz: Option<f64>,
    pub bytes: u64,
}

#[derive(Debug, Serialize)]
pub struct AttachmentReport {
    pub name: String,
    pub media_type: String,
    pub log_time: u64,
    pub bytes: u64,
}

#[derive(Debug, Serialize)]
pub struct MetadataReport {
    pub name: String,
    pub entries: BTreeMap<String, String>,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub path: String,
    pub layer: Layer,
    /// For a session, its own content hash; for derived layers, the session they refer to.
    pub session_id: Option<String>,
    pub file_sha256: String,
    pub file_bytes: u64,
    pub profile: String,
    pub library: String,
    pub message_count: u64,
    pub schema_count: usize,
    pub channel_count: usize,
    pub attachment_count: usize,
    pub metadata_count: usize,
    pub chunk_count: u64,
    pub chunk_compressed_bytes: u64,
    pub chunk_uncompressed_bytes: u64,
    /// Uncompressed over compressed chunk bytes (1 when nothing is compressed).
    pub compression_ratio: f64,
    pub compression: BTreeMap<String, u64>,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub duration_s: f64,
    pub has_summary: bool,
    /// Whether the summary's statistics agree with what the scan counted (None without one).
    pub statistics_match: Option<bool>,
    pub topics: Vec<TopicReport>,
    pub attachments: Vec<AttachmentReport>,
    pub metadata: Vec<MetadataReport>,
    /// Each camera's archived video stream (sessions from video files only).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub videos: Vec<VideoReport>,
    /// Warnings that do not make the file unreadable.
    pub warnings: Vec<String>,
}

/// A camera's video as ingest recorded it (`sitecap.video.<camera>` metadata).
#[derive(Debug, Serialize)]
pub struct VideoReport {
    pub camera: String,
    /// "passthrough", "mjpeg-passthrough" or "reencoded".
    pub stored: String,
    pub codec: String,
    pub profile: String,
    pub width: u32,
    pub height: u32,
    pub frames: u64,
    pub keyframes: u64,
    /// The longest group of pictures, in frames.
    pub gop_max: u64,
    pub bitrate_bps: Option<u64>,
    pub container: String,
    /// The source's audio tracks, which sessions do not archive.
    pub audio: String,
    /// What a truncated source lost, if it was.
    pub truncated: Option<String>,
}

fn video_reports(metadata: &[MetadataReport]) -> Vec<VideoReport> {
    let num = |m: &BTreeMap<String, String>, k: &str| m.get(k).and_then(|v| v.parse().ok());
    metadata
        .iter()
        .filter_map(|m| {
            let camera = m.name.strip_prefix("sitecap.video.")?;
            let e = &m.entries;
            let text = |k: &str| e.get(k).cloned().unwrap_or_default();
            Some(VideoReport {
                camera: camera.to_string(),
                stored: text("stored"),
                codec: text("codec"),
                profile: text("profile"),
                width: num(e, "width").unwrap_or(0) as u32,
                height: num(e, "height").unwrap_or(0) as u32,
                frames: num(e, "frames").unwrap_or(0),
                keyframes: num(e, "keyframe_count").unwrap_or(0),
                gop_max: num(e, "gop_max").unwrap_or(0),
                bitrate_bps: num(e, "bitrate_bps"),
                container: text("container"),
                audio: text("audio"),
                truncated: e.get("truncated").cloned(),
            })
        })
        .collect()
}

#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error("cannot open {path}: {source}")]
    Open { path: String, source: io::Error },
    #[error("{path}: {error}")]
    Corrupt { path: String, error: ScanError },
}

/// Hashes the bytes as the scanner pulls them.
struct HashingRead<R> {
    inner: R,
    hasher: Sha256,
}

impl<R: Read> Read for HashingRead<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.hasher.update(&buf[..n]);
        Ok(n)
    }
}

#[derive(Default)]
struct Tally {
    schemas: BTreeMap<u16, (String, String)>,
    channels: BTreeMap<u16, (String, String, u16)>,
    per_channel: BTreeMap<u16, (u64, u64, u64, u64)>,
    messages: u64,
    attachments: Vec<AttachmentReport>,
    metadata: Vec<MetadataReport>,
    chunks: u64,
    compressed: u64,
    uncompressed: u64,
    compression: BTreeMap<String, u64>,
    header: Option<(String, String)>,
    statistics: Option<mcap::records::Statistics>,
    summary_seen: bool,
}

impl Tally {
    fn visit(&mut self, pos: reader::RecordPos, rec: &Record<'_>) {
        match rec {
            Record::Header(h) => self.header = Some((h.profile.clone(), h.library.clone())),
            Record::Schema { header, .. } => {
                self.schemas
                    .entry(header.id)
                    .or_insert((header.name.clone(), header.encoding.clone()));
            }
            Record::Channel(c) => {
                self.channels.entry(c.id).or_insert((
                    c.topic.clone(),
                    c.message_encoding.clone(),
                    c.schema_id,
                ));
            }
            Record::Message { header, data } if !pos.in_summary => {
                self.messages += 1;
                let e = self
                    .per_channel
                    .entry(header.channel_id)
                    .or_insert((0, u64::MAX, 0, 0));
                e.0 += 1;
                e.1 = e.1.min(header.log_time);
                e.2 = e.2.max(header.log_time);
                e.3 += data.len() as u64;
            }
            Record::Chunk { header, data } => {
                self.chunks += 1;
                self.compressed += data.len() as u64;
                self.uncompressed += header.uncompressed_size;
                let name = if header.compression.is_empty() {
                    "none"
                } else {
                    header.compression.as_str()
                };
                *self.compression.entry(name.to_string()).or_insert(0) += 1;
            }
            Record::Attachment { header, data, .. } if !pos.in_summary => {
                self.attachments.push(AttachmentReport {
                    name: header.name.clone(),
                    media_type: header.media_type.clone(),
                    log_time: header.log_time,
                    bytes: data.len() as u64,
                })
            }
            Record::Metadata(m) if !pos.in_summary => self.metadata.push(MetadataReport {
                name: m.name.clone(),
                entries: m.metadata.clone(),
            }),
            Record::Statistics(s) => self.statistics = Some(s.clone()),
            _ => {}
        }
        if pos.in_summary {
            self.summary_seen = true;
        }
    }
}

/// Scans `path` once and reports on it. Never panics on bad input: a damaged file gives
/// an error naming the offset and the record.
pub fn inspect(path: &Path) -> Result<Report, InspectError> {
    let display = path.display().to_string();
    let file = File::open(path).map_err(|source| InspectError::Open {
        path: display.clone(),
        source,
    })?;
    let mut src = HashingRead {
        inner: file,
        hasher: Sha256::new(),
    };
    let mut tally = Tally::default();
    let end = reader::scan(&mut src, |pos, rec| {
        tally.visit(pos, rec);
        Ok::<_, std::convert::Infallible>(Flow::Continue)
    });
    let end = match end {
        Ok(r) => r,
        Err(never) => match never {},
    };
    let end = end.map_err(|error| InspectError::Corrupt {
        path: display.clone(),
        error,
    })?;
    // Trailing bytes after the closing magic are not part of the file's content hash.
    let sha = hex::encode(src.hasher.finalize());
    Ok(build_report(display, path, sha, end.bytes, tally))
}

fn build_report(display: String, path: &Path, sha: String, bytes: u64, t: Tally) -> Report {
    let mut warnings = Vec::new();
    let (layer, session_id) = layer_of(&t.metadata, &sha);
    if layer == Layer::Session {
        let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        if stem != sha {
            warnings.push(format!(
                "session files are named by their sha256; this one's content hash is {sha} but its name is {stem:?} (renamed, or modified since ingest)"
            ));
        }
    }
    let topics = topic_reports(&t);
    let start_ns = topics.iter().filter_map(|t| t.first_ns).min();
    let end_ns = topics.iter().filter_map(|t| t.last_ns).max();
    let statistics_match = t.statistics.as_ref().map(|s| {
        s.message_count == t.messages
            && s.channel_count as usize == t.channels.len()
            && s.attachment_count as usize == t.attachments.len()
            && s.metadata_count as usize == t.metadata.len()
    });
    if statistics_match == Some(false) {
        warnings.push("the summary's statistics disagree with the records in the file".into());
    }
    let (profile, library) = t.header.clone().unwrap_or_default();
    Report {
        path: display,
        layer,
        session_id,
        file_sha256: sha,
        file_bytes: bytes,
        profile,
        library,
        message_count: t.messages,
        schema_count: t.schemas.len(),
        channel_count: t.channels.len(),
        attachment_count: t.attachments.len(),
        metadata_count: t.metadata.len(),
        chunk_count: t.chunks,
        chunk_compressed_bytes: t.compressed,
        chunk_uncompressed_bytes: t.uncompressed,
        compression_ratio: if t.compressed > 0 {
            t.uncompressed as f64 / t.compressed as f64
        } else {
            1.0
        },
        compression: t.compression,
        start_ns,
        end_ns,
        duration_s: match (start_ns, end_ns) {
            (Some(a), Some(b)) => (b - a) as f64 / 1e9,
            _ => 0.0,
        },
        has_summary: t.summary_seen,
        statistics_match,
        topics,
        attachments: t.attachments,
        videos: video_reports(&t.metadata),
        metadata: t.metadata,
        warnings,
    }
}

fn layer_of(metadata: &[MetadataReport], sha: &str) -> (Layer, Option<String>) {
    let Some(rec) = metadata.iter().find(|m| m.name == LAYER_RECORD) else {
        return (Layer::Foreign, None);
    };
    match rec.entries.get("layer").and_then(|l| Layer::parse(l)) {
        Some(Layer::Session) => (Layer::Session, Some(sha.to_string())),
        Some(l) => (l, rec.entries.get("session_id").cloned()),
        None => (Layer::Foreign, None),
    }
}

fn topic_reports(t: &Tally) -> Vec<TopicReport> {
    let mut out: Vec<TopicReport> = t
        .channels
        .iter()
        .map(|(id, (topic, encoding, schema_id))| {
            let (schema, schema_encoding) = t.schemas.get(schema_id).cloned().unwrap_or_default();
            let (n, first, last, bytes) = t.per_channel.get(id).copied().unwrap_or((0, 0, 0, 0));
            let (first_ns, last_ns) = if n > 0 {
                (Some(first), Some(last))
            } else {
                (None, None)
            };
            let rate_hz =
                (n > 1 && last > first).then(|| (n - 1) as f64 / ((last - first) as f64 / 1e9));
            TopicReport {
                topic: topic.clone(),
                channel_id: *id,
                schema,
                schema_encoding,
                encoding: encoding.clone(),
                message_count: n,
                first_ns,
                last_ns,
                rate_hz,
                bytes,
            }
        })
        .collect();
    out.sort_by(|a, b| a.topic.cmp(&b.topic).then(a.channel_id.cmp(&b.channel_id)));
    out
}

/// Plain-text rendering for the terminal.
/// A recorded segment's place in its recording (`sitecap.segment`, written by `sitecap
/// record`): the recording id, the index and the previous segment's id.
fn segment_chain(metadata: &[MetadataReport]) -> Option<String> {
    let e = &metadata
        .iter()
        .find(|m| m.name == crate::topics::SEGMENT_METADATA)?
        .entries;
    let get = |k: &str| e.get(k).map(String::as_str).unwrap_or("");
    let previous = match get("previous_segment") {
        "" => "none (the first segment)",
        p => p,
    };
    Some(format!(
        "{}  segment {}  previous {previous}",
        get("recording_id"),
        get("segment_index")
    ))
}

pub fn render_text(r: &Report) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "file:        {} ({} bytes)", r.path, r.file_bytes);
    let _ = writeln!(s, "layer:       {}", r.layer.as_str());
    if let Some(id) = &r.session_id {
        let _ = writeln!(s, "session id:  {id}");
    }
    let _ = writeln!(s, "sha256:      {}", r.file_sha256);
    if let Some(chain) = segment_chain(&r.metadata) {
        let _ = writeln!(s, "recording:   {chain}");
    }
    if !r.library.is_empty() {
        let _ = writeln!(s, "written by:  {}", r.library);
    }
    let _ = writeln!(
        s,
        "messages:    {}   schemas: {}   channels: {}   attachments: {}   metadata: {}",
        r.message_count, r.schema_count, r.channel_count, r.attachment_count, r.metadata_count
    );
    if let (Some(a), Some(b)) = (r.start_ns, r.end_ns) {
        let _ = writeln!(s, "time range:  {a} .. {b} ns ({:.3} s)", r.duration_s);
    }
    let comp: Vec<String> = r
        .compression
        .iter()
        .map(|(k, v)| format!("{k}: {v}"))
        .collect();
    let _ = writeln!(
        s,
        "chunks:      {} ({})   {} -> {} bytes, ratio {:.3}",
        r.chunk_count,
        if comp.is_empty() {
            "none".to_string()
        } else {
            comp.join(", ")
        },
        r.chunk_uncompressed_bytes,
        r.chunk_compressed_bytes,
        r.compression_ratio
    );
    let _ = writeln!(
        s,
        "summary:     {}",
        match (r.has_summary, r.statistics_match) {
            (false, _) => "absent (read by linear scan)",
            (true, Some(true)) => "present, statistics agree",
            (true, Some(false)) => "present, statistics DISAGREE",
            (true, None) => "present, no statistics",
        }
    );
    let _ = writeln!(s, "topics:");
    for t in &r.topics {
        let rate = t
            .rate_hz
            .map(|h| format!("{h:.2} Hz"))
            .unwrap_or_else(|| "-".into());
        let _ = writeln!(
            s,
            "  {:<32} {:<28} {:<9} {:>8} msgs  {:>10}  {:>12} bytes",
            t.topic, t.schema, t.encoding, t.message_count, rate, t.bytes
        );
    }
    if !r.attachments.is_empty() {
        let _ = writeln!(s, "attachments:");
        for a in &r.attachments {
            let _ = writeln!(s, "  {} ({}, {} bytes)", a.name, a.media_type, a.bytes);
        }
    }
    if !r.metadata.is_empty() {
        let _ = writeln!(s, "metadata:");
        for m in &r.metadata {
            let keys: Vec<String> = m
                .entries
                .iter()
                .map(|(k, v)| {
                    let v = if v.len() > 60 {
                        format!("{}…", &v[..v.floor_char_boundary(60)])
                    } else {
                        v.clone()
                    };
                    format!("{k}={v}")
                })
                .collect();
            let _ = writeln!(s, "  {}: {}", m.name, keys.join(", "));
        }
    }
    if !r.videos.is_empty() {
        let _ = writeln!(s, "video:");
        for v in &r.videos {
            let rate = v
                .bitrate_bps
                .map(|b| format!("{:.0} kbit/s", b as f64 / 1000.0))
                .unwrap_or_else(|| "-".into());
            let _ = writeln!(
                s,
                "  {}: {} {} {}x{} ({}), {} frames, {} keyframes, GOP up to {} frames, {rate}, from {}",
                v.camera, v.codec, v.profile, v.width, v.height, v.stored, v.frames, v.keyframes, v.gop_max, v.container
            );
            if !v.audio.is_empty() {
                let _ = writeln!(s, "    audio: {}; sessions archive video only", v.audio);
            }
            if let Some(t) = &v.truncated {
                let _ = writeln!(s, "    truncated source: {t}");
            }
        }
    }
    for w in &r.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}
