//! What camera sources (RTSP tasks, file players) tell the segment writer.

use std::sync::mpsc::Sender;

/// A camera stream's description, from its (re)connection.
#[derive(Debug, Clone)]
pub struct StreamDesc {
    /// `"h264"` or `"h265"`.
    pub format: &'static str,
    pub width: u32,
    pub height: u32,
    /// RFC 6381 codec string or the demuxer's codec name, for the video metadata.
    pub codec: String,
    /// The clock mapping of this connection ([`crate::clock::Clock::describe`]).
    pub clock: String,
}

/// One message from a camera source, in the order the source produced it.
#[derive(Debug)]
pub enum Input {
    /// A (re)connection: what follows is this stream, starting at a keyframe.
    Connected { cam: usize, desc: StreamDesc },
    /// The clock mapping of the current connection changed (a sender report was adopted).
    Clock { cam: usize, clock: String },
    /// An access unit (Annex B; keyframes carry their parameter sets).
    Unit {
        cam: usize,
        log_time: u64,
        keyframe: bool,
        data: Vec<u8>,
    },
    /// The camera's stream broke at `at` (its last unit's time): a gap has begun.
    Lost { cam: usize, at: u64, reason: String },
    /// The gap is over: it is written before the first unit after it.
    Gap {
        cam: usize,
        start: u64,
        end: u64,
        reason: String,
        attempts: u32,
    },
    /// The source has nothing more (a file played to its end).
    Ended { cam: usize, reason: String },
    /// A signal or the caller asked the recording to stop.
    Stop { reason: String },
}

/// A source's way to the writer. Sending never blocks (the channel is unbounded: the writer
/// only appends to a file, and a watcher's slowness never reaches it).
#[derive(Clone)]
pub struct ToWriter(pub Sender<Input>);

impl ToWriter {
    /// False once the writer is gone (the recording is over): the source should stop.
    pub fn send(&self, input: Input) -> bool {
        self.0.send(input).is_ok()
    }
}
