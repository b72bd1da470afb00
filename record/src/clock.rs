//! A camera's RTP clock mapped to wall time (Unix ns), one mapping per connection.
//!
//! A connection starts anchored at the local wall time its first frame arrived. When the
//! camera's first RTCP sender report comes (it pairs the camera's NTP wall clock with an RTP
//! time), the mapping is re-anchored on it, unless the camera's clock disagrees with ours by
//! more than [`MAX_SR_SKEW_NS`] (an unset camera clock would date the frames years off);
//! then the local anchor is kept and the refusal recorded. Every mapping a segment used is
//! written into its `sitecap.clock.<camera>` metadata.

/// Sender reports whose wall clock is further than this from ours are not believed.
pub const MAX_SR_SKEW_NS: i128 = 60_000_000_000;

/// NTP seconds at the Unix epoch (RFC 5905).
const NTP_UNIX_OFFSET_S: u64 = 2_208_988_800;

#[derive(Debug, Clone)]
pub struct Clock {
    rate: u32,
    anchor_ticks: i64,
    anchor_ns: i128,
    /// "first-packet" or "rtcp-sr"; a refused report leaves a note.
    source: &'static str,
    note: String,
}

/// Nanoseconds since the Unix epoch, now.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// An NTP timestamp (32.32 fixed point seconds since 1900) as Unix ns.
pub fn ntp_to_unix_ns(ntp: u64) -> i128 {
    let secs = (ntp >> 32) as i128 - NTP_UNIX_OFFSET_S as i128;
    let frac = ((ntp & 0xFFFF_FFFF) as i128 * 1_000_000_000) >> 32;
    secs * 1_000_000_000 + frac
}

impl Clock {
    /// Anchored at `wall_ns`, the local time the frame at RTP time `ticks` arrived.
    pub fn first_packet(rate: u32, ticks: i64, wall_ns: u64) -> Clock {
        Clock {
            rate: rate.max(1),
            anchor_ticks: ticks,
            anchor_ns: wall_ns as i128,
            source: "first-packet",
            note: String::new(),
        }
    }

    /// The wall time of RTP time `ticks` (an extended, never-wrapping RTP timestamp).
    pub fn wall_ns(&self, ticks: i64) -> u64 {
        let dt = (ticks as i128 - self.anchor_ticks as i128) * 1_000_000_000 / self.rate as i128;
        (self.anchor_ns + dt).max(0) as u64
    }

    /// A sender report: the camera's NTP time `ntp` is RTP time `ticks`. Adopted once per
    /// connection; returns whether the mapping changed.
    pub fn sender_report(&mut self, ntp: u64, ticks: i64) -> bool {
        if self.source == "rtcp-sr" {
            return false;
        }
        let sr_ns = ntp_to_unix_ns(ntp);
        let ours = self.wall_ns(ticks) as i128;
        if (sr_ns - ours).abs() > MAX_SR_SKEW_NS {
            if self.note.is_empty() {
                self.note = format!(
                    "sender report refused: the camera's clock is {:.1} s off ours",
                    (sr_ns - ours) as f64 / 1e9
                );
            }
            return false;
        }
        self.anchor_ticks = ticks;
        self.anchor_ns = sr_ns;
        self.source = "rtcp-sr";
        true
    }

    /// How the mapping reads in the segment's metadata.
    pub fn describe(&self) -> String {
        let mut s = format!(
            "{}: wall_ns = {} + (rtp - {}) * 1e9 / {}",
            self.source, self.anchor_ns, self.anchor_ticks, self.rate
        );
        if !self.note.is_empty() {
            s.push_str(&format!(" ({})", self.note));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_ticks_and_adopts_a_close_sender_report_once() {
        let mut c = Clock::first_packet(90_000, 1000, 5_000_000_000);
        assert_eq!(c.wall_ns(1000 + 90_000), 6_000_000_000);
        // The Unix epoch + 5.5 s in NTP, paired with tick 1000 + 45_000.
        let ntp = ((NTP_UNIX_OFFSET_S + 5) << 32) | (1u64 << 31);
        assert_eq!(ntp_to_unix_ns(ntp), 5_500_000_000);
        assert!(c.sender_report(ntp, 1000 + 45_000));
        assert_eq!(c.wall_ns(1000 + 45_000), 5_500_000_000);
        assert!(!c.sender_report(ntp + (1 << 32), 0), "adopted once");
        assert!(c.describe().starts_with("rtcp-sr"));
    }

    #[test]
    fn refuses_a_sender_report_from_a_clock_far_off() {
        let mut c = Clock::first_packet(90_000, 0, 1_700_000_000_000_000_000);
        let ntp = (NTP_UNIX_OFFSET_S + 10) << 32; // 1970: an unset camera clock
        assert!(!c.sender_report(ntp, 0));
        assert_eq!(c.wall_ns(0), 1_700_000_000_000_000_000);
        assert!(c.describe().contains("refused"));
    }
}
