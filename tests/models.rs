//! `sitecap models` end to end: the project's own detector imported as a user's model whose
//! classes have COCO-style names (`person` where the site says `worker`), mapped back onto
//! the site's classes by the pipeline. Its boxes are the reference detector's, so the run
//! must be the reference run record for record: the `person` boxes are the workers of
//! proximity and verdicts. And the shared Ultralytics exports imported and replayed.

mod common;
use common::*;
use prost::Message;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A run's messages as (topic, log time, payload).
type Messages = Vec<(String, u64, Vec<u8>)>;
/// A run's metadata records by name.
type Metadata = BTreeMap<String, BTreeMap<String, String>>;

/// Every message of a run but its provenance (`/run/info`), and its metadata records.
fn messages(run: &Path) -> (Messages, Metadata) {
    let bytes = std::fs::read(run).expect("run");
    let mut meta = BTreeMap::new();
    for r in mcap::read::ChunkFlattener::new(&bytes).expect("mcap") {
        if let mcap::records::Record::Metadata(m) = r.expect("record") {
            meta.insert(m.name.clone(), m.metadata.clone());
        }
    }
    let mut named = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        if m.channel.topic != "/run/info" {
            named.push((m.channel.topic.clone(), m.log_time, m.data.into_owned()));
        }
    }
    (named, meta)
}

/// How many objects of each class the run's `/run/<camera>/objects` records hold.
fn object_classes(msgs: &[(String, u64, Vec<u8>)]) -> BTreeMap<String, usize> {
    let mut n = BTreeMap::new();
    for (topic, _, data) in msgs.iter().filter(|(t, _, _)| t.ends_with("/objects")) {
        let f = schemas::proto::FrameObjects::decode(data.as_slice()).expect(topic);
        for o in f.objects {
            *n.entry(o.class_name).or_default() += 1;
        }
    }
    n
}

fn pipeline(dir: &Path, name: &str, model: &str, classes: &str) -> PathBuf {
    let base = std::fs::read_to_string(root().join("examples/pipeline-v1.toml")).expect("v1");
    assert!(base.contains("model = \"detector@v1\""));
    let text = base.replace("model = \"detector@v1\"", &format!("model = \"{model}\""));
    let p = dir.join(format!("{name}.toml"));
    std::fs::write(&p, format!("{text}\n{classes}")).expect("write");
    p
}

fn replay(session: &Path, p: &Path, reg: &Path, out: &Path) -> PathBuf {
    let o = ok(&[
        "replay",
        "--session",
        s(session),
        "--pipeline",
        s(p),
        "--models",
        s(reg),
        "--out",
        s(out),
    ]);
    PathBuf::from(o.lines().last().expect("run path"))
}

const FULL_MAP: &str = "[detect.classes]\nperson = \"worker\"\nexcavator = \"excavator\"\n\"wheel loader\" = \"wheel loader\"\ntruck = \"truck\"\nrobot = \"robot\"\nfooting = \"footing\"\n";

#[test]
fn a_coco_named_person_becomes_a_worker_in_proximity_and_verdicts() {
    require_models(&["detector/v1"]);
    let tmp = tempfile::tempdir().expect("tmp");
    let t = tmp.path();
    let reg = t.join("reg");
    copy_tree(&root().join("models/detector"), &reg.join("detector"));
    let classes = t.join("coco-style.txt");
    std::fs::write(
        &classes,
        "person\nexcavator\nwheel loader\ntruck\nrobot\nfooting\n",
    )
    .expect("w");
    let model = root().join("models/detector/v1/model.onnx");
    let imported = ok(&[
        "models",
        "import",
        s(&model),
        "--name",
        "coco-style",
        "--version",
        "v1",
        "--classes",
        s(&classes),
        "--registry",
        s(&reg),
    ]);
    assert!(imported.trim_end().ends_with("coco-style/v1"), "{imported}");
    let shown = ok(&[
        "models",
        "show",
        "coco-style@v1",
        "--registry",
        s(&reg),
        "--json",
    ]);
    let card: serde_json::Value = serde_json::from_str(&shown).expect("json");
    assert_eq!(card["classes"][0], "person");
    assert_eq!(card["output"]["layout"], "yolov8");
    let listed = ok(&["models", "ls", "--registry", s(&reg)]);
    assert!(
        listed.contains("coco-style@v1") && listed.contains("detector@v1"),
        "{listed}"
    );

    let (session, _) = simulate("busy-site", 7, &t.join("sim"));
    let base = replay(
        &session,
        &pipeline(t, "base", "detector@v1", ""),
        &reg,
        &t.join("a"),
    );
    let mapped_p = pipeline(t, "mapped", "coco-style@v1", FULL_MAP);
    let mapped = replay(&session, &mapped_p, &reg, &t.join("b"));
    let (a, _) = messages(&base);
    let (b, meta) = messages(&mapped);
    let classes_of = object_classes(&b);
    assert!(
        classes_of.get("worker").copied().unwrap_or(0) > 50,
        "{classes_of:?}"
    );
    assert!(!classes_of.contains_key("person"));
    assert!(a.iter().any(|(t, _, _)| t.ends_with("/proximities")));
    assert!(a.iter().any(|(t, _, _)| t.ends_with("/verdicts")));
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x, y, "{} at {} differs", x.0, x.1);
    }
    assert_eq!(meta["sitecap.classes"]["person"], "mapped to worker");
    assert_eq!(meta["sitecap.classes"]["detections_dropped"], "0");

    // Robot left out: dropped, and counted.
    let dropping = FULL_MAP.replace("robot = \"robot\"\n", "");
    let dropped = replay(
        &session,
        &pipeline(t, "drop", "coco-style@v1", &dropping),
        &reg,
        &t.join("c"),
    );
    let (c, meta) = messages(&dropped);
    let robots = object_classes(&a).get("robot").copied().unwrap_or(0);
    assert!(robots > 0 && !object_classes(&c).contains_key("robot"));
    let n: u64 = meta["sitecap.classes"]["robot"]
        .strip_prefix("dropped ")
        .and_then(|n| n.parse().ok())
        .expect("a count");
    assert!(
        n as usize >= robots,
        "{n} dropped, {robots} robot objects in the reference run"
    );

    // No mapping: the model's names are not the site's.
    let args = |p: &Path, out: &Path| {
        vec![
            "replay".to_string(),
            "--session".into(),
            s(&session).into(),
            "--pipeline".into(),
            s(p).into(),
            "--models".into(),
            s(&reg).into(),
            "--out".into(),
            s(out).into(),
        ]
    };
    let unmapped = pipeline(t, "unmapped", "coco-style@v1", "");
    let a1 = args(&unmapped, &t.join("d"));
    let a1: Vec<&str> = a1.iter().map(String::as_str).collect();
    fails(
        &a1,
        &[
            "coco-style@v1's classes are not the site's",
            "(person)",
            "[detect.classes]",
        ],
    );
    let typo = pipeline(
        t,
        "typo",
        "coco-style@v1",
        &FULL_MAP.replace("\"worker\"", "\"workr\""),
    );
    let a2 = args(&typo, &t.join("e"));
    let a2: Vec<&str> = a2.iter().map(String::as_str).collect();
    fails(&a2, &["maps \"person\" onto \"workr\"", "site file lacks"]);
    let unknown = pipeline(
        t,
        "unknown",
        "coco-style@v1",
        "[detect.classes]\nhuman = \"worker\"\n",
    );
    let a3 = args(&unknown, &t.join("f"));
    let a3: Vec<&str> = a3.iter().map(String::as_str).collect();
    fails(
        &a3,
        &["maps \"human\", which detector coco-style@v1 does not have"],
    );
    for d in ["d", "e", "f"] {
        assert!(
            listing(&t.join(d)).iter().all(|f| !f.ends_with(".mcap")),
            "nothing written in {d}"
        );
    }
}

#[test]
fn imports_are_refused_cleanly_from_the_command_line() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bogus = tmp.path().join("bogus.onnx");
    std::fs::write(&bogus, "this is not protobuf at all \u{1}\u{2}").expect("w");
    let reg = tmp.path().join("reg");
    fails(
        &[
            "models",
            "import",
            s(&bogus),
            "--name",
            "x",
            "--version",
            "v1",
            "--registry",
            s(&reg),
        ],
        &["bogus.onnx", "not an ONNX model"],
    );
    assert!(!reg.join("x").exists());
}

fn shared_model(file: &str) -> PathBuf {
    let p = root().join("../shared/models/ultralytics").join(file);
    assert!(
        p.is_file(),
        "{} is absent: this test needs ../shared/models",
        p.display()
    );
    p
}

/// Every message of a run but its provenance, hashed: equal for equal detections.
fn records_digest(run: &Path) -> String {
    use sha2::{Digest, Sha256};
    let (msgs, _) = messages(run);
    let mut h = Sha256::new();
    for (t, time, d) in &msgs {
        h.update(t.as_bytes());
        h.update(time.to_le_bytes());
        h.update(d);
    }
    hex::encode(h.finalize())
}

/// Ultralytics' names for an untrained export are "0" … "79": COCO's person is "0".
const COCO_MAP: &str = "[detect.classes]\n\"0\" = \"worker\"\n\"7\" = \"truck\"\n";

#[test]
#[ignore = "needs ../shared/models/ultralytics and ../shared/data"]
fn the_shared_exports_import_and_replay_on_jpeg_and_video_sessions() {
    let tmp = tempfile::tempdir().expect("tmp");
    let t = tmp.path();
    let reg = t.join("reg");
    let frames = t.join("frames");
    make_frames(&frames, 6, 1280, 720, "jpg");
    let site = site_file();
    let jpeg = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&t.join("s1")),
        "--fps",
        "5",
        s(&frames),
    ]);
    let jpeg = PathBuf::from(jpeg.lines().last().expect("session"));
    // The site clip's first 2 s, as a passthrough (H.264 kept) and a re-encoded session.
    let clip = t.join("clip.mp4");
    let src = shared_data("construction/ppe_yolo/tests/videos/test.mp4");
    let o = std::process::Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-i",
            s(&src),
            "-t",
            "2",
            "-an",
            "-c:v",
            "copy",
            s(&clip),
        ])
        .output()
        .expect("ffmpeg");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ingest = |policy: &str, dir: &str| {
        let out = ok(&[
            "ingest",
            "--site",
            s(&site),
            "--out",
            s(&t.join(dir)),
            "--video",
            policy,
            s(&clip),
        ]);
        PathBuf::from(out.lines().last().expect("session"))
    };
    let video = ingest("reencode", "s2");
    let passthrough = ingest("passthrough", "s3");
    for file in ["yolov8n.onnx", "yolo11n.onnx", "yolov8n-dynamic.onnx"] {
        let name = file.trim_end_matches(".onnx");
        let model = shared_model(file);
        ok(&[
            "models",
            "import",
            s(&model),
            "--name",
            name,
            "--version",
            "v1",
            "--registry",
            s(&reg),
        ]);
        let p = pipeline(t, name, &format!("{name}@v1"), COCO_MAP);
        for (i, session) in [&jpeg, &video, &passthrough].iter().enumerate() {
            let run = replay(session, &p, &reg, &t.join(format!("{name}-{i}")));
            let (msgs, meta) = messages(&run);
            // This branch's replay reads JPEG frames only: the passthrough session (i = 2,
            // the H.264 stream on /cam/<c>/video) replays to a run with no frames until
            // replay decodes video sessions (another branch).
            let frames = msgs
                .iter()
                .filter(|(t, _, _)| t.ends_with("/objects"))
                .count();
            assert!(i == 2 || frames > 0, "{file} on session {i}");
            assert_eq!(meta["sitecap.classes"]["0"], "mapped to worker");
        }
    }
    // Batches on the dynamic export: the same records at batch 1 and 4, and the same file
    // at 1 and 2 frame threads.
    let one = pipeline(t, "b1", "yolov8n-dynamic@v1", COCO_MAP);
    let text = std::fs::read_to_string(&one).expect("p");
    let four = t.join("b4.toml");
    std::fs::write(
        &four,
        text.replace("threads = 1\n", "threads = 1\nbatch = 4\n"),
    )
    .expect("w");
    let a = replay_registry(&video, &one, &reg, &t.join("x1"), "2");
    let b = replay_registry(&video, &four, &reg, &t.join("x4"), "2");
    let c = replay_registry(&video, &four, &reg, &t.join("x4-1"), "1");
    assert_eq!(
        records_digest(&a),
        records_digest(&b),
        "batch 4 changes the records"
    );
    assert_eq!(sha256(&b), sha256(&c), "thread count changes the run file");
    let (_, meta) = messages(&b);
    assert_eq!(meta["sitecap.run"]["detect_batch"], "4");
    // A fixed-batch export cannot batch.
    let fixed = t.join("fixed.toml");
    std::fs::write(
        &fixed,
        text.replace("yolov8n-dynamic@v1", "yolov8n@v1")
            .replace("threads = 1\n", "threads = 1\nbatch = 4\n"),
    )
    .expect("w");
    fails(
        &[
            "replay",
            "--session",
            s(&video),
            "--pipeline",
            s(&fixed),
            "--models",
            s(&reg),
            "--out",
            s(&t.join("y")),
        ],
        &["a fixed batch", "dynamic batch axis"],
    );
}
