//! Annex B byte streams: NAL units between start codes, their types, and the parameter
//! sets (SPS/PPS, plus VPS for H.265) a keyframe carries.

use crate::Codec;

/// The NAL units of an Annex B buffer, each without its start code.
pub fn units(data: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= data.len() {
        if data[i] == 0 && data[i + 1] == 0 && data[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut out = Vec::with_capacity(starts.len());
    for (k, &s) in starts.iter().enumerate() {
        let mut end = starts.get(k + 1).map_or(data.len(), |&n| n - 3);
        // A four-byte start code's leading zero (and trailing_zero_8bits) belong to no unit.
        while end > s && data[end - 1] == 0 && k + 1 < starts.len() {
            end -= 1;
        }
        out.push(&data[s..end]);
    }
    out
}

/// The unit's type: 5 bits for H.264, 6 bits after the forbidden bit for H.265.
pub fn unit_type(codec: Codec, unit: &[u8]) -> Option<u8> {
    let first = *unit.first()?;
    Some(match codec {
        Codec::H264 => first & 0x1f,
        Codec::H265 => (first >> 1) & 0x3f,
    })
}

/// Whether the unit is a parameter set: SPS/PPS (7, 8) for H.264, VPS/SPS/PPS (32-34) for H.265.
pub fn is_parameter_set(codec: Codec, unit: &[u8]) -> bool {
    match (codec, unit_type(codec, unit)) {
        (Codec::H264, Some(t)) => t == 7 || t == 8,
        (Codec::H265, Some(t)) => (32..=34).contains(&t),
        _ => false,
    }
}

/// The parameter sets of an access unit, in stream order, each with a four-byte start code:
/// what a decoder or a muxer needs as extradata.
pub fn parameter_sets(codec: Codec, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    for unit in units(data)
        .into_iter()
        .filter(|u| is_parameter_set(codec, u))
    {
        out.extend_from_slice(&[0, 0, 0, 1]);
        out.extend_from_slice(unit);
    }
    out
}

/// Whether every parameter set kind the codec needs is in the access unit.
pub fn has_parameter_sets(codec: Codec, data: &[u8]) -> bool {
    let types: Vec<u8> = units(data)
        .into_iter()
        .filter_map(|u| unit_type(codec, u))
        .collect();
    match codec {
        Codec::H264 => types.contains(&7) && types.contains(&8),
        Codec::H265 => types.contains(&32) && types.contains(&33) && types.contains(&34),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_split_on_three_and_four_byte_start_codes() {
        let data = [
            0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 4, 5,
        ];
        let u = units(&data);
        assert_eq!(
            u,
            vec![&[0x67, 1, 2][..], &[0x68, 3][..], &[0x65, 4, 5][..]]
        );
        assert!(has_parameter_sets(Codec::H264, &data));
        assert_eq!(
            parameter_sets(Codec::H264, &data),
            vec![0, 0, 0, 1, 0x67, 1, 2, 0, 0, 0, 1, 0x68, 3]
        );
    }

    #[test]
    fn a_slice_alone_has_no_parameter_sets() {
        let data = [0, 0, 0, 1, 0x65, 4, 5];
        assert!(!has_parameter_sets(Codec::H264, &data));
        assert_eq!(unit_type(Codec::H265, &[0x40, 1]), Some(32));
    }
}
