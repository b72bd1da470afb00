//! The contract between a live recording and the things that watch it.
//!
//! `sitecap record` (the recorder) turns each camera's RTSP stream, or a file played at its
//! own rate, into access units and writes them into segments. Watchers — the Foxglove live
//! view, `sitecap monitor`'s pipeline — see the same units, gaps and segment boundaries as
//! [`LiveEvent`]s, each through its own [`Feed`], so that a slow watcher never slows the
//! recording: the recorder only ever calls [`Feed::send`], which never blocks.
//!
//! Each feed chooses what a full queue means ([`WhenFull`]): the live view drops the oldest
//! event and counts it; the monitor must never lose a frame silently, so it is told that it
//! fell behind (the count is in [`Feed::overflowed`]) and catches up from the closed segment.
//!
//! ```
//! use livefeed::{feed, LiveEvent, WhenFull};
//! let (tx, rx) = feed(2, WhenFull::DropOldest);
//! for i in 0..3 {
//!     tx.send(LiveEvent::Stopped { reason: format!("{i}") });
//! }
//! assert_eq!(tx.dropped(), 1);
//! assert!(matches!(rx.recv(), Some(LiveEvent::Stopped { reason }) if reason == "1"));
//! ```

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// One access unit of one camera, exactly as the recorder writes it into the segment.
#[derive(Debug, Clone)]
pub struct LiveUnit {
    /// The camera's name (the `CAMERA` of `CAMERA=rtsp://…`).
    pub camera: String,
    /// The unit's time in Unix nanoseconds: the message's `log_time` (and the
    /// `CompressedVideo` timestamp) in the segment, so a watcher's records join the segment's
    /// frames exactly.
    pub log_time: u64,
    /// `"h264"` or `"h265"`, as in `foxglove.CompressedVideo.format`.
    pub format: &'static str,
    /// True for a unit a decoder can start at (an IDR/IRAP picture with its parameter sets).
    pub keyframe: bool,
    /// The Annex B access unit (shared: every watcher sees the same bytes without a copy).
    pub data: Arc<[u8]>,
    /// When the recorder handed the unit to the feeds (where a watcher's latency starts:
    /// `sitecap monitor --latency-log`).
    pub sent: std::time::Instant,
}

/// What a watcher is told, in the order the recorder wrote it.
#[derive(Debug, Clone)]
pub enum LiveEvent {
    /// A recording started; `recording` is the id every segment's metadata names.
    Started {
        recording: String,
        cameras: Vec<String>,
    },
    /// A unit written to the open segment.
    Unit(LiveUnit),
    /// A camera sent nothing from `start` to `end` (Unix ns); recorded in the segment too.
    Gap {
        camera: String,
        start: u64,
        end: u64,
        reason: String,
    },
    /// A segment was closed and renamed to its final name. `index` counts from 0 within the
    /// recording; `session_id` is the sha256 that names it; `previous` the id before it.
    SegmentClosed {
        index: u64,
        path: PathBuf,
        session_id: String,
        previous: Option<String>,
    },
    /// The recording ended (signal, error, end of a file source); nothing follows.
    Stopped { reason: String },
}

/// What a feed does when its watcher falls `capacity` events behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WhenFull {
    /// Drop the oldest waiting event and count it (the live view: fresh frames matter).
    DropOldest,
    /// Drop the new unit and count it (the watcher learns it overflowed and must catch up
    /// from the segment on disk; the monitor). Events other than units (segment closed,
    /// gaps, start and stop) are always queued, so the watcher knows which segment to
    /// catch up from.
    RejectNewest,
}

struct Shared {
    queue: Mutex<VecDeque<LiveEvent>>,
    ready: Condvar,
    capacity: usize,
    when_full: WhenFull,
    dropped: AtomicU64,
    closed: std::sync::atomic::AtomicBool,
}

/// The recorder's end of a feed. [`Feed::send`] never blocks.
#[derive(Clone)]
pub struct Feed(Arc<Shared>);

/// The watcher's end of a feed.
pub struct Watch(Arc<Shared>);

/// A bounded feed of `capacity` events (at least 1).
pub fn feed(capacity: usize, when_full: WhenFull) -> (Feed, Watch) {
    let shared = Arc::new(Shared {
        queue: Mutex::new(VecDeque::with_capacity(capacity.max(1))),
        ready: Condvar::new(),
        capacity: capacity.max(1),
        when_full,
        dropped: AtomicU64::new(0),
        closed: std::sync::atomic::AtomicBool::new(false),
    });
    (Feed(shared.clone()), Watch(shared))
}

impl Feed {
    /// Queues `event` for the watcher; a full queue drops per [`WhenFull`] and counts it.
    pub fn send(&self, event: LiveEvent) {
        let s = &self.0;
        let mut q = s.queue.lock().unwrap_or_else(|p| p.into_inner());
        // A watcher that catches up from the segment files must hear of every segment
        // boundary, so a full RejectNewest feed still takes the few events that are not
        // units (at most a handful per segment: the queue stays bounded).
        let control = !matches!(event, LiveEvent::Unit(_));
        if q.len() >= s.capacity && !(control && s.when_full == WhenFull::RejectNewest) {
            s.dropped.fetch_add(1, Ordering::Relaxed);
            match s.when_full {
                WhenFull::DropOldest => {
                    q.pop_front();
                }
                WhenFull::RejectNewest => return,
            }
        }
        q.push_back(event);
        drop(q);
        s.ready.notify_one();
    }

    /// Events dropped so far because the watcher was behind.
    pub fn dropped(&self) -> u64 {
        self.0.dropped.load(Ordering::Relaxed)
    }

    /// Whether events were dropped (the monitor's "I fell behind" flag).
    pub fn overflowed(&self) -> bool {
        self.dropped() > 0
    }

    /// Tells the watcher nothing more comes: `recv` returns `None` once the queue is empty.
    pub fn close(&self) {
        self.0.closed.store(true, Ordering::Release);
        self.0.ready.notify_all();
    }
}

impl Watch {
    /// The next event, waiting for it; `None` once the feed is closed and drained.
    pub fn recv(&self) -> Option<LiveEvent> {
        let s = &self.0;
        let mut q = s.queue.lock().unwrap_or_else(|p| p.into_inner());
        loop {
            if let Some(e) = q.pop_front() {
                return Some(e);
            }
            if s.closed.load(Ordering::Acquire) {
                return None;
            }
            q = s.ready.wait(q).unwrap_or_else(|p| p.into_inner());
        }
    }

    /// The next event if one comes within `timeout`.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<LiveEvent> {
        let s = &self.0;
        let q = s.queue.lock().unwrap_or_else(|p| p.into_inner());
        let (mut q, _) = s
            .ready
            .wait_timeout_while(q, timeout, |q| {
                q.is_empty() && !s.closed.load(Ordering::Acquire)
            })
            .unwrap_or_else(|p| p.into_inner());
        q.pop_front()
    }

    /// Events waiting now (the watcher's backlog, for lag reports).
    pub fn backlog(&self) -> usize {
        self.0.queue.lock().map(|q| q.len()).unwrap_or(0)
    }

    /// Events dropped so far because this watcher was behind.
    pub fn dropped(&self) -> u64 {
        self.0.dropped.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop(i: u32) -> LiveEvent {
        LiveEvent::Stopped {
            reason: i.to_string(),
        }
    }

    fn reason(e: Option<LiveEvent>) -> String {
        match e {
            Some(LiveEvent::Stopped { reason }) => reason,
            other => panic!("unexpected {other:?}"),
        }
    }

    fn unit(t: u64) -> LiveEvent {
        LiveEvent::Unit(LiveUnit {
            camera: "cam".into(),
            log_time: t,
            format: "h264",
            keyframe: false,
            data: Arc::from(&[0u8][..]),
            sent: std::time::Instant::now(),
        })
    }

    fn time(e: Option<LiveEvent>) -> u64 {
        match e {
            Some(LiveEvent::Unit(u)) => u.log_time,
            other => panic!("unexpected {other:?}"),
        }
    }

    #[test]
    fn reject_newest_keeps_the_oldest_and_counts() {
        let (tx, rx) = feed(2, WhenFull::RejectNewest);
        (0..5).for_each(|i| tx.send(unit(i)));
        assert_eq!(tx.dropped(), 3);
        assert!(tx.overflowed());
        assert_eq!(time(rx.recv()), 0);
        assert_eq!(time(rx.recv()), 1);
        assert_eq!(rx.backlog(), 0);
    }

    #[test]
    fn a_full_reject_newest_feed_still_takes_what_is_not_a_unit() {
        let (tx, rx) = feed(1, WhenFull::RejectNewest);
        tx.send(unit(0));
        tx.send(unit(1));
        tx.send(stop(9));
        assert_eq!(tx.dropped(), 1, "the unit, not the stop");
        assert_eq!(time(rx.recv()), 0);
        assert_eq!(reason(rx.recv()), "9");
    }

    #[test]
    fn closed_feed_drains_then_ends() {
        let (tx, rx) = feed(4, WhenFull::DropOldest);
        tx.send(stop(7));
        tx.close();
        assert_eq!(reason(rx.recv()), "7");
        assert!(rx.recv().is_none());
        assert!(rx.recv_timeout(Duration::from_millis(1)).is_none());
    }

    #[test]
    fn a_waiting_watcher_wakes_on_send() {
        let (tx, rx) = feed(1, WhenFull::DropOldest);
        let t = std::thread::spawn(move || reason(rx.recv()));
        std::thread::sleep(Duration::from_millis(20));
        tx.send(stop(3));
        assert_eq!(t.join().expect("watcher thread"), "3");
    }
}
