//! The real RTSP server of the tests: GStreamer's (scripts/rtsp-server.py on Debian's
//! python3-gi), serving an ffmpeg-made H.264 clip in a loop on 127.0.0.1; and running
//! `sitecap` commands against it until they stop.

use super::*;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// GStreamer's RTSP server is there (the set-up step installs it); else skip, or fail under
/// SITECAP_STRICT.
pub fn server_available() -> bool {
    let ok = Command::new("/usr/bin/python3")
        .args(["-c", "import gi; gi.require_version('GstRtspServer', '1.0'); from gi.repository import GstRtspServer"])
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok || !strict(),
        "GStreamer's RTSP server (python3-gi) is missing: run the set-up step"
    );
    if !ok {
        eprintln!("skipping: GStreamer's RTSP server (python3-gi) is missing; run `make setup`");
    }
    ok
}

pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    l.local_addr().expect("addr").port()
}

/// A 1280x720 25 fps H.264 clip, a keyframe every second, made once per test binary.
pub fn clip() -> &'static Path {
    static CLIP: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    let (_, p) = CLIP.get_or_init(|| {
        let dir = tempfile::tempdir().expect("tmp");
        let p = dir.path().join("clip.mp4");
        h264_clip(&p, "1280x720", 25, 4);
        (dir, p)
    });
    p
}

/// `seconds` of testsrc2 at `size` and `rate` frames a second, as H.264 at `path`: a
/// keyframe every second and no B-frames, as a camera streaming RTSP sends it.
pub fn h264_clip(path: &Path, size: &str, rate: u32, seconds: u32) {
    let (src, gop, t) = (
        format!("testsrc2=size={size}:rate={rate}"),
        rate.to_string(),
        seconds.to_string(),
    );
    ffmpeg(&[
        "-f",
        "lavfi",
        "-i",
        &src,
        "-t",
        &t,
        "-c:v",
        "libx264",
        "-preset",
        "ultrafast",
        "-g",
        &gop,
        "-keyint_min",
        &gop,
        "-sc_threshold",
        "0",
        "-bf",
        "0",
        "-pix_fmt",
        "yuv420p",
        path.to_str().expect("utf8"),
    ]);
}

pub struct Server {
    pub child: Child,
    pub port: u16,
}

impl Server {
    /// The server on `port` with the test clip at `/cam` and an MJPEG stream at `/mjpeg`,
    /// and `extra` arguments.
    pub fn start(port: u16, extra: &[&str]) -> Server {
        let mount = format!("cam={}", clip().display());
        let mut args = vec!["--mount", &mount, "--mjpeg", "mjpeg"];
        args.extend_from_slice(extra);
        Server::serve(port, &args)
    }

    /// scripts/rtsp-server.py on `port` with `args`, once it says it is ready.
    pub fn serve(port: u16, args: &[&str]) -> Server {
        let mut child = Command::new("/usr/bin/python3")
            .arg(root().join("scripts/rtsp-server.py"))
            .args(["--port", &port.to_string()])
            .args(args)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the RTSP server");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("stdout"))
            .read_line(&mut line)
            .expect("server says ready");
        assert!(line.starts_with("ready"), "server: {line:?}");
        Server { child, port }
    }

    pub fn url(&self, creds: &str) -> String {
        format!("rtsp://{creds}127.0.0.1:{}/cam", self.port)
    }

    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub fn signal(child: &Child, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(ok.success());
}

/// Waits for the recorder to exit (at most 30 s); returns (success, stdout, stderr).
pub fn finish(child: Child) -> (bool, String, String) {
    let pid = child.id();
    let waiter = std::thread::spawn(move || child.wait_with_output().expect("wait"));
    let started = Instant::now();
    while !waiter.is_finished() {
        if started.elapsed() > Duration::from_secs(30) {
            let _ = Command::new("kill").args(["-9", &pid.to_string()]).status();
            panic!("sitecap record did not stop within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let o = waiter.join().expect("waiter");
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    (o.status.success(), text(&o.stdout), text(&o.stderr))
}
