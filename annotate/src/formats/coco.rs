//! COCO detection json (`images`, `annotations`, `categories`): images map onto frames by
//! file name; `bbox` is [x, y, width, height] in pixels; `iscrowd` or an `ignore` flag marks
//! a box to ignore; a `track_id` (top level or in `attributes`) becomes the track id.

use super::ImportContext;
use crate::{Annotations, Problem};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    let name = file.display().to_string();
    let problem = |line: Option<usize>, message: String| Problem {
        file: name.clone(),
        line,
        message,
    };
    let text = match std::fs::read_to_string(file) {
        Ok(t) => t,
        Err(e) => return problems.push(problem(None, format!("cannot read: {e}"))),
    };
    let v: Value = match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => return problems.push(problem(Some(e.line()), format!("malformed json: {e}"))),
    };
    let mut images = BTreeMap::new();
    for (i, img) in v["images"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default()
        .iter()
        .enumerate()
    {
        match (img["id"].as_i64(), img["file_name"].as_str()) {
            (Some(id), Some(f)) => match ctx.frame_named(f) {
                Ok(k) => {
                    images.insert(id, k);
                }
                Err(m) => problems.push(problem(None, format!("image {i} (id {id}): {m}"))),
            },
            _ => problems.push(problem(
                None,
                format!("image {i}: needs an integer id and a file_name"),
            )),
        }
    }
    let categories: BTreeMap<i64, String> = v["categories"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default()
        .iter()
        .filter_map(|c| Some((c["id"].as_i64()?, c["name"].as_str()?.to_string())))
        .collect();
    for (i, a) in v["annotations"]
        .as_array()
        .map(Vec::as_slice)
        .unwrap_or_default()
        .iter()
        .enumerate()
    {
        let id = a["id"]
            .as_i64()
            .map(|x| x.to_string())
            .unwrap_or_else(|| "?".into());
        if let Err(m) = annotation(ctx, a, &images, &categories, out) {
            problems.push(problem(None, format!("annotation {i} (id {id}): {m}")));
        }
    }
}

fn annotation(
    ctx: &ImportContext<'_>,
    a: &Value,
    images: &BTreeMap<i64, (String, u64, u32)>,
    categories: &BTreeMap<i64, String>,
    out: &mut Annotations,
) -> Result<(), String> {
    let image = a["image_id"].as_i64().ok_or("no image_id")?;
    let (cam, ts, idx) = images
        .get(&image)
        .cloned()
        .ok_or_else(|| format!("unknown image_id {image}"))?;
    let cat = a["category_id"].as_i64().ok_or("no category_id")?;
    let class = categories
        .get(&cat)
        .ok_or_else(|| format!("unknown category id {cat}"))?;
    let b: Vec<f64> = a["bbox"]
        .as_array()
        .map(|b| b.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    let b: [f64; 4] = b
        .as_slice()
        .try_into()
        .map_err(|_| "bbox must be 4 numbers [x, y, width, height]".to_string())?;
    let track = a["track_id"]
        .as_i64()
        .or_else(|| a["attributes"]["track_id"].as_i64())
        .unwrap_or(0);
    let ignore = a["iscrowd"].as_i64() == Some(1)
        || a["ignore"].as_i64() == Some(1)
        || a["ignore"].as_bool() == Some(true);
    let obj = ctx.object_from_box(b, class, track, ignore)?;
    out.frame(&cam, ts, idx).objects.push(obj);
    Ok(())
}
