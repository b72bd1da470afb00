//! A video file standing in for a camera: its H.264/H.265 access units, exactly as file
//! ingest keeps them, sent at the file's own pace (each unit when the wall clock reaches the
//! recording's start plus its presentation time), once through.

use crate::clock::now_ns;
use crate::source::{Input, StreamDesc, ToWriter};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use video::{Demuxer, Policy, Stored};

/// An opened file camera, before it plays.
pub struct FilePlayer {
    demuxer: Demuxer,
    pub desc: StreamDesc,
}

/// Opens `path` for passthrough; a codec that cannot be kept is refused with the reason.
pub fn open(path: &Path) -> Result<FilePlayer, String> {
    let demuxer = Demuxer::open(path, Policy::Passthrough).map_err(|e| e.to_string())?;
    let info = demuxer.info();
    let Stored::Video(codec) = info.stored else {
        return Err(format!(
            "unsupported codec: {} holds {} video; sitecap record keeps H.264 or H.265 only",
            path.display(),
            info.codec_name
        ));
    };
    let desc = StreamDesc {
        format: codec.format(),
        width: info.width,
        height: info.height,
        codec: info.codec_name.clone(),
        clock: String::new(),
    };
    Ok(FilePlayer { demuxer, desc })
}

impl FilePlayer {
    /// Plays the file on its own thread until its end or `stop`.
    pub fn spawn(
        mut self,
        cam: usize,
        tx: ToWriter,
        stop: Arc<AtomicBool>,
    ) -> std::io::Result<std::thread::JoinHandle<()>> {
        std::thread::Builder::new()
            .name(format!("record-file-{cam}"))
            .spawn(move || {
                let reason = self.play(cam, &tx, &stop);
                tx.send(Input::Ended { cam, reason });
            })
    }

    fn play(&mut self, cam: usize, tx: &ToWriter, stop: &AtomicBool) -> String {
        let started = Instant::now();
        let anchor = now_ns();
        self.desc.clock = format!(
            "file-realtime: wall_ns = {anchor} + presentation time (played from its first unit)"
        );
        if !tx.send(Input::Connected {
            cam,
            desc: self.desc.clone(),
        }) {
            return "the recording ended".into();
        }
        let mut first_pts = None;
        while !stop.load(Ordering::Relaxed) {
            let unit = match self.demuxer.next_unit() {
                None => return "the file ended".into(),
                Some(Err(e)) => return format!("the file could not be read on: {e}"),
                Some(Ok(u)) => u,
            };
            let pts = unit
                .pts_ns
                .saturating_sub(*first_pts.get_or_insert(unit.pts_ns));
            let due = started + Duration::from_nanos(pts);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            let sent = tx.send(Input::Unit {
                cam,
                log_time: anchor + pts,
                keyframe: unit.keyframe,
                data: unit.data,
            });
            if !sent {
                return "the recording ended".into();
            }
        }
        "stopped".into()
    }
}
