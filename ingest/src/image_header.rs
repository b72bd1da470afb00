//! Reads the pixel size of a JPEG or PNG from its header, without decoding the image, so
//! frames kept byte for byte can still be checked for a consistent size at full speed.

/// (format, width, height) of an encoded image, or None if it is neither JPEG nor PNG.
pub fn sniff(bytes: &[u8]) -> Option<(&'static str, u32, u32)> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return png_size(bytes).map(|(w, h)| ("png", w, h));
    }
    if bytes.starts_with(&[0xFF, 0xD8]) {
        return jpeg_size(bytes).map(|(w, h)| ("jpeg", w, h));
    }
    if bytes.len() >= 30 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        return webp_size(bytes).map(|(w, h)| ("webp", w, h));
    }
    None
}

/// WebP (which real photo sets ship under .jpg names): lossy VP8, lossless VP8L or VP8X.
fn webp_size(b: &[u8]) -> Option<(u32, u32)> {
    let le24 = |i: usize| {
        Some(
            u32::from(*b.get(i)?)
                | u32::from(*b.get(i + 1)?) << 8
                | u32::from(*b.get(i + 2)?) << 16,
        )
    };
    let (w, h) = match b.get(12..16)? {
        b"VP8 " => {
            // Frame tag (3 bytes), start code 9d 01 2a, then 14-bit width and height.
            if b.get(23..26)? != [0x9d, 0x01, 0x2a] {
                return None;
            }
            let w = u32::from(u16::from_le_bytes([b[26], b[27]]) & 0x3fff);
            let h = u32::from(u16::from_le_bytes([*b.get(28)?, *b.get(29)?]) & 0x3fff);
            (w, h)
        }
        b"VP8L" => {
            if *b.get(20)? != 0x2f {
                return None;
            }
            let bits = u32::from_le_bytes(b.get(21..25)?.try_into().ok()?);
            ((bits & 0x3fff) + 1, ((bits >> 14) & 0x3fff) + 1)
        }
        b"VP8X" => (le24(24)? + 1, le24(27)? + 1),
        _ => return None,
    };
    (w > 0 && h > 0).then_some((w, h))
}

fn be16(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from(*b.get(at)?) << 8 | u32::from(*b.get(at + 1)?))
}

fn png_size(b: &[u8]) -> Option<(u32, u32)> {
    // The IHDR chunk always comes first: length(4) "IHDR"(4) width(4) height(4).
    if b.get(12..16)? != b"IHDR" {
        return None;
    }
    let w = u32::from_be_bytes(b.get(16..20)?.try_into().ok()?);
    let h = u32::from_be_bytes(b.get(20..24)?.try_into().ok()?);
    (w > 0 && h > 0).then_some((w, h))
}

fn jpeg_size(b: &[u8]) -> Option<(u32, u32)> {
    let mut i = 2;
    loop {
        // Skip fill bytes before a marker.
        while *b.get(i)? == 0xFF && *b.get(i + 1)? == 0xFF {
            i += 1;
        }
        if *b.get(i)? != 0xFF {
            return None;
        }
        let marker = *b.get(i + 1)?;
        i += 2;
        match marker {
            // Markers without a length field.
            0xD0..=0xD9 | 0x01 => continue,
            // Start of frame (all SOFn but DHT, JPG and DAC): precision, height, width.
            0xC0..=0xCF if !matches!(marker, 0xC4 | 0xC8 | 0xCC) => {
                let h = be16(b, i + 3)?;
                let w = be16(b, i + 5)?;
                return (w > 0 && h > 0).then_some((w, h));
            }
            _ => {
                let len = be16(b, i)? as usize;
                if len < 2 {
                    return None;
                }
                i += len;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{Mat, Scalar, Vector, CV_8UC3};
    use opencv::imgcodecs;
    use opencv::prelude::*;

    fn encode(ext: &str, w: i32, h: i32) -> Vec<u8> {
        let img = Mat::new_rows_cols_with_default(h, w, CV_8UC3, Scalar::all(80.0)).expect("mat");
        let mut buf = Vector::<u8>::new();
        imgcodecs::imencode(ext, &img, &mut buf, &Vector::new()).expect("encode");
        buf.to_vec()
    }

    #[test]
    fn sizes_of_real_encoded_images() {
        assert_eq!(sniff(&encode(".jpg", 64, 48)), Some(("jpeg", 64, 48)));
        assert_eq!(sniff(&encode(".png", 33, 17)), Some(("png", 33, 17)));
    }

    #[test]
    fn webp_sizes() {
        let mut params = Vector::<i32>::new();
        params.push(imgcodecs::IMWRITE_WEBP_QUALITY);
        params.push(80);
        let img = Mat::new_rows_cols_with_default(37, 51, CV_8UC3, Scalar::all(80.0)).expect("mat");
        let mut buf = Vector::<u8>::new();
        if imgcodecs::imencode(".webp", &img, &mut buf, &params).is_ok() {
            assert_eq!(sniff(buf.as_slice()), Some(("webp", 51, 37)));
        }
        params.set(1, 101).expect("lossless");
        if imgcodecs::imencode(".webp", &img, &mut buf, &params).is_ok() {
            assert_eq!(sniff(buf.as_slice()), Some(("webp", 51, 37)));
        }
    }

    #[test]
    fn garbage_and_truncated_headers_are_not_images() {
        assert_eq!(sniff(b"hello"), None);
        let jpg = encode(".jpg", 64, 48);
        assert_eq!(sniff(&jpg[..10]), None);
        assert_eq!(sniff(&[0xFF, 0xD8]), None);
    }
}
