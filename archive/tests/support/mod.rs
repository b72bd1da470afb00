//! Test support shared by the archive crate's tests and the program's `tests/archive.rs`:
//! a real S3 server process (moto's, from the set-up's Python environment) on a free
//! loopback port with IAM authentication on, a cutting proxy in front of it, and small
//! real sitecap layer files.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The workspace root.
pub fn workspace() -> PathBuf {
    let here = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if here.join("archive").is_dir() {
        here
    } else {
        here.parent()
            .expect("crate inside the workspace")
            .to_path_buf()
    }
}

/// The set-up's Python; panics when it is missing (`make setup` installs it).
pub fn python() -> PathBuf {
    let py = workspace().join(".sitecap/venv/bin/python");
    assert!(
        py.is_file(),
        "{} is missing: run `make setup` (it installs moto[server] and boto3 for the S3 tests)",
        py.display()
    );
    py
}

/// A moto S3 server process with IAM authentication on, a bucket and an access key.
pub struct S3Server {
    child: Child,
    pub endpoint: String,
    pub port: u16,
    pub bucket: String,
    pub access_key: String,
    pub secret_key: String,
}

pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn wait_for_port(port: u16, child: &mut Child) {
    let start = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        if let Ok(Some(status)) = child.try_wait() {
            panic!("the S3 server exited at start ({status}); is moto[server] installed? (`make setup`)");
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the S3 server did not listen on {port} in 60 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// The first four requests (user, policy, key, bucket) go unauthenticated; every later
/// one must be signed with the key made here.
const SETUP: &str = r#"
import boto3, json, sys
e = sys.argv[1]
iam = boto3.client("iam", endpoint_url=e, region_name="us-east-1", aws_access_key_id="setup", aws_secret_access_key="setup")
iam.create_user(UserName="sitecap")
iam.put_user_policy(UserName="sitecap", PolicyName="s3", PolicyDocument=json.dumps(
    {"Version": "2012-10-17", "Statement": [{"Effect": "Allow", "Action": "s3:*", "Resource": "*"}]}))
k = iam.create_access_key(UserName="sitecap")["AccessKey"]
s3 = boto3.client("s3", endpoint_url=e, region_name="us-east-1",
                  aws_access_key_id=k["AccessKeyId"], aws_secret_access_key=k["SecretAccessKey"])
s3.create_bucket(Bucket=sys.argv[2])
print(k["AccessKeyId"], k["SecretAccessKey"])
"#;

impl S3Server {
    pub fn start() -> S3Server {
        let port = free_port();
        let mut child = Command::new(python())
            .args([
                "-m",
                "moto.server",
                "-H",
                "127.0.0.1",
                "-p",
                &port.to_string(),
            ])
            .env("INITIAL_NO_AUTH_ACTION_COUNT", "4")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start moto's S3 server");
        wait_for_port(port, &mut child);
        let endpoint = format!("http://127.0.0.1:{port}");
        let bucket = "sitecap-test".to_string();
        let out = Command::new(python())
            .args(["-c", SETUP, &endpoint, &bucket])
            .output()
            .expect("run the S3 set-up script");
        assert!(
            out.status.success(),
            "S3 set-up failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let mut words = text.split_whitespace();
        let access_key = words.next().expect("an access key").to_string();
        let secret_key = words.next().expect("a secret key").to_string();
        S3Server {
            child,
            endpoint,
            port,
            bucket,
            access_key,
            secret_key,
        }
    }

    /// The environment a client of this server runs with (through `endpoint`).
    pub fn env(&self, endpoint: &str) -> Vec<(String, String)> {
        vec![
            ("AWS_ENDPOINT_URL".into(), endpoint.into()),
            ("AWS_REGION".into(), "us-east-1".into()),
            ("AWS_ACCESS_KEY_ID".into(), self.access_key.clone()),
            ("AWS_SECRET_ACCESS_KEY".into(), self.secret_key.clone()),
            ("SITECAP_S3_RETRIES".into(), "1".into()),
        ]
    }

    /// Sets this process's AWS variables to reach the server through `endpoint`.
    pub fn export(&self, endpoint: &str) {
        for (k, v) in self.env(endpoint) {
            // SAFETY: tests that call this hold ENV_LOCK, so no other thread reads the
            // environment while it changes.
            unsafe { std::env::set_var(k, v) };
        }
    }

    pub fn uri(&self, prefix: &str) -> String {
        format!("s3://{}/{prefix}", self.bucket)
    }
}

impl Drop for S3Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Serialises the tests of one binary that set the process environment.
pub static ENV_LOCK: Mutex<()> = Mutex::new(());

/// A TCP proxy in front of a server that can cut every connection once some bytes have
/// gone through, and refuse new ones: to the client, the server has died mid-request.
pub struct CuttingProxy {
    pub port: u16,
    forwarded: Arc<AtomicU64>,
    cut_after: Arc<AtomicU64>,
    down: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
}

impl CuttingProxy {
    pub fn start(target: u16) -> CuttingProxy {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind the proxy");
        let port = listener.local_addr().expect("proxy address").port();
        let p = CuttingProxy {
            port,
            forwarded: Arc::new(AtomicU64::new(0)),
            cut_after: Arc::new(AtomicU64::new(u64::MAX)),
            down: Arc::new(AtomicBool::new(false)),
            open: Arc::new(Mutex::new(Vec::new())),
        };
        let (forwarded, cut_after, down, open) = (
            p.forwarded.clone(),
            p.cut_after.clone(),
            p.down.clone(),
            p.open.clone(),
        );
        std::thread::spawn(move || {
            for client in listener.incoming().flatten() {
                if down.load(Ordering::SeqCst) {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(server) = TcpStream::connect(("127.0.0.1", target)) else {
                    continue;
                };
                if let Ok(mut o) = open.lock() {
                    o.extend(client.try_clone().ok());
                    o.extend(server.try_clone().ok());
                }
                pipe(
                    client.try_clone(),
                    server.try_clone(),
                    forwarded.clone(),
                    cut_after.clone(),
                    down.clone(),
                    open.clone(),
                );
                pipe(
                    server.try_clone(),
                    client.try_clone(),
                    Arc::new(AtomicU64::new(0)),
                    Arc::new(AtomicU64::new(u64::MAX)),
                    down.clone(),
                    open.clone(),
                );
            }
        });
        p
    }

    pub fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Kills every connection once `bytes` more have gone to the server.
    pub fn cut_after(&self, bytes: u64) {
        self.cut_after.store(
            self.forwarded.load(Ordering::SeqCst) + bytes,
            Ordering::SeqCst,
        );
    }

    pub fn is_down(&self) -> bool {
        self.down.load(Ordering::SeqCst)
    }

    /// Refuses every new connection from now on (until [`CuttingProxy::restore`]).
    pub fn go_down(&self) {
        self.down.store(true, Ordering::SeqCst);
    }

    /// Lets connections through again.
    pub fn restore(&self) {
        self.cut_after.store(u64::MAX, Ordering::SeqCst);
        self.down.store(false, Ordering::SeqCst);
    }
}

fn pipe(
    from: std::io::Result<TcpStream>,
    to: std::io::Result<TcpStream>,
    counter: Arc<AtomicU64>,
    cut_after: Arc<AtomicU64>,
    down: Arc<AtomicBool>,
    open: Arc<Mutex<Vec<TcpStream>>>,
) {
    let (Ok(mut from), Ok(mut to)) = (from, to) else {
        return;
    };
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 64 << 10];
        loop {
            let n = match from.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => n,
            };
            if down.load(Ordering::SeqCst) || to.write_all(&buf[..n]).is_err() {
                break;
            }
            let total = counter.fetch_add(n as u64, Ordering::SeqCst) + n as u64;
            if total >= cut_after.load(Ordering::SeqCst) {
                down.store(true, Ordering::SeqCst);
                if let Ok(mut o) = open.lock() {
                    for s in o.drain(..) {
                        let _ = s.shutdown(Shutdown::Both);
                    }
                }
                break;
            }
        }
        let _ = to.shutdown(Shutdown::Write);
    });
}

/// Checks that `r` is an error whose message says every one of `needles`.
pub fn assert_refused<T>(r: Result<T, archive::ArchiveError>, needles: &[&str]) {
    let err = r.err().expect("refused").to_string();
    assert!(needles.iter().all(|n| err.contains(n)), "{err}");
}

/// Writes a file that is valid MCAP but no sitecap layer: `messages` one-byte messages on
/// `/x`, with or without a summary section.
pub fn write_foreign(path: &Path, messages: u64, summary: bool) {
    let opts = mcap::WriteOptions::new()
        .emit_summary_records(summary)
        .emit_summary_offsets(summary);
    let file = std::fs::File::create(path).expect("create");
    let mut w = opts.create(std::io::BufWriter::new(file)).expect("writer");
    let ch = w
        .add_channel(0, "/x", "raw", &Default::default())
        .expect("channel");
    for i in 0..messages {
        let header = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: i as u32,
            log_time: i,
            publish_time: 0,
        };
        w.write_to_known_channel(&header, b"x").expect("message");
    }
    w.finish().expect("finish");
}

/// `n` pseudo-random bytes (xorshift from `state`): they do not compress, like JPEG frames.
fn noise(state: &mut u64, n: usize) -> Vec<u8> {
    (0..n)
        .map(|_| {
            *state ^= *state << 13;
            *state ^= *state >> 7;
            *state ^= *state << 17;
            *state as u8
        })
        .collect()
}

/// What [`write_session`] writes: a site, its cameras (name, kind), the first frame's
/// time, `frames` messages of `payload` bytes per camera, in chunks of `chunk` bytes. The
/// default is the smallest session a test needs: one cctv camera, five 1 kB frames.
#[derive(Clone, Copy)]
pub struct Spec<'a> {
    pub site: &'a str,
    pub cameras: &'a [(&'a str, &'a str)],
    pub start_ns: u64,
    pub frames: u64,
    pub payload: usize,
    pub chunk: u64,
}

impl Default for Spec<'_> {
    fn default() -> Self {
        Spec {
            site: "n",
            cameras: &[("c", "cctv")],
            start_ns: 1,
            frames: 5,
            payload: 1000,
            chunk: 1 << 20,
        }
    }
}

/// Writes a small real session layer: `/session/info` with the cameras, and the frames of
/// `spec` on each camera's image topic. Returns its path, named by its id.
pub fn write_session(dir: &Path, spec: Spec<'_>) -> PathBuf {
    let Spec {
        site,
        cameras,
        start_ns,
        frames,
        payload,
        chunk,
    } = spec;
    use schemas::layer::{layer_record, Layer, LAYER_RECORD};
    use schemas::writer::{LayerOptions, LayerWriter};
    std::fs::create_dir_all(dir).expect("mkdir");
    let opts = LayerOptions {
        chunk_size: chunk,
        ..LayerOptions::for_frames()
    };
    let mut w = LayerWriter::create(dir, "session", &opts).expect("create");
    let info = schemas::proto::SessionInfo {
        site_id: site.into(),
        site_name: format!("{site} site"),
        start_time_ns: start_ns,
        cameras: cameras
            .iter()
            .map(|(name, kind)| schemas::proto::CameraInfo {
                name: (*name).into(),
                kind: (*kind).into(),
                topic: schemas::topics::camera_image(name),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let ch = w
        .sitecap_channel::<schemas::proto::SessionInfo>(schemas::topics::SESSION_INFO)
        .expect("channel");
    w.write_sitecap(ch, start_ns, &info).expect("write info");
    let image_channels: Vec<u16> = cameras
        .iter()
        .map(|(name, _)| {
            w.foxglove_channel::<schemas::foxglove_types::CompressedImage>(
                &schemas::topics::camera_image(name),
            )
            .expect("image channel")
        })
        .collect();
    let mut state = start_ns ^ 0x9e37_79b9_7f4a_7c15;
    let mut scratch = Vec::new();
    for f in 0..frames {
        for ch in &image_channels {
            let data = noise(&mut state, payload);
            let img = schemas::foxglove_types::CompressedImage {
                data: data.into(),
                format: "jpeg".into(),
                ..Default::default()
            };
            w.write_foxglove(*ch, start_ns + f * 100_000_000, &img, &mut scratch)
                .expect("write frame");
        }
    }
    w.metadata(LAYER_RECORD, layer_record(Layer::Session, &[]))
        .expect("metadata");
    let done = w.finish().expect("finish");
    let sha = done.sha256.clone();
    done.persist(&dir.join(format!("{sha}.mcap")))
        .expect("persist")
}

/// Writes a session layer whose chunks each hold one camera (a chunk is closed after each
/// camera's block of `block` frames), as a recorder with one chunk stream per camera
/// writes; chunks of different cameras overlap in time, as MCAP allows.
pub fn write_session_per_camera_chunks(
    dir: &Path,
    cameras: &[&str],
    frames: u64,
    block: u64,
    payload: usize,
) -> PathBuf {
    use schemas::layer::{layer_record, Layer, LAYER_RECORD};
    use std::collections::BTreeMap;
    std::fs::create_dir_all(dir).expect("mkdir");
    let tmp = dir.join(".per-camera.mcap.partial");
    let file = std::io::BufWriter::new(std::fs::File::create(&tmp).expect("create"));
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(None)
        .create(file)
        .expect("writer");
    let info_schema = w
        .add_schema(
            "sitecap.SessionInfo",
            "protobuf",
            &schemas::descriptor::schema_for("sitecap.SessionInfo").expect("descriptor"),
        )
        .expect("schema");
    let info_ch = w
        .add_channel(
            info_schema,
            schemas::topics::SESSION_INFO,
            "protobuf",
            &BTreeMap::new(),
        )
        .expect("channel");
    let info = schemas::proto::SessionInfo {
        site_id: "east".into(),
        cameras: cameras
            .iter()
            .map(|c| schemas::proto::CameraInfo {
                name: (*c).into(),
                kind: "cctv".into(),
                ..Default::default()
            })
            .collect(),
        ..Default::default()
    };
    let header = |channel_id, t| mcap::records::MessageHeader {
        channel_id,
        sequence: 0,
        log_time: t,
        publish_time: t,
    };
    w.write_to_known_channel(&header(info_ch, 0), &prost::Message::encode_to_vec(&info))
        .expect("info");
    let channels: Vec<u16> = cameras
        .iter()
        .map(|c| {
            w.add_channel(
                0,
                &schemas::topics::camera_image(c),
                "raw",
                &BTreeMap::new(),
            )
            .expect("channel")
        })
        .collect();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    for start in (0..frames).step_by(block as usize) {
        for ch in &channels {
            for f in start..(start + block).min(frames) {
                let data = noise(&mut state, payload);
                w.write_to_known_channel(&header(*ch, 1 + f * 100_000_000), &data)
                    .expect("frame");
            }
            w.flush().expect("close the chunk");
        }
    }
    w.write_metadata(&mcap::records::Metadata {
        name: LAYER_RECORD.into(),
        metadata: layer_record(Layer::Session, &[]),
    })
    .expect("metadata");
    w.finish().expect("finish");
    drop(w);
    let sha = sha256(&tmp);
    let dest = dir.join(format!("{sha}.mcap"));
    std::fs::rename(&tmp, &dest).expect("rename");
    dest
}

/// Writes an annotation layer of `session_id` named `name`.
pub fn write_annotations(dir: &Path, session_id: &str, name: &str) -> PathBuf {
    use schemas::layer::{layer_record, Layer, LAYER_RECORD};
    use schemas::writer::{LayerOptions, LayerWriter};
    let mut w = LayerWriter::create(dir, name, &LayerOptions::default()).expect("create");
    let ch = w
        .sitecap_channel::<schemas::proto::AnnotationInfo>(schemas::topics::GT_INFO)
        .expect("channel");
    let info = schemas::proto::AnnotationInfo {
        session_id: session_id.into(),
        name: name.into(),
        source_format: "coco".into(),
        ..Default::default()
    };
    w.write_sitecap(ch, 1, &info).expect("write");
    w.metadata(
        LAYER_RECORD,
        layer_record(Layer::Annotations, &[("session_id", session_id.into())]),
    )
    .expect("metadata");
    let done = w.finish().expect("finish");
    done.persist(&dir.join(format!("{name}.gt.mcap")))
        .expect("persist")
}

/// Writes a run of `session_id` with one detector model.
pub fn write_run(
    dir: &Path,
    session_id: &str,
    run_id: &str,
    model: (&str, &str),
    gt_sha: &str,
) -> PathBuf {
    use schemas::layer::{layer_record, Layer, LAYER_RECORD};
    use schemas::writer::{LayerOptions, LayerWriter};
    let mut w = LayerWriter::create(dir, run_id, &LayerOptions::default()).expect("create");
    let ch = w
        .sitecap_channel::<schemas::proto::RunInfo>(schemas::topics::RUN_INFO)
        .expect("channel");
    let info = schemas::proto::RunInfo {
        run_id: run_id.into(),
        session_id: session_id.into(),
        pipeline_sha256: "b".repeat(64),
        models: vec![schemas::proto::ModelRef {
            stage: "detect".into(),
            name: model.0.into(),
            version: model.1.into(),
            sha256: format!("{:0>64}", model.1),
        }],
        inputs: vec![schemas::proto::InputLayer {
            role: "tracks".into(),
            sha256: gt_sha.into(),
            path: String::new(),
        }],
        ..Default::default()
    };
    w.write_sitecap(ch, 1, &info).expect("write");
    w.metadata(
        LAYER_RECORD,
        layer_record(
            Layer::Run,
            &[("session_id", session_id.into()), ("run_id", run_id.into())],
        ),
    )
    .expect("metadata");
    let done = w.finish().expect("finish");
    done.persist(&dir.join(format!("{run_id}.mcap")))
        .expect("persist")
}

/// sha256 of a file.
pub fn sha256(path: &Path) -> String {
    archive::store::hash_path(path).expect("hash").0
}
