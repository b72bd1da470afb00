//! The live view of `sitecap record --live` against the real RTSP server: a WebSocket client
//! speaking the Foxglove WebSocket protocol (`foxglove.sdk.v1`, once `foxglove.websocket.v1`)
//! reads the advertised channels, subscribes to a camera's
//! video and receives its units as message-data frames; and a client that subscribes and
//! never reads does not hold the recording up.

mod common;
use common::rtsp::*;
use common::*;
use prost::Message;
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::WebSocket;

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

fn record_live(site: &Path, out: &Path, port: u16, cams: &[String]) -> Child {
    let live = format!("127.0.0.1:{port}");
    sitecap()
        .args(["record", "--site", s(site), "--out", s(out)])
        .args(["--segment", "2s", "--live", &live])
        .args(cams)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sitecap record")
}

/// Connects to the live view (retrying while the recorder starts), with the subprotocol.
fn connect(port: u16) -> Ws {
    let started = Instant::now();
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .expect("request");
        // The crate's server speaks the protocol under its current names (foxglove.sdk.v1,
        // v1.1); it refuses the legacy name alone with a 400. Offered both, it picks v1.
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            "foxglove.websocket.v1, foxglove.sdk.v1"
                .parse()
                .expect("header"),
        );
        match tungstenite::connect(req) {
            Ok((ws, resp)) => {
                let proto = resp.headers().get("Sec-WebSocket-Protocol");
                assert_eq!(proto.and_then(|v| v.to_str().ok()), Some("foxglove.sdk.v1"));
                if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                    s.set_read_timeout(Some(Duration::from_secs(10)))
                        .expect("timeout");
                }
                return ws;
            }
            Err(_) if started.elapsed() < Duration::from_secs(20) => {
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => panic!("cannot connect to the live view on {port}: {e}"),
        }
    }
}

/// Reads text messages until `topic` is advertised; returns its channel id.
fn advertised(ws: &mut Ws, topic: &str) -> (u64, serde_json::Value) {
    let mut all = advertised_all(ws, &[topic]);
    all.remove(0)
}

/// Reads text messages until every topic of `topics` is advertised (in one advertise or
/// several); their channel ids and descriptions, in the order asked.
fn advertised_all(ws: &mut Ws, topics: &[&str]) -> Vec<(u64, serde_json::Value)> {
    let mut seen = std::collections::BTreeMap::new();
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(20) {
        let msg = ws.read().expect("read");
        let tungstenite::Message::Text(text) = msg else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_str(text.as_str()).expect("JSON");
        if v["op"] != "advertise" {
            continue;
        }
        for c in v["channels"].as_array().expect("channels") {
            let topic = c["topic"].as_str().expect("topic").to_string();
            seen.insert(topic, (c["id"].as_u64().expect("id"), c.clone()));
        }
        if topics.iter().all(|t| seen.contains_key(*t)) {
            return topics.iter().map(|t| seen[*t].clone()).collect();
        }
    }
    panic!("{topics:?} were not all advertised: {:?}", seen.keys());
}

fn subscribe(ws: &mut Ws, sub: u32, channel: u64) {
    let msg = serde_json::json!({
        "op": "subscribe",
        "subscriptions": [{"id": sub, "channelId": channel}],
    });
    ws.send(tungstenite::Message::Text(msg.to_string().into()))
        .expect("subscribe");
}

/// NAL unit types of an Annex B access unit.
fn nal_types(unit: &[u8]) -> Vec<u8> {
    unit.windows(4)
        .filter(|w| w[..3] == [0, 0, 1])
        .map(|w| w[3] & 0x1f)
        .collect()
}

fn stop(child: Child) -> String {
    signal(&child, "-INT");
    let (ok, _, stderr) = finish(child);
    assert!(ok, "record failed: {stderr}");
    stderr
}

#[test]
fn a_websocket_client_subscribes_and_receives_the_cameras_units() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let server = Server::start(free_port(), &[]);
    let port = free_port();
    let cams = [format!("cctv1={}", server.url(""))];
    let child = record_live(&site_file(), &tmp.path().join("rec"), port, &cams);
    let mut ws = connect(port);
    let (channel, desc) = advertised(&mut ws, "/cam/cctv1/video");
    assert_eq!(desc["schemaName"], "foxglove.CompressedVideo", "{desc}");
    assert_eq!(desc["encoding"], "protobuf", "{desc}");
    subscribe(&mut ws, 7, channel);
    let mut units = Vec::new();
    while units.len() < 60 {
        let msg = ws.read().expect("a frame within 10 s");
        let tungstenite::Message::Binary(b) = msg else {
            continue;
        };
        assert_eq!(b[0], 0x01, "message data");
        let sub = u32::from_le_bytes(b[1..5].try_into().expect("4 bytes"));
        assert_eq!(sub, 7, "our subscription");
        let time = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
        let v = schemas::foxglove_types::CompressedVideo::decode(&b[13..]).expect("video");
        let stamp = v.timestamp.expect("timestamp");
        assert_eq!(
            time,
            stamp.sec() as u64 * 1_000_000_000 + stamp.nsec() as u64
        );
        assert_eq!(v.format, "h264");
        assert_eq!(v.frame_id, "cctv1");
        assert!(
            v.data.starts_with(&[0, 0, 0, 1]) || v.data.starts_with(&[0, 0, 1]),
            "Annex B"
        );
        units.push(v.data.to_vec());
    }
    let keys: Vec<_> = units.iter().filter(|u| nal_types(u).contains(&5)).collect();
    assert!(keys.len() >= 2, "a keyframe a second: {}", keys.len());
    for k in keys {
        let types = nal_types(k);
        assert!(
            types.contains(&7) && types.contains(&8),
            "SPS and PPS: {types:?}"
        );
    }
    drop(ws);
    let stderr = stop(child);
    assert!(stderr.contains("live view ws://127.0.0.1:"), "{stderr}");
    assert!(stderr.contains("messages served"), "{stderr}");
}

/// Each closed segment's span of `/cam/<cam>/video` (first and last unit, ns) and units.
fn spans(out: &Path, cam: &str) -> Vec<(u64, u64, u64)> {
    let topic = format!("/cam/{cam}/video");
    let mut v: Vec<(u64, u64, u64)> = listing(out)
        .iter()
        .filter(|n| n.ends_with(".mcap"))
        .map(|n| {
            let r = inspect(&out.join(n));
            let t = r["topics"]
                .as_array()
                .expect("topics")
                .iter()
                .find(|t| t["topic"] == topic.as_str())
                .cloned()
                .expect("video topic");
            let n = |k: &str| t[k].as_u64().expect("number");
            (n("first_ns"), n("last_ns"), n("message_count"))
        })
        .collect();
    v.sort();
    v
}

#[test]
fn a_client_that_never_reads_does_not_hold_up_the_recording() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let server = Server::start(free_port(), &[]);
    let port = free_port();
    let out = tmp.path().join("rec");
    let cams = [
        format!("cctv1={}", server.url("")),
        format!("uav1={}", server.url("")),
    ];
    let child = record_live(&two_camera_site(tmp.path()), &out, port, &cams);
    // Subscribed to both cameras, then never read again: its queue on the server fills.
    let mut slow = connect(port);
    let channels = advertised_all(&mut slow, &["/cam/cctv1/video", "/cam/uav1/video"]);
    for (sub, (channel, _)) in channels.into_iter().enumerate() {
        subscribe(&mut slow, sub as u32 + 1, channel);
    }
    let started = Instant::now();
    std::thread::sleep(Duration::from_secs(9));
    let elapsed = started.elapsed().as_secs_f64();
    let stderr = stop(child);
    drop(slow);
    for cam in ["cctv1", "uav1"] {
        let segs = spans(&out, cam);
        assert!(segs.len() >= 4, "{cam}: {} segments: {stderr}", segs.len());
        let units: u64 = segs.iter().map(|s| s.2).sum();
        // 25 fps all along: the recording was not held up by the client.
        assert!(
            units as f64 >= 20.0 * elapsed,
            "{cam}: {units} units in {elapsed:.1} s: {stderr}"
        );
        // Every segment between the first (which starts at the camera's first keyframe) and
        // the last (cut by the stop) closes on time: at the camera's first keyframe at or
        // after each 2 s boundary, so 2 s of units give or take its 1 s group of pictures.
        for (first, last, n) in &segs[1..segs.len() - 1] {
            let span = (last - first) as f64 / 1e9;
            assert!(
                (0.9..3.1).contains(&span) && *n >= 20,
                "{cam}: a segment of {span:.2} s and {n} units: {segs:?}"
            );
        }
    }
    assert!(stderr.contains("live view ws://"), "{stderr}");
}

/// 4 s of testsrc2 at 320x240 and 10 fps, a keyframe a second (the monitor's detector
/// keeps up with it on a shared CI core).
fn small_clip(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("small.mp4");
    h264_clip(&p, "320x240", 10, 4);
    p
}

/// The run each closed segment got, from the monitor's summary lines
/// (`segment I SEGMENT: run RUN (HOW)`): (segment, run, how).
fn summary_runs(stderr: &str) -> Vec<(String, String, String)> {
    stderr
        .lines()
        .filter_map(|l| {
            let rest = l.strip_prefix("segment ")?;
            let (_, rest) = rest.split_once(' ')?;
            let (seg, rest) = rest.split_once(": run ")?;
            let (run, how) = rest.split_once(" (")?;
            Some((seg.into(), run.into(), how.trim_end_matches(')').into()))
        })
        .collect()
}

#[test]
fn monitor_on_an_rtsp_camera_writes_each_segments_run_equal_to_its_offline_replay() {
    if !server_available() {
        return;
    }
    let tmp = tempfile::tempdir().expect("tmp");
    let clip = small_clip(tmp.path());
    let mount = format!("small={}", clip.display());
    let server = Server::start(free_port(), &["--mount", &mount]);
    let out = tmp.path().join("rec");
    let pipeline = root().join("examples/pipeline-v1.toml");
    let url = format!("rtsp://127.0.0.1:{}/small", server.port);
    let child = sitecap()
        .args(["monitor", "--pipeline", s(&pipeline)])
        .args([
            "--site",
            s(&site_file()),
            "--out",
            s(&out),
            "--segment",
            "2s",
        ])
        .arg(format!("cctv1={url}"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start sitecap monitor");
    std::thread::sleep(Duration::from_secs(8));
    let stderr = stop(child);
    let runs = summary_runs(&stderr);
    let segments: Vec<String> = listing(&out)
        .into_iter()
        .filter(|n| n.ends_with(".mcap"))
        .collect();
    assert!(runs.len() >= 3, "a run per segment: {stderr}");
    let live = runs.iter().filter(|r| r.2 == "live").count();
    assert!(live >= runs.len() - 1, "made live: {stderr}");
    for (i, (seg, run, _)) in runs.iter().enumerate() {
        let seg = Path::new(seg);
        let run = Path::new(run);
        assert_eq!(run.parent(), Some(out.as_path()), "beside the segment");
        let want = replay_with(seg, "v1", &tmp.path().join(format!("offline-{i}")));
        assert_eq!(run.file_name(), want.file_name(), "the same run id");
        assert!(
            std::fs::read(run).expect("run") == std::fs::read(&want).expect("offline"),
            "{} is byte for byte {}",
            run.display(),
            want.display()
        );
    }
    // Every closed segment has its run (the segments and their runs share --out).
    let sessions = segments
        .iter()
        .filter(|n| inspect(&out.join(n))["layer"] == "session")
        .count();
    assert_eq!(sessions, runs.len(), "{segments:?}\n{stderr}");
}
