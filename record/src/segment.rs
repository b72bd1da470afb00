//! One segment: a complete session file, written as ingest writes sessions (the same header,
//! `foxglove.CompressedVideo` units on `/cam/<camera>/video`, the same tail), plus the
//! recording's own records: `sitecap.segment` (the chain), `/cam/<camera>/gap`, and each
//! camera's clock mapping. Closed, it is named by its sha256 like any session.

use crate::source::StreamDesc;
use ingest::site::LoadedSite;
use ingest::{FrameSource, IngestError};
use schemas::foxglove_types::CompressedVideo;
use schemas::proto::{RecordingGap, SourceFile};
use schemas::topics;
use schemas::writer::{LayerOptions, LayerWriter};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Chunks of a live segment: small, so a kill -9 loses little (`sitecap recover` keeps every
/// complete chunk).
pub const LIVE_CHUNK_BYTES: u64 = 1 << 20;

/// What a segment's camera is, for its records.
#[derive(Debug, Clone)]
pub struct CameraRecord {
    pub name: String,
    /// The URL without credentials, or the file path.
    pub source: String,
    /// `"rtsp"` or `"video-file-realtime"`.
    pub kind: &'static str,
    pub desc: StreamDesc,
}

/// Where a segment sits in its recording.
#[derive(Debug, Clone)]
pub struct Place<'a> {
    pub site: &'a LoadedSite,
    pub dir: &'a Path,
    pub recording: &'a str,
    pub index: u64,
    pub previous: Option<&'a str>,
    /// The segment's start (its boundary; the recording's first unit for segment 0).
    pub start_ns: u64,
    /// The `--segment` limit, as written.
    pub limit: String,
}

/// A segment closed and named.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Closed {
    pub index: u64,
    pub path: PathBuf,
    pub session_id: String,
    pub bytes: u64,
    pub units: u64,
    pub gaps: u64,
    pub start_ns: u64,
    /// The last unit's or gap's time.
    pub end_ns: u64,
}

/// Per camera: what the segment holds of it (its sources and video records at close).
struct Tally {
    cam: CameraRecord,
    units: u64,
    bytes: u64,
    hash: Sha256,
    sha256: String,
    keyframes: Vec<(u64, u64)>,
    start_ns: u64,
    clocks: Vec<String>,
}

pub struct Segment {
    w: LayerWriter,
    index: u64,
    start_ns: u64,
    end_ns: u64,
    video: Vec<u16>,
    tallies: Vec<Tally>,
    gaps: u64,
    /// The units' bytes so far (what `--segment SIZE` counts).
    pub unit_bytes: u64,
    scratch: Vec<u8>,
}

impl Segment {
    /// Opens the segment's partial file and writes its head: ingest's session header, then
    /// `sitecap.segment` (so even a crashed segment names its place in the chain).
    pub fn open(place: &Place<'_>, cams: &[CameraRecord]) -> Result<Segment, IngestError> {
        let sizes: Vec<(String, u32, u32)> = cams
            .iter()
            .map(|c| (c.name.clone(), c.desc.width, c.desc.height))
            .collect();
        let info = place.site.to_proto(place.start_ns, "recording", &sizes);
        let opts = LayerOptions {
            chunk_size: LIVE_CHUNK_BYTES,
            ..LayerOptions::for_frames()
        };
        let mut w = LayerWriter::create(place.dir, "session", &opts)?;
        ingest::session::write_header(&mut w, &info, place.start_ns)?;
        let chain = BTreeMap::from([
            ("recording_id".to_string(), place.recording.to_string()),
            ("segment_index".to_string(), place.index.to_string()),
            (
                "previous_segment".to_string(),
                place.previous.unwrap_or("").to_string(),
            ),
            ("start_ns".to_string(), place.start_ns.to_string()),
            ("limit".to_string(), place.limit.clone()),
            (
                "cut".to_string(),
                "each camera at its first keyframe at or after the boundary".to_string(),
            ),
        ]);
        w.metadata(topics::SEGMENT_METADATA, chain)?;
        let mut video = Vec::new();
        for c in cams {
            video.push(w.foxglove_channel::<CompressedVideo>(&topics::camera_video(&c.name))?);
        }
        let tallies = cams
            .iter()
            .map(|c| Tally {
                cam: c.clone(),
                units: 0,
                bytes: 0,
                hash: Sha256::new(),
                sha256: String::new(),
                keyframes: Vec::new(),
                start_ns: place.start_ns,
                clocks: vec![c.desc.clock.clone()],
            })
            .collect();
        Ok(Segment {
            w,
            index: place.index,
            start_ns: place.start_ns,
            end_ns: place.start_ns,
            video,
            tallies,
            gaps: 0,
            unit_bytes: 0,
            scratch: Vec::new(),
        })
    }

    /// Writes one access unit, exactly as ingest writes a kept video's units.
    pub fn unit(
        &mut self,
        cam: usize,
        format: &'static str,
        log_time: u64,
        keyframe: bool,
        data: Vec<u8>,
    ) -> Result<(), IngestError> {
        let t = &mut self.tallies[cam];
        if keyframe {
            t.keyframes
                .push((t.units, log_time.saturating_sub(t.start_ns)));
        }
        t.units += 1;
        t.bytes += data.len() as u64;
        t.hash.update(&data);
        self.unit_bytes += data.len() as u64;
        self.end_ns = self.end_ns.max(log_time);
        let msg = CompressedVideo {
            timestamp: Some(ingest::session::timestamp(log_time)),
            frame_id: t.cam.name.clone(),
            data: data.into(),
            format: format.to_string(),
        };
        self.w
            .write_foxglove(self.video[cam], log_time, &msg, &mut self.scratch)?;
        Ok(())
    }

    /// Writes a gap record on `/cam/<camera>/gap` at its end time.
    pub fn gap(&mut self, cam: usize, gap: &RecordingGap) -> Result<(), IngestError> {
        let ch = self
            .w
            .sitecap_channel::<RecordingGap>(&topics::camera_gap(&self.tallies[cam].cam.name))?;
        self.w.write_sitecap(ch, gap.end_ns, gap)?;
        self.gaps += 1;
        self.end_ns = self.end_ns.max(gap.end_ns);
        Ok(())
    }

    /// A camera (re)connected or re-anchored its clock within the segment.
    pub fn clock(&mut self, cam: usize, clock: &str) {
        let clocks = &mut self.tallies[cam].clocks;
        if clocks.last().map(String::as_str) != Some(clock) {
            clocks.push(clock.to_string());
        }
    }

    pub fn index(&self) -> u64 {
        self.index
    }

    /// Writes the tail (sources, video and clock records, why it closed), syncs, and names
    /// the file by its sha256 in `dir`.
    pub fn close(mut self, dir: &Path, why: &str) -> Result<Closed, IngestError> {
        let units: u64 = self.tallies.iter().map(|t| t.units).sum();
        for t in &mut self.tallies {
            t.sha256 = hex::encode(std::mem::take(&mut t.hash).finalize());
        }
        for t in &self.tallies {
            let clocks = t
                .clocks
                .iter()
                .enumerate()
                .map(|(i, c)| (format!("mapping.{i}"), c.clone()));
            self.w.metadata(
                &topics::clock_metadata(&t.cam.name),
                clocks.collect::<BTreeMap<_, _>>(),
            )?;
        }
        let end = BTreeMap::from([
            ("closed_because".to_string(), why.to_string()),
            ("end_ns".to_string(), self.end_ns.to_string()),
            ("units".to_string(), units.to_string()),
            ("gaps".to_string(), self.gaps.to_string()),
        ]);
        self.w.metadata("sitecap.segment.close", end)?;
        let sources: Vec<Box<dyn FrameSource>> = std::mem::take(&mut self.tallies)
            .into_iter()
            .map(|t| Box::new(t) as Box<dyn FrameSource>)
            .collect();
        ingest::session::write_sources(&mut self.w, &sources, self.end_ns)?;
        let done = self.w.finish()?;
        let session_id = done.sha256.clone();
        let bytes = done.bytes;
        let path = done.persist(&dir.join(format!("{session_id}.mcap")))?;
        Ok(Closed {
            index: self.index,
            path,
            session_id,
            bytes,
            units,
            gaps: self.gaps,
            start_ns: self.start_ns,
            end_ns: self.end_ns,
        })
    }
}

/// A camera's share of a segment, in the shape ingest's session tail records sources.
impl FrameSource for Tally {
    fn camera(&self) -> &str {
        &self.cam.name
    }

    fn len_hint(&self) -> Option<u64> {
        Some(self.units)
    }

    fn next_frame(&mut self) -> Option<Result<ingest::Frame, IngestError>> {
        None
    }

    /// The live source: its URL (never its credentials); the sha256 is of the camera's
    /// units in this segment, concatenated in file order (a stream has no file to hash).
    fn source_file(&self) -> SourceFile {
        SourceFile {
            camera: self.cam.name.clone(),
            path: self.cam.source.clone(),
            kind: self.cam.kind.to_string(),
            sha256: self.sha256.clone(),
            bytes: self.bytes,
            frames: self.units as u32,
        }
    }

    fn video_metadata(&self) -> Option<BTreeMap<String, String>> {
        let d = &self.cam.desc;
        let index: Vec<String> = self
            .keyframes
            .iter()
            .map(|(i, t)| format!("{i}:{t}"))
            .collect();
        let gop = self
            .keyframes
            .windows(2)
            .map(|w| w[1].0 - w[0].0)
            .chain(self.keyframes.last().map(|(i, _)| self.units - i))
            .max()
            .unwrap_or(0);
        Some(BTreeMap::from([
            ("stored".to_string(), "passthrough".to_string()),
            ("container".to_string(), self.cam.kind.to_string()),
            // The decoder's name, as file ingest writes it (replay reads this key); the
            // camera's own codec string (RFC 6381 over RTSP) beside it.
            ("codec".to_string(), decoder_name(d.format).to_string()),
            ("codec_string".to_string(), d.codec.clone()),
            ("format".to_string(), d.format.to_string()),
            ("width".to_string(), d.width.to_string()),
            ("height".to_string(), d.height.to_string()),
            ("source_path".to_string(), self.cam.source.clone()),
            ("frames".to_string(), self.units.to_string()),
            (
                "keyframe_count".to_string(),
                self.keyframes.len().to_string(),
            ),
            ("keyframes".to_string(), index.join(",")),
            ("gop_max".to_string(), gop.to_string()),
            ("data_bytes".to_string(), self.bytes.to_string()),
            ("units_sha256".to_string(), self.sha256.clone()),
        ]))
    }
}

/// The codec name file ingest (ffmpeg) gives a kept stream: what replay decodes by.
fn decoder_name(format: &str) -> &'static str {
    match format {
        "h265" => "hevc",
        _ => "h264",
    }
}
