//! The writer side of a recording: takes every camera's inputs in arrival order, cuts them
//! into segments at a common boundary, and tells the watchers.
//!
//! The cut (docs/recording.md): segment k ends at boundary B (its start plus `--segment`,
//! or, by size, the time of the unit that reached the size). Each camera's stream is cut at
//! its first keyframe with `log_time >= B`: units before it stay in segment k, it and what
//! follows open segment k+1, so every segment starts each camera on a keyframe and decodes
//! alone. Segment k closes once every connected camera has reached its cut, or
//! [`CUT_GRACE_NS`] after B (wall time) for a camera with no keyframe by then, whose
//! following units then start segment k+1 where they fall.

use crate::clock::now_ns;
use crate::segment::{CameraRecord, Closed, Place, Segment};
use crate::source::Input;
use crate::spec::SegmentLimit;
use crate::RecordError;
use ingest::site::LoadedSite;
use livefeed::{Feed, LiveEvent, LiveUnit};
use schemas::proto::RecordingGap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::Duration;

/// How long after a boundary a camera may take to reach a keyframe before it is cut anyway.
pub const CUT_GRACE_NS: u64 = 5_000_000_000;
/// How often the writer looks at the clock and the stop flag when no input comes.
const TICK: Duration = Duration::from_millis(100);

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Link {
    Up,
    /// Disconnected since (the last unit's time), with the reason.
    Down(u64),
    Ended,
}

struct Cam {
    record: CameraRecord,
    link: Link,
    down_reason: String,
    cut: bool,
}

/// A unit held for the next segment (its camera passed the cut).
struct Held {
    cam: usize,
    log_time: u64,
    keyframe: bool,
    data: Vec<u8>,
}

pub struct Recorder<'a> {
    pub site: &'a LoadedSite,
    pub dir: &'a Path,
    pub recording: String,
    pub limit: SegmentLimit,
    cams: Vec<Cam>,
    feeds: Vec<Feed>,
    open: Option<Segment>,
    index: u64,
    previous: Option<String>,
    seg_start: u64,
    boundary: u64,
    held: Vec<Held>,
    pub closed: Vec<Closed>,
}

impl<'a> Recorder<'a> {
    pub fn new(
        site: &'a LoadedSite,
        dir: &'a Path,
        recording: String,
        limit: SegmentLimit,
        cams: Vec<CameraRecord>,
        feeds: Vec<Feed>,
        start_ns: u64,
    ) -> Self {
        let mut r = Recorder {
            site,
            dir,
            recording,
            limit,
            cams: cams
                .into_iter()
                .map(|record| Cam {
                    record,
                    link: Link::Up,
                    down_reason: String::new(),
                    cut: false,
                })
                .collect(),
            feeds,
            open: None,
            index: 0,
            previous: None,
            seg_start: start_ns,
            boundary: u64::MAX,
            held: Vec::new(),
            closed: Vec::new(),
        };
        r.boundary = r.next_boundary(start_ns);
        r
    }

    fn next_boundary(&self, start: u64) -> u64 {
        match self.limit {
            SegmentLimit::Duration(d) => start.saturating_add(d.as_nanos() as u64),
            SegmentLimit::Bytes(_) => u64::MAX,
        }
    }

    fn tell(&self, event: LiveEvent) {
        for f in &self.feeds {
            f.send(event.clone());
        }
    }

    /// Runs until a stop input, the stop flag, or every source ending; returns why it stopped.
    pub fn run(&mut self, rx: &Receiver<Input>, stop: &AtomicBool) -> Result<String, RecordError> {
        self.tell(LiveEvent::Started {
            recording: self.recording.clone(),
            cameras: self.cams.iter().map(|c| c.record.name.clone()).collect(),
        });
        let reason = loop {
            if stop.load(Ordering::Relaxed) {
                break "stopped by the caller".to_string();
            }
            match rx.recv_timeout(TICK) {
                Ok(Input::Stop { reason }) => break reason,
                Ok(input) => {
                    if let Some(reason) = self.take(input)? {
                        break reason;
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break "every source stopped".into(),
            }
            self.maybe_rotate()?;
        };
        Ok(reason)
    }

    /// One input; `Some(reason)` when it ends the recording.
    fn take(&mut self, input: Input) -> Result<Option<String>, RecordError> {
        match input {
            Input::Unit {
                cam,
                log_time,
                keyframe,
                data,
            } => self.unit(cam, log_time, keyframe, data)?,
            Input::Connected { cam, desc } => {
                let clock = desc.clock.clone();
                self.cams[cam].record.desc = desc;
                self.cams[cam].link = Link::Up;
                self.clock(cam, &clock);
            }
            Input::Clock { cam, clock } => {
                self.cams[cam].record.desc.clock = clock.clone();
                self.clock(cam, &clock);
            }
            Input::Lost { cam, at, reason } => {
                self.cams[cam].link = Link::Down(at);
                self.cams[cam].down_reason = reason;
            }
            Input::Gap {
                cam,
                start,
                end,
                reason,
                attempts,
            } => self.gap(cam, start, end, reason, attempts)?,
            Input::Ended { cam, reason } => {
                tracing::info!("camera {}: {reason}", self.cams[cam].record.name);
                self.cams[cam].link = Link::Ended;
                if self.cams.iter().all(|c| c.link == Link::Ended) {
                    return Ok(Some(format!("every source ended ({reason})")));
                }
            }
            Input::Stop { reason } => return Ok(Some(reason)),
        }
        Ok(None)
    }

    fn clock(&mut self, cam: usize, clock: &str) {
        if let Some(seg) = &mut self.open {
            seg.clock(cam, clock);
        }
    }

    fn unit(
        &mut self,
        cam: usize,
        log_time: u64,
        keyframe: bool,
        data: Vec<u8>,
    ) -> Result<(), RecordError> {
        let c = &mut self.cams[cam];
        if !c.cut && keyframe && log_time >= self.boundary {
            c.cut = true;
        }
        if c.cut {
            self.held.push(Held {
                cam,
                log_time,
                keyframe,
                data,
            });
            return Ok(());
        }
        self.write_unit(cam, log_time, keyframe, data)
    }

    fn segment(&mut self) -> Result<&mut Segment, RecordError> {
        if self.open.is_none() {
            let cams: Vec<CameraRecord> = self.cams.iter().map(|c| c.record.clone()).collect();
            let place = Place {
                site: self.site,
                dir: self.dir,
                recording: &self.recording,
                index: self.index,
                previous: self.previous.as_deref(),
                start_ns: self.seg_start,
                limit: self.limit.to_string(),
            };
            let seg = Segment::open(&place, &cams).map_err(|e| self.write_error(e))?;
            self.open = Some(seg);
        }
        Ok(self.open.as_mut().expect("just opened"))
    }

    fn write_unit(
        &mut self,
        cam: usize,
        log_time: u64,
        keyframe: bool,
        data: Vec<u8>,
    ) -> Result<(), RecordError> {
        let format = self.cams[cam].record.desc.format;
        let shared: Option<std::sync::Arc<[u8]>> =
            (!self.feeds.is_empty()).then(|| data.as_slice().into());
        let seg = self.segment()?;
        let r = seg.unit(cam, format, log_time, keyframe, data);
        let bytes = seg.unit_bytes;
        r.map_err(|e| self.write_error(e))?;
        if let SegmentLimit::Bytes(limit) = self.limit {
            if bytes >= limit && self.boundary == u64::MAX {
                self.boundary = log_time;
            }
        }
        if let Some(data) = shared {
            self.tell(LiveEvent::Unit(LiveUnit {
                camera: self.cams[cam].record.name.clone(),
                log_time,
                format,
                keyframe,
                data,
                sent: std::time::Instant::now(),
            }));
        }
        Ok(())
    }

    fn gap(
        &mut self,
        cam: usize,
        start: u64,
        end: u64,
        reason: String,
        attempts: u32,
    ) -> Result<(), RecordError> {
        let camera = self.cams[cam].record.name.clone();
        let record = RecordingGap {
            camera: camera.clone(),
            start_ns: start,
            end_ns: end,
            reason: reason.clone(),
            attempts,
        };
        let seg = self.segment()?;
        let r = seg.gap(cam, &record);
        r.map_err(|e| self.write_error(e))?;
        tracing::warn!(
            "camera {camera}: gap of {:.1} s recorded ({reason})",
            end.saturating_sub(start) as f64 / 1e9
        );
        self.tell(LiveEvent::Gap {
            camera,
            start,
            end,
            reason,
        });
        Ok(())
    }

    /// Closes the open segment once every camera is past the cut (or the grace is over).
    fn maybe_rotate(&mut self) -> Result<(), RecordError> {
        if self.boundary == u64::MAX {
            return Ok(());
        }
        let all_cut = self.cams.iter().all(|c| c.cut || c.link != Link::Up);
        let overdue = now_ns() > self.boundary.saturating_add(CUT_GRACE_NS);
        if all_cut || overdue {
            self.rotate("segment limit reached")?;
        }
        Ok(())
    }

    fn rotate(&mut self, why: &str) -> Result<(), RecordError> {
        self.close_open(why)?;
        self.seg_start = self.boundary;
        self.boundary = self.next_boundary(self.seg_start);
        // After a long silence of every camera, skip the boundaries that passed unused.
        if let SegmentLimit::Duration(d) = self.limit {
            let step = d.as_nanos() as u64;
            let now = now_ns();
            while self.boundary <= now.saturating_sub(CUT_GRACE_NS) {
                self.seg_start = self.boundary;
                self.boundary += step;
            }
        }
        for c in &mut self.cams {
            c.cut = false;
        }
        for h in std::mem::take(&mut self.held) {
            self.write_unit(h.cam, h.log_time, h.keyframe, h.data)?;
        }
        Ok(())
    }

    fn close_open(&mut self, why: &str) -> Result<(), RecordError> {
        let Some(seg) = self.open.take() else {
            return Ok(());
        };
        let index = seg.index();
        let started = std::time::Instant::now();
        let closed = seg.close(self.dir, why).map_err(|e| self.write_error(e))?;
        tracing::info!(
            "segment {index} closed in {:.0} ms: {} ({} units, {} gaps)",
            started.elapsed().as_secs_f64() * 1e3,
            closed.path.display(),
            closed.units,
            closed.gaps
        );
        self.tell(LiveEvent::SegmentClosed {
            index,
            path: closed.path.clone(),
            session_id: closed.session_id.clone(),
            previous: self.previous.clone(),
        });
        self.previous = Some(closed.session_id.clone());
        self.index += 1;
        self.closed.push(closed);
        Ok(())
    }

    /// Ends the recording: records the gaps of cameras still down, writes the held units
    /// into the next segment, closes what is open and tells the watchers.
    pub fn finish(&mut self, reason: &str) -> Result<(), RecordError> {
        let now = now_ns();
        for cam in 0..self.cams.len() {
            if let Link::Down(since) = self.cams[cam].link {
                let why = format!(
                    "{}; still disconnected when the recording stopped",
                    self.cams[cam].down_reason
                );
                self.gap(cam, since, now.max(since), why, 0)?;
            }
        }
        if !self.held.is_empty() {
            self.rotate(&format!("segment limit reached; {reason}"))?;
        }
        self.close_open(&format!("recording stopped: {reason}"))?;
        self.tell(LiveEvent::Stopped {
            reason: reason.to_string(),
        });
        for f in &self.feeds {
            f.close();
        }
        Ok(())
    }

    /// After a write failed: the open segment cannot be finished (its partial file is
    /// removed, so a full disk gets its space back); closed segments are untouched.
    fn write_error(&mut self, e: ingest::IngestError) -> RecordError {
        self.open = None;
        // The I/O cause (a full disk) sits at the bottom of the chain: name it.
        let mut message = e.to_string();
        let mut cause = std::error::Error::source(&e);
        while let Some(c) = cause {
            let text = c.to_string();
            if !message.contains(&text) {
                message.push_str(&format!(": {text}"));
            }
            cause = c.source();
        }
        let reason = format!("writing segment {} failed: {message}", self.index);
        self.tell(LiveEvent::Stopped {
            reason: reason.clone(),
        });
        for f in &self.feeds {
            f.close();
        }
        RecordError::Write {
            index: self.index,
            message: reason,
            closed: self.closed.iter().map(|c| c.path.clone()).collect(),
        }
    }
}
