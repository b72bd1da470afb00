//! COCO-format files: a ground-truth dataset (`images`, `annotations`, `categories`) and a
//! results list (`[{image_id, category_id, bbox, score}, ...]`), read and checked.
//!
//! Every error names the file and the record: `dt.json: annotation 17 (id 903): bbox width
//! is negative`. JSON has no NaN or infinity, but Python's `json.dump` writes `NaN` and
//! `Infinity`; those are read (as numbers) so that the error can say which box holds them.

use super::{check_bbox, DetBox, GtBox};
use crate::error::{Error, Result};
use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

/// A ground-truth annotation with the image and category it belongs to.
#[derive(Clone, Debug)]
pub struct GtAnn {
    pub image_id: i64,
    pub category_id: i64,
    pub gt: GtBox,
}

/// A detection with the image and category it belongs to.
#[derive(Clone, Debug)]
pub struct DtAnn {
    pub image_id: i64,
    pub category_id: i64,
    pub det: DetBox,
}

/// A checked ground-truth dataset.
#[derive(Clone, Debug, Default)]
pub struct CocoGt {
    /// Image ids, sorted (pycocotools evaluates `sorted(getImgIds())`).
    pub images: Vec<i64>,
    pub categories: BTreeMap<i64, String>,
    pub annotations: Vec<GtAnn>,
}

// ---- serde records -------------------------------------------------------------------

#[derive(Deserialize)]
struct GtFile {
    images: Vec<ImageRec>,
    #[serde(default)]
    annotations: Vec<AnnRec>,
    categories: Vec<CatRec>,
}

#[derive(Deserialize)]
struct ImageRec {
    id: i64,
}

#[derive(Deserialize)]
struct CatRec {
    id: i64,
    #[serde(default)]
    name: String,
}

#[derive(Deserialize)]
struct AnnRec {
    id: Option<i64>,
    image_id: i64,
    category_id: i64,
    bbox: BBox,
    area: Option<Num>,
    #[serde(default)]
    iscrowd: Flag,
    score: Option<Num>,
}

/// A number that may also be written `NaN`, `Infinity` or `-Infinity` (see the module doc).
#[derive(Clone, Copy, Debug)]
struct Num(f64);

/// Up to four numbers and how many there were, so that a short bbox is a record error.
#[derive(Clone, Copy, Debug)]
struct BBox {
    v: [f64; 4],
    len: usize,
}

/// `iscrowd`: 0/1 or a boolean.
#[derive(Clone, Copy, Debug, Default)]
struct Flag(bool);

struct NumVisitor;

impl Visitor<'_> for NumVisitor {
    type Value = f64;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a number")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> std::result::Result<f64, E> {
        Ok(v)
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> std::result::Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> std::result::Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<f64, E> {
        // Only the tokens `sanitize` writes; any other string is a type error.
        match v {
            SAN_NAN => Ok(f64::NAN),
            SAN_INF => Ok(f64::INFINITY),
            SAN_NEG_INF => Ok(f64::NEG_INFINITY),
            _ => Err(E::invalid_type(de::Unexpected::Str(v), &self)),
        }
    }
}

impl<'de> Deserialize<'de> for Num {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_any(NumVisitor).map(Num)
    }
}

impl<'de> Deserialize<'de> for BBox {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = BBox;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a list of 4 numbers")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut s: A) -> std::result::Result<BBox, A::Error> {
                let mut b = BBox {
                    v: [0.0; 4],
                    len: 0,
                };
                while let Some(Num(x)) = s.next_element::<Num>()? {
                    if b.len < 4 {
                        b.v[b.len] = x;
                    }
                    b.len += 1;
                }
                Ok(b)
            }
        }
        d.deserialize_seq(V)
    }
}

impl<'de> Deserialize<'de> for Flag {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Flag;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("0, 1 or a boolean")
            }
            fn visit_bool<E: de::Error>(self, v: bool) -> std::result::Result<Flag, E> {
                Ok(Flag(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> std::result::Result<Flag, E> {
                Ok(Flag(v != 0))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> std::result::Result<Flag, E> {
                Ok(Flag(v != 0))
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> std::result::Result<Flag, E> {
                Ok(Flag(v != 0.0))
            }
        }
        d.deserialize_any(V)
    }
}

// ---- reading ---------------------------------------------------------------------------

const SAN_NAN: &str = "\u{1}NaN";
const SAN_INF: &str = "\u{1}Infinity";
const SAN_NEG_INF: &str = "\u{1}-Infinity";

/// Parses `bytes`; when strict JSON fails and the text holds Python's non-finite tokens,
/// parses again with those tokens quoted, so that the record check can name them.
fn parse<T: for<'de> Deserialize<'de>>(path: &Path, bytes: &[u8]) -> Result<T> {
    match serde_json::from_slice(bytes) {
        Ok(v) => Ok(v),
        Err(first) => {
            let clean = sanitize(bytes);
            match clean.as_deref().map(serde_json::from_slice) {
                Some(Ok(v)) => Ok(v),
                _ => Err(Error::input(path, format!("malformed JSON: {first}"))),
            }
        }
    }
}

/// Quotes bare `NaN`, `Infinity` and `-Infinity` outside strings; None when there are none.
fn sanitize(bytes: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(bytes.len() + 64);
    let mut in_str = false;
    let mut escaped = false;
    let mut found = false;
    let mut i = 0;
    while i < bytes.len() {
        let c = bytes[i];
        if in_str {
            in_str = c != b'"' || escaped;
            escaped = c == b'\\' && !escaped;
            out.push(c);
            i += 1;
            continue;
        }
        let rest = &bytes[i..];
        let token = [
            ("-Infinity", SAN_NEG_INF),
            ("Infinity", SAN_INF),
            ("NaN", SAN_NAN),
        ]
        .into_iter()
        .find(|(t, _)| rest.starts_with(t.as_bytes()));
        if let Some((t, rep)) = token {
            out.push(b'"');
            out.extend_from_slice(rep.replace('\u{1}', "\\u0001").as_bytes());
            out.push(b'"');
            i += t.len();
            found = true;
            continue;
        }
        in_str = c == b'"';
        out.push(c);
        i += 1;
    }
    found.then_some(out)
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

fn record(i: usize, id: Option<i64>) -> String {
    match id {
        Some(id) => format!("annotation {i} (id {id})"),
        None => format!("annotation {i}"),
    }
}

fn bbox_of(b: &BBox) -> Result<[f64; 4]> {
    if b.len != 4 {
        return Err(Error::Invalid(format!(
            "bbox has {} numbers, expected 4",
            b.len
        )));
    }
    check_bbox(&b.v)?;
    Ok(b.v)
}

/// Reads and checks a COCO ground-truth file.
pub fn load_gt(path: &Path) -> Result<CocoGt> {
    let file: GtFile = parse(path, &read(path)?)?;
    gt_from(file).map_err(|e| e.in_file(path))
}

fn gt_from(file: GtFile) -> Result<CocoGt> {
    let mut images = Vec::with_capacity(file.images.len());
    let mut seen = std::collections::HashSet::new();
    for (i, im) in file.images.iter().enumerate() {
        if !seen.insert(im.id) {
            return Err(Error::Invalid(format!(
                "image {i}: duplicate image id {}",
                im.id
            )));
        }
        images.push(im.id);
    }
    images.sort_unstable();
    let mut categories = BTreeMap::new();
    for (i, c) in file.categories.iter().enumerate() {
        if categories.insert(c.id, c.name.clone()).is_some() {
            return Err(Error::Invalid(format!(
                "category {i}: duplicate category id {}",
                c.id
            )));
        }
    }
    let mut ids = std::collections::HashSet::new();
    let mut annotations = Vec::with_capacity(file.annotations.len());
    for (i, a) in file.annotations.iter().enumerate() {
        let ann = gt_ann(a, &seen, &categories, &mut ids)
            .map_err(|e| Error::Invalid(format!("{}: {e}", record(i, a.id))))?;
        annotations.push(ann);
    }
    Ok(CocoGt {
        images,
        categories,
        annotations,
    })
}

fn gt_ann(
    a: &AnnRec,
    images: &std::collections::HashSet<i64>,
    cats: &BTreeMap<i64, String>,
    ids: &mut std::collections::HashSet<i64>,
) -> Result<GtAnn> {
    let id =
        a.id.ok_or_else(|| Error::Invalid("has no id".to_string()))?;
    if !ids.insert(id) {
        return Err(Error::Invalid("duplicate annotation id".to_string()));
    }
    known(a.image_id, a.category_id, images, cats)?;
    let bbox = bbox_of(&a.bbox)?;
    // pycocotools reads `area` as given (a segment's area); without one, the box's.
    let area = match a.area {
        Some(Num(v)) if !v.is_finite() => {
            return Err(Error::Invalid(format!("area is not finite ({v})")))
        }
        Some(Num(v)) if v < 0.0 => return Err(Error::Invalid(format!("area is negative ({v})"))),
        Some(Num(v)) => v,
        None => bbox[2] * bbox[3],
    };
    Ok(GtAnn {
        image_id: a.image_id,
        category_id: a.category_id,
        gt: GtBox {
            id,
            bbox,
            area,
            crowd: a.iscrowd.0,
        },
    })
}

fn known(
    image_id: i64,
    category_id: i64,
    images: &std::collections::HashSet<i64>,
    cats: &BTreeMap<i64, String>,
) -> Result<()> {
    if !images.contains(&image_id) {
        return Err(Error::Invalid(format!("unknown image_id {image_id}")));
    }
    if !cats.contains_key(&category_id) {
        return Err(Error::Invalid(format!("unknown category_id {category_id}")));
    }
    Ok(())
}

/// Reads and checks a COCO results list against its ground truth.
pub fn load_dt(path: &Path, gt: &CocoGt) -> Result<Vec<DtAnn>> {
    let recs: Vec<AnnRec> = parse(path, &read(path)?)?;
    let images: std::collections::HashSet<i64> = gt.images.iter().copied().collect();
    let mut out = Vec::with_capacity(recs.len());
    for (i, a) in recs.iter().enumerate() {
        let d = dt_ann(i, a, &images, &gt.categories)
            .map_err(|e| Error::input(path, format!("{}: {e}", record(i, a.id))))?;
        out.push(d);
    }
    Ok(out)
}

fn dt_ann(
    i: usize,
    a: &AnnRec,
    images: &std::collections::HashSet<i64>,
    cats: &BTreeMap<i64, String>,
) -> Result<DtAnn> {
    known(a.image_id, a.category_id, images, cats)?;
    let bbox = bbox_of(&a.bbox)?;
    let score = match a.score {
        None => return Err(Error::Invalid("has no score".to_string())),
        Some(Num(s)) if !s.is_finite() => {
            return Err(Error::Invalid(format!("score is not finite ({s})")))
        }
        Some(Num(s)) => s,
    };
    let index = u32::try_from(i).map_err(|_| Error::Invalid("too many results".to_string()))?;
    Ok(DtAnn {
        image_id: a.image_id,
        category_id: a.category_id,
        det: DetBox { index, bbox, score },
    })
}

/// Ground truths and detections of one (image, category), in input order.
pub type Group = (Vec<GtBox>, Vec<DetBox>);

/// Groups annotations by (image, category); pairs with neither are absent.
pub fn group(gt: &CocoGt, dt: &[DtAnn]) -> HashMap<(i64, i64), Group> {
    let mut g: HashMap<(i64, i64), Group> = HashMap::new();
    for a in &gt.annotations {
        g.entry((a.image_id, a.category_id))
            .or_default()
            .0
            .push(a.gt.clone());
    }
    for d in dt {
        g.entry((d.image_id, d.category_id))
            .or_default()
            .1
            .push(d.det.clone());
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sanitize_quotes_only_bare_tokens() {
        let s = br#"[{"name":"NaN here","v":NaN,"w":-Infinity,"x":Infinity}]"#;
        let out = String::from_utf8(sanitize(s).unwrap()).unwrap();
        assert!(out.contains(r#""NaN here""#));
        assert!(out.contains(r#""v":"\u0001NaN""#), "{out}");
        assert!(out.contains(r#""w":"\u0001-Infinity""#), "{out}");
        assert!(sanitize(br#"{"a":"NaN"}"#).is_none());
    }
}
