//! Helpers shared by the end-to-end tests: running the real binary, finding the set-up's
//! Python and the shared data (`../shared/data`, which panics when absent: the tests that
//! need it are `#[ignore]`d and run with `--include-ignored`), and making small real image
//! folders.
#![allow(dead_code)]

pub mod rtsp;

use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
use opencv::{imgcodecs, imgproc};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A path as the `&str` a command line takes.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf8 path")
}

/// Panics unless every `models/<name>/<version>` is in the checkout: the reference models
/// ship in the repository, so an absent one is a broken checkout, never a reason to skip.
pub fn require_models(models: &[&str]) {
    for m in models {
        let card = root().join(format!("models/{m}/card.toml"));
        assert!(
            card.is_file(),
            "{} is absent: the reference models ship in the repository",
            card.display()
        );
    }
}

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn sitecap() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_sitecap"));
    c.env_remove("SITECAP_LOG");
    c
}

/// Runs sitecap with `args`, returning its output.
pub fn run(args: &[&str]) -> Output {
    sitecap().args(args).output().expect("sitecap runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs sitecap and insists it succeeds.
pub fn ok(args: &[&str]) -> String {
    let o = run(args);
    assert!(
        o.status.success(),
        "sitecap {args:?} failed:\n{}",
        stderr(&o)
    );
    stdout(&o)
}

/// Runs sitecap and insists it fails cleanly: exit code 1 (never a panic's 101), with
/// an error message containing every one of `needles`.
pub fn fails(args: &[&str], needles: &[&str]) -> String {
    let o = run(args);
    let err = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "sitecap {args:?} should fail with exit 1:\n{err}"
    );
    for n in needles {
        assert!(
            err.contains(n),
            "error for {args:?} should mention {n:?}:\n{err}"
        );
    }
    err
}

/// True under `make test`, where the set-up step has run and nothing it provides may be missing.
pub fn strict() -> bool {
    std::env::var_os("SITECAP_STRICT").is_some_and(|v| v == "1")
}

/// The set-up's Python (with the mcap readers), or None with a printed reason.
pub fn python() -> Option<PathBuf> {
    let p = root().join(".sitecap/venv/bin/python");
    if p.is_file() {
        return Some(p);
    }
    assert!(
        !strict(),
        "{} is missing: the set-up step did not run",
        p.display()
    );
    eprintln!("skipping: {} is missing; run `make setup`", p.display());
    None
}

/// `../shared/data/<rel>`. Panics when the shared data is absent: tests that need it are
/// marked `#[ignore = "needs ../shared/data"]`, so cargo reports them as ignored where the
/// data is missing, and `make test` runs them (`--include-ignored`) where it is present. An
/// ignored test run without the data fails here rather than passing without running.
pub fn shared_data(rel: &str) -> PathBuf {
    let p = root().join("../shared/data").join(rel);
    assert!(
        p.exists(),
        "{} is absent: this test needs the shared test data beside the checkout (../shared/data); without it, run the tests without --include-ignored",
        p.display()
    );
    p
}

/// OpenCV's sample video from Debian's opencv-doc (installed by the set-up step).
pub fn vtest_avi() -> Option<PathBuf> {
    let p = PathBuf::from("/usr/share/doc/opencv-doc/examples/data/vtest.avi");
    if p.is_file() {
        return Some(p);
    }
    assert!(
        !strict(),
        "{} is missing: the set-up step installs opencv-doc",
        p.display()
    );
    eprintln!("skipping: {} is missing; run `make setup`", p.display());
    None
}

/// Writes `n` real JPEG (or PNG) frames of size w x h into `dir`, each different, named
/// frame1.jpg ... frameN.jpg (unpadded, so natural sort matters).
pub fn make_frames(dir: &Path, n: usize, w: i32, h: i32, ext: &str) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).expect("mkdir");
    (1..=n)
        .map(|i| {
            let mut img =
                Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::new(40.0, 90.0, 30.0, 0.0))
                    .expect("mat");
            let x = (i as i32 * 7) % w.max(1);
            imgproc::rectangle(
                &mut img,
                opencv::core::Rect::new(x, h / 4, w / 5, h / 3),
                Scalar::new(0.0, 200.0, 255.0, 0.0),
                -1,
                imgproc::LINE_8,
                0,
            )
            .expect("draw");
            let p = dir.join(format!("frame{i}.{ext}"));
            imgcodecs::imwrite(p.to_str().expect("utf8"), &img, &Vector::new()).expect("imwrite");
            p
        })
        .collect()
}

pub fn site_file() -> PathBuf {
    root().join("examples/site.toml")
}

/// A site file with two cameras, for multi-camera tests.
pub fn two_camera_site(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(site_file()).expect("example site")
        .replace(
            "[[reference_objects]]",
            "[[cameras]]\nname = \"uav1\"\nkind = \"uav\"\nintrinsics = { fx = 800.0, fy = 800.0, cx = 80.0, cy = 60.0 }\n\n[[reference_objects]]",
        );
    let p = dir.join("two.toml");
    std::fs::write(&p, text).expect("write site");
    p
}

/// Parsed `sitecap inspect --json`.
pub fn inspect(path: &Path) -> serde_json::Value {
    let out = ok(&["inspect", "--json", path.to_str().expect("utf8")]);
    serde_json::from_str(&out).expect("inspect prints JSON")
}

/// Files in `dir` (names), sorted.
pub fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

pub fn sha256(path: &Path) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(std::fs::read(path).expect("read")))
}

/// Runs a Python script from tests/py with the set-up's venv.
pub fn python_script(py: &Path, script: &str, args: &[&str]) -> Output {
    Command::new(py)
        .arg(root().join("tests/py").join(script))
        .args(args)
        .output()
        .expect("python runs")
}

/// `sitecap simulate --scenario NAME --seed SEED --out DIR`: the session's and the
/// annotation layer's paths.
pub fn simulate(scenario: &str, seed: u32, dir: &Path) -> (PathBuf, PathBuf) {
    let out = ok(&[
        "simulate",
        "--scenario",
        scenario,
        "--seed",
        &seed.to_string(),
        "--out",
        dir.to_str().expect("utf8 path"),
    ]);
    let mut lines = out.lines().map(PathBuf::from);
    let session = lines.next().expect("the session's path");
    let gt = lines.next().expect("the annotations' path");
    (session, gt)
}

/// `sitecap replay` of one session with `examples/pipeline-NAME.toml`: the run's path.
pub fn replay_with(session: &Path, pipeline: &str, out: &Path) -> PathBuf {
    let p = root().join(format!("examples/pipeline-{pipeline}.toml"));
    let o = ok(&[
        "replay",
        "--session",
        session.to_str().expect("utf8 path"),
        "--pipeline",
        p.to_str().expect("utf8 path"),
        "--out",
        out.to_str().expect("utf8 path"),
    ]);
    PathBuf::from(o.lines().last().expect("the run's path"))
}

/// `sitecap replay` of `session` with `pipeline` and the model registry `models` into `out`,
/// on `threads` pool threads; the run file's path.
pub fn replay_registry(
    session: &Path,
    pipeline: &Path,
    models: &Path,
    out: &Path,
    threads: &str,
) -> PathBuf {
    let o = sitecap()
        .env("RAYON_NUM_THREADS", threads)
        .args(replay_args(
            s(session),
            s(pipeline),
            s(out),
            &["--models", s(models)],
        ))
        .output()
        .expect("runs");
    assert!(o.status.success(), "{}", stderr(&o));
    PathBuf::from(stdout(&o).lines().last().expect("run path").trim())
}

/// The arguments of `sitecap replay --session S --pipeline P --out DIR` and then `extra`.
pub fn replay_args<'a>(
    session: &'a str,
    pipeline: &'a str,
    out: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut a = vec![
        "replay",
        "--session",
        session,
        "--pipeline",
        pipeline,
        "--out",
        out,
    ];
    a.extend_from_slice(extra);
    a
}

/// `sitecap metrics --run RUN --gt GT --out OUT`, then `extra`; its stdout.
pub fn metrics_into(run: &Path, gt: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["metrics", "--run", s(run), "--gt", s(gt), "--out", s(out)];
    args.extend_from_slice(extra);
    ok(&args)
}

/// Copies the tree `from` into `to`, every file.
pub fn copy_tree(from: &Path, to: &Path) {
    copy_filtered(from, to, &|_| true);
}

fn copy_filtered(from: &Path, to: &Path, keep: &dyn Fn(&Path) -> bool) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_filtered(&p, &to.join(e.file_name()), keep);
        } else if keep(&p) {
            std::fs::copy(&p, to.join(e.file_name())).expect("copy");
        }
    }
}

/// A model registry in `dir` holding the shipped `models/` and the test models of
/// `tests/data/models/` (deliberately broken ones among them).
pub fn test_registry(dir: &Path) -> PathBuf {
    let model_files = |p: &Path| p.extension().is_some_and(|x| x == "onnx" || x == "toml");
    let reg = dir.join("models");
    copy_filtered(&root().join("models"), &reg, &model_files);
    copy_filtered(&root().join("tests/data/models"), &reg, &model_files);
    reg
}

/// Runs the ffmpeg CLI (quiet), insisting it succeeds (the set-up step installs Debian's).
pub fn ffmpeg(args: &[&str]) {
    let o = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(args)
        .output()
        .expect("ffmpeg runs (the set-up step installs Debian's ffmpeg)");
    assert!(
        o.status.success(),
        "ffmpeg {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}
