//! `--latency-log FILE`: one line per frame the engine gave records for, saying how long
//! after the recorder handed the frame's unit to the monitor's feed the frame's verdict
//! record was made. The latency is `LiveUnit::sent` (just before `Feed::send`) to the
//! moment the engine's output for that frame reaches the monitor, so it holds the wait in
//! the feed, the decode, every stage and the wait for later units a decoder needs first
//! (B-frames). bench/monitor reads these lines.

use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The open latency log and the units still waiting for their records.
pub struct LatencyLog {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    pending: HashMap<(String, u64), Instant>,
}

impl LatencyLog {
    /// Creates (truncates) `path`; writes its header line.
    pub fn create(path: &Path) -> std::io::Result<LatencyLog> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(out, "camera\tlog_time_ns\tlatency_us\tbacklog")?;
        Ok(LatencyLog {
            path: path.to_path_buf(),
            out,
            pending: HashMap::new(),
        })
    }

    /// A unit went into the engine.
    pub fn unit(&mut self, camera: &str, log_time: u64, sent: Instant) {
        self.pending.insert((camera.to_string(), log_time), sent);
    }

    /// The engine gave the records of the frame at (`camera`, `log_time`); `backlog` is the
    /// events waiting in the feed now.
    pub fn frame(&mut self, camera: &str, log_time: u64, backlog: usize) {
        let Some(sent) = self.pending.remove(&(camera.to_string(), log_time)) else {
            return;
        };
        let us = sent.elapsed().as_micros();
        if let Err(e) = writeln!(self.out, "{camera}\t{log_time}\t{us}\t{backlog}") {
            eprintln!("monitor: cannot write {}: {e}", self.path.display());
        }
    }

    /// A segment closed: units that gave no frame (undecodable) are forgotten.
    pub fn segment_closed(&mut self) {
        self.pending.clear();
        let _ = self.out.flush();
    }
}

impl Drop for LatencyLog {
    fn drop(&mut self) {
        let _ = self.out.flush();
    }
}
