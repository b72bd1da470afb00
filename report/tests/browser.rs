//! The fixture report in a real browser: headless Chromium parses the page, and its DOM
//! must still hold every section and the plots; a screenshot is kept as an artefact
//! (`target/test-artifacts/report-fixture.png`, with the page beside it as
//! `report-fixture.html`) for a person to look at.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const LIMIT: Duration = Duration::from_secs(60);

/// Runs chromium headless with `args`, killing it after [`LIMIT`].
fn chromium(profile: &Path, args: &[String]) -> Output {
    let mut child = Command::new(CHROMIUM)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        // A profile of its own, so a parallel run or a desktop session cannot lock it.
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start chromium");
    let start = Instant::now();
    // Pipes are drained on other threads so a chatty chromium cannot block on a full pipe.
    let mut out = child.stdout.take().expect("stdout");
    let mut err = child.stderr.take().expect("stderr");
    let out_t = std::thread::spawn(move || {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut out, &mut v).map(|_| v)
    });
    let err_t = std::thread::spawn(move || {
        let mut v = Vec::new();
        std::io::Read::read_to_end(&mut err, &mut v).map(|_| v)
    });
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        if start.elapsed() > LIMIT {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium {args:?} ran past {LIMIT:?}");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    Output {
        status,
        stdout: out_t.join().expect("stdout thread").unwrap_or_default(),
        stderr: err_t.join().expect("stderr thread").unwrap_or_default(),
    }
}

fn artefact_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is target/tmp; the artefact goes beside it, where it is kept.
    let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
    tmp.parent().unwrap_or(tmp).join("test-artifacts")
}

#[test]
fn chromium_renders_every_section_and_a_screenshot() {
    if !Path::new(CHROMIUM).exists() {
        if std::env::var("SITECAP_STRICT").as_deref() == Ok("1") {
            panic!("SITECAP_STRICT=1 and {CHROMIUM} is not installed");
        }
        println!("skipping: chromium not installed");
        return;
    }
    let f = common::full();
    let html = report::render(&f.metrics, Some(&f.compare)).expect("render");
    // The page is kept beside the screenshot, so a person can open what was checked.
    let dir = artefact_dir();
    std::fs::create_dir_all(&dir).expect("artefact dir");
    let page = dir.join("report-fixture.html");
    std::fs::write(&page, &html).expect("write page");
    let url = format!("file://{}", page.display());
    let profile = tempfile::tempdir().expect("profile");

    let dump = chromium(profile.path(), &["--dump-dom".into(), url.clone()]);
    let dom = String::from_utf8_lossy(&dump.stdout);
    assert!(
        dump.status.success(),
        "chromium --dump-dom failed: {}",
        String::from_utf8_lossy(&dump.stderr)
    );
    for id in report::SECTION_IDS {
        assert!(
            dom.contains(&format!("id=\"{id}\"")),
            "DOM lacks section {id}"
        );
    }
    assert!(dom.contains("<svg"), "DOM has no svg");
    assert!(!dom.contains("<script>alert"), "escaped text stays text");

    let png = dir.join("report-fixture.png");
    let _ = std::fs::remove_file(&png);
    let shot = chromium(
        profile.path(),
        &[
            format!("--screenshot={}", png.display()),
            "--window-size=1280,4000".into(),
            url,
        ],
    );
    assert!(
        shot.status.success(),
        "chromium --screenshot failed: {}",
        String::from_utf8_lossy(&shot.stderr)
    );
    let bytes = std::fs::read(&png).expect("screenshot written");
    assert!(bytes.len() > 1000, "screenshot is {} bytes", bytes.len());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "a PNG");
    println!("screenshot: {}", png.display());
}
