//! Verdict changes: what the monitor prints and alerts. A pair (camera, worker track,
//! machine track) is reported when it first gets a verdict and whenever its level or its
//! deciding phase changes; a pair that leaves the frame is forgotten, so it is reported
//! again if it comes back.

use schemas::proto;
use std::collections::BTreeMap;

/// One verdict change, as one JSON line (docs/monitor.md lists the keys).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VerdictChange {
    pub camera: String,
    /// The frame's time (Unix ns; its `log_time` in the segment and the run).
    pub time_ns: u64,
    /// The segment's index in the recording.
    pub segment: u64,
    pub pair: Pair,
    /// `SAFE`, `CAUTIOUS` or `HAZARDOUS`.
    pub level: String,
    /// The roadmap phase that decided it (1 proximity, 2 relation, 3 pose and force).
    pub phase: u32,
    pub reason: String,
}

/// The worker and the machine a verdict is about (their track ids in the camera).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Pair {
    pub worker: u32,
    pub machine: u32,
    pub machine_class: String,
}

impl VerdictChange {
    /// The JSON line (no newline).
    pub fn json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// (worker track, machine track) -> (level, phase) of the pairs in a camera's last frame.
type InView = BTreeMap<(u32, u32), (i32, u32)>;

/// The last level and phase of every pair in view, per camera.
#[derive(Default)]
pub struct Changes {
    last: BTreeMap<String, InView>,
}

impl Changes {
    /// The changes a frame's verdicts make.
    pub fn frame(&mut self, segment: u64, v: &proto::FrameVerdicts) -> Vec<VerdictChange> {
        let Some(frame) = &v.frame else {
            return Vec::new();
        };
        let last = self.last.entry(frame.camera.clone()).or_default();
        let mut now = BTreeMap::new();
        let mut out = Vec::new();
        for verdict in &v.verdicts {
            let key = (verdict.worker_track_id, verdict.machine_track_id);
            let state = (verdict.level, verdict.phase);
            now.insert(key, state);
            if last.get(&key) == Some(&state) {
                continue;
            }
            out.push(VerdictChange {
                camera: frame.camera.clone(),
                time_ns: frame.timestamp_ns,
                segment,
                pair: Pair {
                    worker: key.0,
                    machine: key.1,
                    machine_class: verdict.machine_class.clone(),
                },
                level: level_name(verdict.level),
                phase: verdict.phase,
                reason: verdict.reason.clone(),
            });
        }
        *last = now;
        out
    }
}

fn level_name(level: i32) -> String {
    proto::HazardLevel::try_from(level)
        .map(|l| l.as_str_name().to_string())
        .unwrap_or_else(|_| format!("LEVEL_{level}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(t: u64, verdicts: &[(u32, u32, proto::HazardLevel)]) -> proto::FrameVerdicts {
        proto::FrameVerdicts {
            frame: Some(proto::FrameRef {
                camera: "cam".into(),
                timestamp_ns: t,
                frame_index: 0,
            }),
            verdicts: verdicts
                .iter()
                .map(|&(w, m, l)| proto::Verdict {
                    worker_track_id: w,
                    machine_track_id: m,
                    machine_class: "excavator".into(),
                    level: l as i32,
                    phase: 1,
                    reason: "r".into(),
                    ..Default::default()
                })
                .collect(),
        }
    }

    #[test]
    fn a_pair_is_reported_when_it_appears_changes_and_comes_back() {
        use proto::HazardLevel::*;
        let mut c = Changes::default();
        let levels = |c: &mut Changes, t, v: &[(u32, u32, proto::HazardLevel)]| -> Vec<String> {
            c.frame(0, &frame(t, v))
                .into_iter()
                .map(|x| x.level)
                .collect()
        };
        assert_eq!(levels(&mut c, 1, &[(1, 2, Safe)]), ["SAFE"]);
        assert!(levels(&mut c, 2, &[(1, 2, Safe)]).is_empty());
        assert_eq!(levels(&mut c, 3, &[(1, 2, Hazardous)]), ["HAZARDOUS"]);
        assert!(levels(&mut c, 4, &[]).is_empty());
        assert_eq!(levels(&mut c, 5, &[(1, 2, Hazardous)]), ["HAZARDOUS"]);
        let line = c.frame(3, &frame(6, &[(1, 2, Cautious)]))[0].json();
        let back: VerdictChange = serde_json::from_str(&line).expect("json");
        assert_eq!((back.time_ns, back.segment, back.pair.machine), (6, 3, 2));
        assert_eq!(back.level, "CAUTIOUS");
    }
}
