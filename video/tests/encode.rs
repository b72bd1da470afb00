//! libx264 through libavcodec for simulated sessions: the same pictures give the same
//! bytes, a keyframe (with its parameter sets) starts every group, and libavcodec decodes
//! every unit back into a picture close to what went in.

mod support;

use video::decode::starts_group;
use video::encode::H264Encoder;
use video::{BgrConverter, Codec, GroupDecoder};

const W: u32 = 64;
const H: u32 = 48;

fn encoded(frames: u32, gop: u32) -> Vec<video::encode::EncodedUnit> {
    support::encoded_gradient(W, H, frames, gop)
}

fn nal_types(data: &[u8]) -> Vec<u8> {
    data.windows(4)
        .filter(|w| w[..3] == [0, 0, 1])
        .map(|w| w[3] & 0x1f)
        .collect()
}

#[test]
fn the_same_pictures_give_the_same_bytes_in_groups_that_start_at_keyframes() {
    let (a, b) = (encoded(25, 10), encoded(25, 10));
    assert_eq!(a.len(), 25, "one unit per picture");
    let bytes = |u: &[video::encode::EncodedUnit]| -> Vec<u8> {
        u.iter().flat_map(|u| u.data.clone()).collect()
    };
    assert_eq!(bytes(&a), bytes(&b), "deterministic");
    assert_eq!(
        a.iter().map(|u| u.index).collect::<Vec<_>>(),
        (0..25).collect::<Vec<u64>>(),
        "no B-frames: encode order is picture order"
    );
    let keys: Vec<u64> = a.iter().filter(|u| u.keyframe).map(|u| u.index).collect();
    assert_eq!(
        keys,
        vec![0, 10, 20],
        "a keyframe every GOP, none from scene cuts"
    );
    for u in &a {
        assert_eq!(
            starts_group(Codec::H264, &u.data),
            u.keyframe,
            "unit {}",
            u.index
        );
        if u.keyframe {
            let t = nal_types(&u.data);
            assert!(
                t.contains(&7) && t.contains(&8),
                "SPS and PPS in keyframe {}: {t:?}",
                u.index
            );
        }
    }
    assert_ne!(
        bytes(&a),
        bytes(&encoded(25, 5)),
        "the GOP is a setting that counts"
    );
}

#[test]
fn libavcodec_decodes_every_unit_back_to_the_picture() {
    let units = encoded(12, 6);
    let mut conv = BgrConverter::new();
    let mut worst = 0.0f64;
    let mut decoded = 0;
    for group in units.chunk_by(|_, b| !b.keyframe) {
        let mut dec = GroupDecoder::new(Codec::H264).expect("decoder");
        let mut pictures = Vec::new();
        for u in group {
            pictures.extend(dec.push_pictures(u.index, u.index * 100_000_000, &u.data));
        }
        pictures.extend(dec.finish_pictures());
        for p in pictures {
            assert_eq!(p.failure(), None);
            let mut bgr = vec![0u8; (W * H * 3) as usize];
            conv.write(&p, &mut bgr).expect("converts");
            let want = support::gradient(W, H, p.index as u32);
            let err = bgr
                .iter()
                .zip(&want)
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
                .sum::<f64>()
                / bgr.len() as f64;
            worst = worst.max(err);
            decoded += 1;
        }
    }
    assert_eq!(decoded, 12);
    assert!(worst < 8.0, "mean absolute error {worst:.2} per channel");
}

#[test]
fn an_odd_picture_size_is_refused_with_the_fix() {
    let err = H264Encoder::new(65, 48, 10)
        .err()
        .expect("refused")
        .to_string();
    assert!(err.contains("even"), "{err}");
}
