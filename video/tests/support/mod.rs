//! What the video crate's tests share: ffmpeg, the independent tool they check against.

use std::process::Command;

/// Runs Debian's ffmpeg quietly with `args`, failing the test with its message if it fails;
/// what it wrote to stdout.
pub fn ffmpeg(args: &[&str]) -> Vec<u8> {
    let o = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(args)
        .output()
        .expect("ffmpeg runs (the set-up step installs Debian's ffmpeg)");
    assert!(
        o.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o.stdout
}
