//! What the video crate's tests share: ffmpeg, the independent tool they check against,
//! and a small clip of moving gradients encoded by libx264.

// Each test file uses a part of this module.
#![allow(dead_code)]

use std::process::Command;
use video::encode::{EncodedUnit, H264Encoder};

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

/// Picture `i` of a `w`×`h` BGR24 clip: a gradient that moves one pixel a frame, so every
/// picture differs from the last.
pub fn gradient(w: u32, h: u32, i: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            out.extend_from_slice(&[((x + i) * 4) as u8, (y * 5) as u8, ((x + y + i) * 2) as u8]);
        }
    }
    out
}

/// `frames` gradient pictures encoded by libx264 with a keyframe every `gop`.
pub fn encoded_gradient(w: u32, h: u32, frames: u32, gop: u32) -> Vec<EncodedUnit> {
    let mut enc = H264Encoder::new(w, h, gop).expect("libx264");
    let mut units = Vec::new();
    for i in 0..frames {
        units.extend(enc.encode(&gradient(w, h, i)).expect("encodes"));
    }
    units.extend(enc.finish().expect("finishes"));
    units
}
