//! Decoders share one set of picture buffers: the buffers of pictures that outlived their
//! decoder serve the next decoder, and what it decodes into them is unchanged. (A test
//! file of its own, so no other test's decoding moves the process's buffer count.)

mod support;

use video::{BgrConverter, Codec, GroupDecoder, Picture};

const W: u32 = 96;
const H: u32 = 64;

/// Each group's pictures, decoded by a fresh decoder and all held until the group ends.
fn decode(group: &[video::encode::EncodedUnit]) -> Vec<Picture> {
    let mut dec = GroupDecoder::new(Codec::H264).expect("decoder");
    let mut pictures = Vec::new();
    for u in group {
        pictures.extend(dec.push_pictures(u.index, u.index * 40_000_000, &u.data));
    }
    pictures.extend(dec.finish_pictures());
    pictures
}

fn bgr(pictures: &[Picture]) -> Vec<Vec<u8>> {
    let mut conv = BgrConverter::new();
    pictures
        .iter()
        .map(|p| {
            let mut out = vec![0u8; (W * H * 3) as usize];
            conv.write(p, &mut out).expect("converts");
            out
        })
        .collect()
}

#[test]
fn the_next_decoder_reuses_the_buffers_of_pictures_that_outlived_their_decoder() {
    let units = support::encoded_gradient(W, H, 16, 8);
    let groups: Vec<_> = units.chunk_by(|_, b| !b.keyframe).collect();
    assert_eq!(groups.len(), 2, "two groups of 8");

    // The second group's pictures, decoded into fresh buffers, outlive their decoder and
    // are dropped.
    let fresh = decode(groups[1]);
    assert_eq!(fresh.len(), 8);
    let fresh_bgr = bgr(&fresh);
    let made = video::buffers_made();
    assert!(
        made >= 8 * 3,
        "three planes a picture, every picture held: {made}"
    );
    drop(fresh);

    // The first group, then the second again: each needs no more buffers at once than the
    // second did, and gets every one of them from the pools.
    drop(decode(groups[0]));
    let again = decode(groups[1]);
    assert_eq!(
        video::buffers_made(),
        made,
        "no fresh buffer for a later decoder"
    );
    // Buffers that held other pictures give the same pictures as fresh ones did.
    assert!(
        bgr(&again) == fresh_bgr,
        "the reused buffers changed the pictures"
    );
}
