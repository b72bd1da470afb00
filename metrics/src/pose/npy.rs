//! A small reader for NumPy `.npy` files of float32 or float64 (either byte order),
//! C order, versions 1 to 3 of the format.

use crate::error::{Error, Result};
use std::path::Path;

/// An n-dimensional array of f64 in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

const MAGIC: &[u8] = b"\x93NUMPY";

pub fn read(path: &Path) -> Result<Array> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse(&bytes).map_err(|e| e.in_file(path))
}

fn bad(what: impl Into<String>) -> Error {
    Error::Invalid(format!("not a usable .npy file: {}", what.into()))
}

/// Parses the bytes of a `.npy` file.
pub fn parse(b: &[u8]) -> Result<Array> {
    if b.len() < 10 || &b[..6] != MAGIC {
        return Err(bad("no NUMPY magic"));
    }
    let (len, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => return Err(bad(format!("format version {v}"))),
    };
    let header = b
        .get(start..start + len)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("truncated header"))?;
    let descr = field(header, "descr")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    if field(header, "fortran_order")?.trim() != "False" {
        return Err(bad("Fortran order is not supported"));
    }
    let shape = shape(&field(header, "shape")?)?;
    let (size, big, f32) = match descr {
        "<f8" | "=f8" | "|f8" => (8, false, false),
        ">f8" => (8, true, false),
        "<f4" | "=f4" | "|f4" => (4, false, true),
        ">f4" => (4, true, true),
        d => return Err(bad(format!("dtype {d} (need float32 or float64)"))),
    };
    let n: usize = shape.iter().product();
    let body = &b[start + len..];
    if body.len() != n * size {
        return Err(bad(format!(
            "shape {shape:?} needs {} data bytes, file has {}",
            n * size,
            body.len()
        )));
    }
    let data = body
        .chunks_exact(size)
        .map(|c| match (f32, big) {
            (true, false) => f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
            (true, true) => f32::from_be_bytes([c[0], c[1], c[2], c[3]]) as f64,
            (false, false) => f64::from_le_bytes(c.try_into().unwrap_or([0; 8])),
            (false, true) => f64::from_be_bytes(c.try_into().unwrap_or([0; 8])),
        })
        .collect();
    Ok(Array { shape, data })
}

/// The text of `'key': value` in the header dict, up to the next top-level comma.
fn field(header: &str, key: &str) -> Result<String> {
    let pat = format!("'{key}':");
    let at = header
        .find(&pat)
        .ok_or_else(|| bad(format!("header has no {key}")))?;
    let rest = header[at + pat.len()..].trim_start();
    let mut depth = 0;
    for (i, c) in rest.char_indices() {
        match c {
            '(' => depth += 1,
            ')' => depth -= 1,
            ',' | '}' if depth == 0 => return Ok(rest[..i].trim().to_string()),
            _ => {}
        }
    }
    Err(bad(format!("header's {key} is not closed")))
}

fn shape(s: &str) -> Result<Vec<usize>> {
    let inner = s
        .trim()
        .strip_prefix('(')
        .and_then(|s| s.strip_suffix(')'))
        .ok_or_else(|| bad(format!("shape {s}")))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .map(|p| p.parse().map_err(|_| bad(format!("shape {s}"))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, body: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&[1, 0]);
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(body);
        b
    }

    #[test]
    fn reads_f4_and_f8() {
        let body: Vec<u8> = [1.5f32, -2.0]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = parse(&npy("<f4", "(1, 2)", &body)).unwrap();
        assert_eq!((a.shape, a.data), (vec![1, 2], vec![1.5, -2.0]));
        let body: Vec<u8> = [3.25f64].iter().flat_map(|v| v.to_be_bytes()).collect();
        let a = parse(&npy(">f8", "(1,)", &body)).unwrap();
        assert_eq!((a.shape, a.data), (vec![1], vec![3.25]));
        assert!(parse(&npy("<i4", "(1,)", &[0; 4])).is_err());
        assert!(parse(&npy("<f8", "(2,)", &[0; 8])).is_err());
        assert!(parse(b"not numpy").is_err());
    }
}
