//! Trajectory CSV: `frame,agent,x,y` with an optional `sample` column (K samples of a
//! multi-sample predictor) and an optional `scene` column. A header line names the
//! columns in any order; without one the columns are `frame,agent,x,y[,sample]`.

use crate::error::{Error, Result};
use std::path::Path;

/// One row of a trajectory file.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// 1-based line number, for error messages.
    pub line: usize,
    pub scene: String,
    pub frame: i64,
    pub agent: String,
    pub sample: i64,
    pub xy: [f64; 2],
}

#[derive(Clone, Copy)]
struct Columns {
    frame: usize,
    agent: usize,
    x: usize,
    y: usize,
    sample: Option<usize>,
    scene: Option<usize>,
}

const DEFAULT: Columns = Columns {
    frame: 0,
    agent: 1,
    x: 2,
    y: 3,
    sample: Some(4),
    scene: None,
};

fn header(fields: &[&str]) -> Option<Result<Columns>> {
    if fields.first().is_some_and(|f| f.parse::<f64>().is_ok()) {
        return None;
    }
    let find = |n: &str| fields.iter().position(|f| f.eq_ignore_ascii_case(n));
    let need =
        |n: &str| find(n).ok_or_else(|| Error::Invalid(format!("header has no {n:?} column")));
    Some((|| {
        Ok(Columns {
            frame: need("frame")?,
            agent: need("agent")?,
            x: need("x")?,
            y: need("y")?,
            sample: find("sample"),
            scene: find("scene"),
        })
    })())
}

/// A numeric id written as a float (`12.0`) becomes `12`, so files agree on agent names.
fn canonical_id(s: &str) -> String {
    match s.parse::<f64>() {
        Ok(v) if v.fract() == 0.0 && v.abs() < 1e15 => format!("{}", v as i64),
        _ => s.to_string(),
    }
}

fn int(s: &str, what: &str) -> Result<i64> {
    let v: f64 = s
        .parse()
        .map_err(|_| Error::Invalid(format!("{what} {s:?} is not a number")))?;
    if v.fract() != 0.0 || !v.is_finite() {
        return Err(Error::Invalid(format!("{what} {s:?} is not an integer")));
    }
    Ok(v as i64)
}

fn num(s: &str, what: &str) -> Result<f64> {
    let v: f64 = s
        .parse()
        .map_err(|_| Error::Invalid(format!("{what} {s:?} is not a number")))?;
    if !v.is_finite() {
        return Err(Error::Invalid(format!("{what} is not finite ({v})")));
    }
    Ok(v)
}

fn parse_row(line: usize, f: &[&str], c: &Columns) -> Result<Row> {
    let get = |i: usize, what: &str| {
        f.get(i)
            .copied()
            .ok_or_else(|| Error::Invalid(format!("no {what} column ({} fields)", f.len())))
    };
    let sample = match c.sample.and_then(|i| f.get(i)) {
        Some(s) => int(s, "sample")?,
        None => 0,
    };
    let scene = match c.scene {
        Some(i) => get(i, "scene")?.to_string(),
        None => String::new(),
    };
    Ok(Row {
        line,
        scene,
        frame: int(get(c.frame, "frame")?, "frame")?,
        agent: canonical_id(get(c.agent, "agent")?),
        sample,
        xy: [num(get(c.x, "x")?, "x")?, num(get(c.y, "y")?, "y")?],
    })
}

/// Parses trajectory CSV text; errors name the line.
pub fn parse(text: &str) -> Result<Vec<Row>> {
    let mut cols = DEFAULT;
    let mut rows = Vec::new();
    let mut first = true;
    for (i, raw) in text.lines().enumerate() {
        let l = raw.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if std::mem::take(&mut first) {
            if let Some(h) = header(&f) {
                cols = h.map_err(|e| Error::Invalid(format!("line {}: {e}", i + 1)))?;
                continue;
            }
        }
        let r = parse_row(i + 1, &f, &cols)
            .map_err(|e| Error::Invalid(format!("line {}: {e}", i + 1)))?;
        rows.push(r);
    }
    Ok(rows)
}

/// Reads a trajectory CSV file.
pub fn read(path: &Path) -> Result<Vec<Row>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text).map_err(|e| e.in_file(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_headerless() {
        let a = parse("frame,agent,x,y\n10,1.0,0.5,2\n").unwrap();
        assert_eq!(a[0].agent, "1");
        assert_eq!(a[0].frame, 10);
        let b = parse("y,x,agent,frame,sample\n2,0.5,7,10,3\n").unwrap();
        assert_eq!((b[0].xy, b[0].sample), ([0.5, 2.0], 3));
        let c = parse("10,a,0.5,2,1\n").unwrap();
        assert_eq!(c[0].sample, 1);
        let e = parse("10,a,nan,2\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("x"), "{e}");
    }
}
