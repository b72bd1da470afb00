//! CVAT for images 1.1 XML: `<image name=...>` elements holding `<box label xtl ytl xbr ybr>`
//! (mapped by file name), and CVAT for video `<track id label>` elements holding
//! `<box frame xtl ytl xbr ybr outside>` (mapped by frame index; the track id is kept).

use super::ImportContext;
use crate::{Annotations, Problem};
use quick_xml::events::{BytesStart, Event};
use std::path::Path;

pub fn import(
    ctx: &ImportContext<'_>,
    file: &Path,
    out: &mut Annotations,
    problems: &mut Vec<Problem>,
) {
    let name = file.display().to_string();
    let text = match std::fs::read_to_string(file) {
        Ok(t) => t,
        Err(e) => {
            return problems.push(Problem {
                file: name,
                line: None,
                message: format!("cannot read: {e}"),
            })
        }
    };
    let line_of = |pos: u64| {
        text[..(pos as usize).min(text.len())]
            .bytes()
            .filter(|b| *b == b'\n')
            .count()
            + 1
    };
    let mut reader = quick_xml::Reader::from_str(&text);
    let mut image: Option<Result<(String, u64, u32), String>> = None;
    let mut track: Option<(i64, String)> = None;
    loop {
        let pos = reader.buffer_position();
        let ev = match reader.read_event() {
            Ok(ev) => ev,
            Err(e) => {
                problems.push(Problem {
                    file: name.clone(),
                    line: Some(line_of(pos)),
                    message: format!("malformed XML: {e}"),
                });
                return;
            }
        };
        let problem = |m: String| Problem {
            file: name.clone(),
            line: Some(line_of(pos)),
            message: m,
        };
        match ev {
            Event::Start(e) | Event::Empty(e) if e.name().as_ref() == b"image" => {
                image = Some(
                    attr(&e, "name")
                        .ok_or_else(|| "<image> without a name".to_string())
                        .and_then(|n| ctx.frame_named(&n)),
                );
                if let Some(Err(m)) = &image {
                    problems.push(problem(m.clone()));
                }
            }
            Event::Start(e) if e.name().as_ref() == b"track" => {
                let id = attr(&e, "id").and_then(|v| v.parse().ok()).unwrap_or(0);
                track = Some((id, attr(&e, "label").unwrap_or_default()));
            }
            Event::End(e) if e.name().as_ref() == b"image" => image = None,
            Event::End(e) if e.name().as_ref() == b"track" => track = None,
            Event::Start(e) | Event::Empty(e) if e.name().as_ref() == b"box" => {
                if let Err(m) = add_box(ctx, &e, image.as_ref(), track.as_ref(), out) {
                    problems.push(problem(m));
                }
            }
            Event::Eof => break,
            _ => {}
        }
    }
}

fn attr(e: &BytesStart<'_>, key: &str) -> Option<String> {
    e.attributes()
        .flatten()
        .find(|a| a.key.as_ref() == key.as_bytes())
        .and_then(|a| a.unescape_value().ok().map(|v| v.into_owned()))
}

fn add_box(
    ctx: &ImportContext<'_>,
    e: &BytesStart<'_>,
    image: Option<&Result<(String, u64, u32), String>>,
    track: Option<&(i64, String)>,
    out: &mut Annotations,
) -> Result<(), String> {
    let num = |k: &str| {
        attr(e, k)
            .ok_or_else(|| format!("<box> without {k}"))
            .and_then(|v| {
                v.parse::<f64>()
                    .map_err(|_| format!("{k}={v:?} is not a number"))
            })
    };
    let (x0, y0, x1, y1) = (num("xtl")?, num("ytl")?, num("xbr")?, num("ybr")?);
    if attr(e, "outside").as_deref() == Some("1") {
        return Ok(());
    }
    let ignore =
        attr(e, "occluded").as_deref() == Some("1") && attr(e, "ignore").as_deref() == Some("1");
    let (key, label, track_id) = match (image, track) {
        (Some(Ok(k)), _) => (
            k.clone(),
            attr(e, "label").ok_or("<box> without a label")?,
            0,
        ),
        (Some(Err(_)), _) => return Ok(()),
        (None, Some((id, label))) => (ctx.frame_at(num("frame")? as i64)?, label.clone(), *id),
        (None, None) => return Err("<box> outside an <image> or <track>".into()),
    };
    let obj = ctx.object_from_box([x0, y0, x1 - x0, y1 - y0], &label, track_id, ignore)?;
    out.frame(&key.0, key.1, key.2).objects.push(obj);
    Ok(())
}
