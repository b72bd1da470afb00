//! A `foxglove.CompressedImage` message built around an image already in its buffer.
//!
//! Why: for a folder of JPEG frames the image is most of the message, and encoding it the
//! usual way copies every frame once more on the writer's thread, which is the busiest one
//! (docs/decisions.md). The source leaves room before the image; the writer puts the fields
//! that come before `data` there and appends the rest. The bytes are exactly those of the
//! `foxglove` crate's encoder (fields in tag order, empty fields left out), and a test holds
//! the two together.

/// Bytes a source leaves free before an image: the timestamp (tag, length, two tagged
/// varints of at most 5 bytes) and the `data` field's tag and length (at most 10 bytes).
pub const HEAD_ROOM: usize = 2 + 2 * (1 + 5) + 1 + 10;

/// A copy of `image` with the room before it: for sources whose image is produced elsewhere
/// (an encoder's buffer), so their one copy also saves the writer's.
pub fn with_head_room(image: &[u8]) -> Vec<u8> {
    let mut data = Vec::with_capacity(HEAD_ROOM + image.len() + 64);
    data.resize(HEAD_ROOM, 0);
    data.extend_from_slice(image);
    data
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_string(out: &mut Vec<u8>, tag: u8, s: &str) {
    if !s.is_empty() {
        out.push(tag);
        put_varint(out, s.len() as u64);
        out.extend_from_slice(s.as_bytes());
    }
}

/// Frames the image `buf[image_at..]` as a CompressedImage at `log_time_ns` and returns where
/// the message starts in `buf`, or `None` when the room before the image is too small (the
/// caller then encodes the usual way).
pub fn frame_in_place(
    buf: &mut Vec<u8>,
    image_at: usize,
    log_time_ns: u64,
    frame_id: &str,
    format: &str,
) -> Option<usize> {
    let (sec, nsec) = (
        (log_time_ns / 1_000_000_000) as u32,
        (log_time_ns % 1_000_000_000) as u32,
    );
    let image_len = buf.len().checked_sub(image_at)?;
    let mut stamp = Vec::with_capacity(12);
    if sec != 0 {
        stamp.push(0x08);
        put_varint(&mut stamp, u64::from(sec));
    }
    if nsec != 0 {
        stamp.push(0x10);
        put_varint(&mut stamp, u64::from(nsec));
    }
    let mut head = Vec::with_capacity(HEAD_ROOM);
    head.push(0x0a); // 1: timestamp
    put_varint(&mut head, stamp.len() as u64);
    head.extend_from_slice(&stamp);
    if image_len > 0 {
        head.push(0x12); // 2: data
        put_varint(&mut head, image_len as u64);
    }
    let start = image_at.checked_sub(head.len())?;
    buf[start..image_at].copy_from_slice(&head);
    put_string(buf, 0x1a, format); // 3: format
    put_string(buf, 0x22, frame_id); // 4: frame_id
    Some(start)
}

#[cfg(test)]
mod tests {
    use super::*;
    use schemas::foxglove_types::Encode;
    use schemas::foxglove_types::{CompressedImage, Timestamp};

    fn by_foxglove(ns: u64, frame_id: &str, format: &str, image: &[u8]) -> Vec<u8> {
        let msg = CompressedImage {
            timestamp: Some(Timestamp::new(
                (ns / 1_000_000_000) as u32,
                (ns % 1_000_000_000) as u32,
            )),
            frame_id: frame_id.to_string(),
            data: image.to_vec().into(),
            format: format.to_string(),
        };
        let mut out = Vec::new();
        msg.encode(&mut out).expect("encode");
        out
    }

    #[test]
    fn same_bytes_as_the_foxglove_encoder() {
        let big: Vec<u8> = (0..3_000_000u32).map(|i| (i % 251) as u8).collect();
        let cases: [(u64, &str, &str, &[u8]); 6] = [
            (1_765_000_000_123_456_789, "cctv1", "jpeg", b"\xff\xd8 tiny"),
            (0, "cam", "png", b"x"),
            (5_000_000_000, "", "jpeg", b"exact second"),
            (999, "a-very-long-camera-name-for-a-test", "", b"nanos only"),
            (
                u64::from(u32::MAX) * 1_000_000_000 + 1,
                "c",
                "webp",
                &big[..200],
            ),
            (1_765_000_000_000_000_001, "uav1", "jpeg", &big),
        ];
        for (ns, id, format, image) in cases {
            let room = HEAD_ROOM;
            let mut buf = vec![0xEE; room];
            buf.extend_from_slice(image);
            let start = frame_in_place(&mut buf, room, ns, id, format).expect("room");
            assert_eq!(
                buf[start..],
                by_foxglove(ns, id, format, image)[..],
                "{ns} {id:?}"
            );
        }
    }

    #[test]
    fn too_little_room_is_refused() {
        let mut buf = b"\xff\xd8abc".to_vec();
        assert_eq!(frame_in_place(&mut buf, 0, 7, "cam", "jpeg"), None);
        assert_eq!(buf, b"\xff\xd8abc");
    }
}
