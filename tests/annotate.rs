//! End-to-end tests of `sitecap annotate`: round trips through COCO, YOLO and CVAT, bad input
//! reported as file:line without writing anything, validation, and the real data sets.

mod common;
use annotate::Annotations;
use common::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A simulated session and its ground truth (the lab: 148 frames, 50 objects each).
fn lab(dir: &Path) -> (PathBuf, PathBuf) {
    let out = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "3",
        "--out",
        s(dir),
    ]);
    let l: Vec<&str> = out.lines().collect();
    (PathBuf::from(l[0]), PathBuf::from(l[1]))
}

/// Per frame (camera, ts): the sorted (class, track, box) of its objects.
type FrameBoxes = BTreeMap<(String, u64), Vec<(String, u32, [i64; 4])>>;

/// (camera, ts) -> sorted (class, track, box) of a layer, boxes rounded to 1e-6 px.
fn boxes(a: &Annotations, with_tracks: bool) -> FrameBoxes {
    a.frames
        .iter()
        .map(|(k, f)| {
            let mut v: Vec<_> = f
                .objects
                .iter()
                .filter_map(|o| {
                    let b = o.r#box.as_ref()?;
                    let r = |x: f64| (x * 1e6).round() as i64;
                    Some((
                        o.class_name.clone(),
                        if with_tracks { o.track_id } else { 0 },
                        [r(b.x), r(b.y), r(b.width), r(b.height)],
                    ))
                })
                .collect();
            v.sort();
            (k.clone(), v)
        })
        .filter(|(_, v)| !v.is_empty())
        .collect()
}

#[test]
fn export_then_import_gives_back_the_same_annotations() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, gt) = lab(&tmp.path().join("sim"));
    let truth = Annotations::read(&gt).expect("gt");
    for (format, file, tracks) in [
        ("coco", "annotations.json", true),
        ("yolo", "labels", false),
        ("cvat", "annotations.xml", false),
    ] {
        let dir = tmp.path().join(format);
        ok(&[
            "annotate",
            "export",
            "--session",
            s(&session),
            "--format",
            format,
            "--from",
            s(&gt),
            "--out",
            s(&dir),
        ]);
        assert_eq!(
            listing(&dir.join("images")).len(),
            148,
            "{format}: every frame exported"
        );
        let imported = tmp.path().join(format!("{format}.gt.mcap"));
        let src = dir.join(file);
        let mut args = vec![
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            format,
            "--out",
            s(&imported),
            s(&src),
        ];
        let yaml = dir.join("data.yaml");
        if format == "yolo" {
            args.push(s(&yaml));
        }
        ok(&args);
        let back = Annotations::read(&imported).expect("imported");
        assert_eq!(back.session_id, truth.session_id);
        assert_eq!(
            boxes(&back, tracks),
            boxes(&truth, tracks),
            "{format}: boxes, classes{} survive the round trip",
            if tracks { ", tracks" } else { "" }
        );
        // Export of the imported layer and import again: the same layer.
        let dir2 = tmp.path().join(format!("{format}2"));
        ok(&[
            "annotate",
            "export",
            "--session",
            s(&session),
            "--format",
            format,
            "--from",
            s(&imported),
            "--out",
            s(&dir2),
        ]);
        let again = tmp.path().join(format!("{format}2.gt.mcap"));
        let src2 = dir2.join(file);
        let yaml2 = dir2.join("data.yaml");
        let mut args = vec![
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            format,
            "--out",
            s(&again),
            s(&src2),
        ];
        if format == "yolo" {
            args.push(s(&yaml2));
        }
        ok(&args);
        let mut twice = Annotations::read(&again).expect("again");
        twice.source_files = back.source_files.clone();
        twice.source_sha256 = back.source_sha256.clone();
        twice.name = back.name.clone();
        assert_eq!(twice, back, "{format}: export -> import is a fixed point");
        // The layers validate against their session.
        let o = ok(&[
            "annotate",
            "validate",
            "--session",
            s(&session),
            s(&imported),
        ]);
        assert!(o.contains("no problems"), "{o}");
    }
}

#[test]
fn malformed_lines_are_all_reported_and_nothing_is_written() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, _) = lab(&tmp.path().join("sim"));
    let out = tmp.path().join("bad.gt.mcap");
    let mot = tmp.path().join("gt.txt");
    std::fs::write(&mot, "1,5,10,10,20,40,1,worker,1\n1,6,ten,10,20,40\n2,5,12,10,20,40,1,worker,1\n3,5,12,10,-20,40,1,worker,1\n999,5,1,1,2,2,1,worker,1\n").expect("write");
    let err = fails(
        &[
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            "mot",
            "--out",
            s(&out),
            s(&mot),
        ],
        &[
            "gt.txt:2",
            "gt.txt:4",
            "gt.txt:5",
            "negative size",
            "beyond the session",
            "nothing was written",
        ],
    );
    assert!(
        !err.contains("gt.txt:1:") && !err.contains("gt.txt:3:"),
        "good lines are not reported: {err}"
    );
    assert!(!out.exists());
    assert!(listing(tmp.path()).iter().all(|n| !n.ends_with(".partial")));
    // Unknown classes need a mapping, which then works.
    std::fs::write(&mot, "1,5,10,10,20,40,1,person,1\n").expect("write");
    fails(
        &[
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            "mot",
            "--out",
            s(&out),
            s(&mot),
        ],
        &["gt.txt:1", "\"person\"", "--classes"],
    );
    let map = tmp.path().join("map.toml");
    std::fs::write(&map, "[classes]\nperson = \"worker\"\n").expect("write");
    ok(&[
        "annotate",
        "import",
        "--session",
        s(&session),
        "--format",
        "mot",
        "--classes",
        s(&map),
        "--out",
        s(&out),
        s(&mot),
    ]);
    assert_eq!(
        Annotations::read(&out)
            .expect("layer")
            .frames
            .values()
            .next()
            .map(|f| f.objects[0].class_name.clone()),
        Some("worker".into())
    );
    // Never over an existing layer.
    fails(
        &[
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            "mot",
            "--classes",
            s(&map),
            "--out",
            s(&out),
            s(&mot),
        ],
        &["already exists"],
    );
    // Malformed json names the line; unknown category ids name the record.
    let coco = tmp.path().join("dt.json");
    std::fs::write(&coco, "{\n \"images\": [\n  {\"id\": 1,, }\n ]\n}\n").expect("write");
    fails(
        &[
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            "coco",
            "--out",
            s(&tmp.path().join("c.mcap")),
            s(&coco),
        ],
        &["dt.json:3", "malformed json"],
    );
    std::fs::write(&coco, r#"{"images":[{"id":1,"file_name":"frame_000000.jpg"}],"annotations":[{"id":903,"image_id":1,"category_id":7,"bbox":[1,2,3,4]}],"categories":[{"id":1,"name":"worker"}]}"#).expect("write");
    fails(
        &[
            "annotate",
            "import",
            "--session",
            s(&session),
            "--format",
            "coco",
            "--out",
            s(&tmp.path().join("c.mcap")),
            s(&coco),
        ],
        &["dt.json", "annotation 0 (id 903)", "unknown category id 7"],
    );
}

#[test]
fn validate_lists_boxes_outside_the_image_and_inconsistent_tracks() {
    let tmp = tempfile::tempdir().expect("tmp");
    let (session, _) = lab(&tmp.path().join("sim"));
    let coco = tmp.path().join("gt.json");
    std::fs::write(
        &coco,
        r#"{"images":[{"id":1,"file_name":"frame_000000.jpg"},{"id":2,"file_name":"frame_000001.jpg"}],
"annotations":[{"id":1,"image_id":1,"category_id":1,"bbox":[1250,700,100,100],"track_id":4},
{"id":2,"image_id":2,"category_id":2,"bbox":[10,10,5,5],"track_id":4},
{"id":3,"image_id":2,"category_id":1,"bbox":[20,10,5,5],"track_id":4}],
"categories":[{"id":1,"name":"worker"},{"id":2,"name":"target"}]}"#,
    )
    .expect("write");
    let layer = tmp.path().join("gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--session",
        s(&session),
        "--format",
        "coco",
        "--out",
        s(&layer),
        s(&coco),
    ]);
    let o = run(&["annotate", "validate", "--session", s(&session), s(&layer)]);
    assert_eq!(o.status.code(), Some(1));
    let out = stdout(&o);
    assert!(out.contains("outside the 1280x720 image"), "{out}");
    assert!(out.contains("track id 4 appears twice"), "{out}");
    assert!(
        out.contains("track 4 is a target here but a worker"),
        "{out}"
    );
    // A layer of another session is refused by validate.
    let other = tmp.path().join("other");
    let out2 = ok(&[
        "simulate",
        "--scenario",
        "lab",
        "--seed",
        "4",
        "--out",
        s(&other),
    ]);
    let other_session = out2.lines().next().expect("session").to_string();
    let o = run(&[
        "annotate",
        "validate",
        "--session",
        &other_session,
        s(&layer),
    ]);
    assert!(stdout(&o).contains("refers to session"), "{}", stdout(&o));
}

#[test]
#[ignore = "needs ../shared/data"]
fn cmot_sequences_import_as_trajectory_layers_with_every_box() {
    let dir = shared_data("construction/cmot/annotations");
    let tmp = tempfile::tempdir().expect("tmp");
    let mut files = Vec::new();
    for split in ["CMOT-train", "CMOT-val", "CMOT-test"] {
        for seq in std::fs::read_dir(dir.join(split))
            .expect("split")
            .filter_map(|e| e.ok())
        {
            files.push(seq.path().join("gt.txt"));
        }
    }
    files.sort();
    assert_eq!(files.len(), 100, "CMOT has 100 sequences");
    let mut total = 0;
    for (i, f) in files.iter().enumerate() {
        let out = tmp.path().join(format!("{i}.gt.mcap"));
        ok(&[
            "annotate",
            "import",
            "--format",
            "mot",
            "--camera",
            "cmot",
            "--out",
            s(&out),
            s(f),
        ]);
        let mut want: BTreeMap<String, usize> = BTreeMap::new();
        for line in std::fs::read_to_string(f)
            .expect("gt")
            .lines()
            .filter(|l| !l.trim().is_empty())
        {
            let class = line
                .split(',')
                .nth(7)
                .map(|c| c.trim().to_string())
                .expect("class column");
            *want.entry(class).or_default() += 1;
        }
        let layer = Annotations::read(&out).expect("layer");
        let mut got: BTreeMap<String, usize> = BTreeMap::new();
        for o in layer.frames.values().flat_map(|f| &f.objects) {
            *got.entry(o.class_name.clone()).or_default() += 1;
        }
        assert_eq!(got, want, "{}", f.display());
        assert!(layer.session_id.is_empty(), "trajectory-only");
        total += got.values().sum::<usize>();
    }
    assert_eq!(total, 155_774, "CMOT's published box count");
}

#[test]
#[ignore = "needs ../shared/data"]
fn ucy_pixels_through_the_homography_land_on_the_published_world_positions() {
    let dir = shared_data("eth_ucy/opentraj/datasets/UCY/students03");
    let tmp = tempfile::tempdir().expect("tmp");
    let out = tmp.path().join("ucy.gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--format",
        "ethucy",
        "--homography",
        s(&dir.join("H-old.txt")),
        "--out",
        s(&out),
        s(&dir.join("obsmat_px.txt")),
    ]);
    let layer = Annotations::read(&out).expect("layer");
    // obsmat.txt: frame id x z y ... in metres, the same rows in the same order.
    let mut want: BTreeMap<(u32, u32), (f64, f64)> = BTreeMap::new();
    for l in std::fs::read_to_string(dir.join("obsmat.txt"))
        .expect("obsmat")
        .lines()
    {
        let v: Vec<f64> = l
            .split_whitespace()
            .filter_map(|t| t.parse().ok())
            .collect();
        if v.len() == 8 {
            want.insert((v[0] as u32, v[1] as u32), (v[2], v[4]));
        }
    }
    // obsmat_px.txt has 13 rows past the end of obsmat.txt; every row of obsmat.txt is checked.
    let mut n = 0;
    for f in layer.frames.values() {
        for o in &f.objects {
            let w = o.world_position.as_ref().expect("world");
            let Some((x, y)) = want.get(&(f.frame_index, o.track_id)) else {
                continue;
            };
            assert!(
                (w.x - x).abs() < 1e-3 && (w.y - y).abs() < 1e-3,
                "frame {} id {}: ({}, {}) vs ({x}, {y})",
                f.frame_index,
                o.track_id,
                w.x,
                w.y
            );
            n += 1;
        }
    }
    assert_eq!(n, want.len());
    assert_eq!(n, 21_846, "every row of obsmat.txt");
    // The 4-column ETH/UCY files and the CITR drone tracks import as trajectory layers too.
    let raw = shared_data("eth_ucy/trajectron_raw/all_data/biwi_eth.txt");
    let out = tmp.path().join("eth.gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--format",
        "ethucy",
        "--out",
        s(&out),
        s(&raw),
    ]);
    let rows = std::fs::read_to_string(&raw)
        .expect("raw")
        .lines()
        .filter(|l| !l.trim().is_empty())
        .count();
    assert_eq!(Annotations::read(&out).expect("layer").object_count(), rows);
    let citr = shared_data("drone/citr/datasets/CITR/data/trajectories/vci_lat_bi/bidirection_normal_driving_05/p1.csv");
    let out = tmp.path().join("citr.gt.mcap");
    let map = tmp.path().join("map.toml");
    std::fs::write(&map, "[classes]\nped = \"worker\"\nveh = \"car\"\n").expect("write");
    ok(&[
        "annotate",
        "import",
        "--format",
        "ethucy",
        "--classes",
        s(&map),
        "--out",
        s(&out),
        s(&citr),
    ]);
    let rows = std::fs::read_to_string(&citr).expect("csv").lines().count() - 1;
    let layer = Annotations::read(&out).expect("layer");
    assert_eq!(layer.object_count(), rows);
    assert!(layer
        .frames
        .values()
        .flat_map(|f| &f.objects)
        .all(|o| o.class_name == "worker"));
}

/// Copies the images of one size (and their labels) from a YOLO folder, ingests them.
fn ingest_subset(
    tmp: &Path,
    images: &Path,
    labels: &Path,
    w: u32,
    h: u32,
    site: &Path,
) -> (PathBuf, PathBuf, usize) {
    let img_dir = tmp.join("frames");
    let lbl_dir = tmp.join("labels");
    std::fs::create_dir_all(&img_dir).expect("mkdir");
    std::fs::create_dir_all(&lbl_dir).expect("mkdir");
    let mut boxes = 0;
    for e in std::fs::read_dir(images)
        .expect("images")
        .filter_map(|e| e.ok())
    {
        let p = e.path();
        let bytes = std::fs::read(&p).expect("read");
        if ingest::image_header::sniff(&bytes).map(|(_, a, b)| (a, b)) != Some((w, h)) {
            continue;
        }
        let stem = p
            .file_stem()
            .and_then(|s| s.to_str())
            .expect("stem")
            .to_string();
        let label = labels.join(format!("{stem}.txt"));
        if !label.exists() {
            continue;
        }
        std::fs::copy(&p, img_dir.join(p.file_name().expect("name"))).expect("copy");
        std::fs::copy(&label, lbl_dir.join(format!("{stem}.txt"))).expect("copy");
        boxes += std::fs::read_to_string(&label)
            .expect("label")
            .lines()
            .filter(|l| !l.trim().is_empty())
            .count();
    }
    let out = ok(&[
        "ingest",
        "--site",
        s(site),
        "--out",
        s(&tmp.join("s")),
        "--fps",
        "1",
        s(&img_dir),
    ]);
    (
        PathBuf::from(out.lines().last().expect("session")),
        lbl_dir,
        boxes,
    )
}

fn site_with_classes(dir: &Path, classes: &[&str]) -> PathBuf {
    let mut text =
        String::from("[site]\nid = \"real-data\"\n[[cameras]]\nname = \"cam\"\nkind = \"cctv\"\n");
    for c in classes {
        text.push_str(&format!("[[classes]]\nname = \"{c}\"\nkind = \"other\"\n"));
    }
    let p = dir.join("site.toml");
    std::fs::write(&p, text).expect("write");
    p
}

#[test]
#[ignore = "needs ../shared/data"]
fn real_yolo_and_coco_sets_import_onto_ingested_images() {
    let exc = shared_data("construction/excavator_yolo");
    let tmp = tempfile::tempdir().expect("tmp");
    let site = site_with_classes(tmp.path(), &["excavator"]);
    let (session, labels, boxes) =
        ingest_subset(&tmp.path().join("exc"), &exc, &exc, 600, 521, &site);
    assert!(boxes > 0);
    std::fs::write(labels.join("classes.txt"), "excavator\n").expect("names");
    let out = tmp.path().join("exc.gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--session",
        s(&session),
        "--format",
        "yolo",
        "--out",
        s(&out),
        s(&labels),
    ]);
    assert_eq!(
        Annotations::read(&out).expect("layer").object_count(),
        boxes
    );
    ok(&["annotate", "validate", "--session", s(&session), s(&out)]);

    let ppe = shared_data("construction/ppe_yolo/tests");
    let names = [
        "Hardhat",
        "Mask",
        "NO-Hardhat",
        "NO-Mask",
        "NO-Safety Vest",
        "Person",
        "Safety Cone",
        "Safety Vest",
        "machinery",
        "vehicle",
    ];
    let site = site_with_classes(tmp.path(), &names);
    let (session, labels, boxes) = ingest_subset(
        &tmp.path().join("ppe"),
        &ppe.join("cv_dataset/images"),
        &ppe.join("cv_dataset/labels"),
        704,
        480,
        &site,
    );
    let out = tmp.path().join("ppe.gt.mcap");
    let yaml = ppe.join("cv_dataset/data.yaml");
    ok(&[
        "annotate",
        "import",
        "--session",
        s(&session),
        "--format",
        "yolo",
        "--out",
        s(&out),
        s(&labels),
        s(&yaml),
    ]);
    assert_eq!(
        Annotations::read(&out).expect("layer").object_count(),
        boxes
    );

    // The COCO json: one 275x183 image with 35 boxes.
    let coco = ppe.join("dataset/coco_annotations.json");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&coco).expect("json")).expect("json");
    let file = doc["images"][0]["file_name"]
        .as_str()
        .expect("file name")
        .to_string();
    let frames = tmp.path().join("coco-frames");
    std::fs::create_dir_all(&frames).expect("mkdir");
    let src = ppe.join("cv_dataset/images").join(&file);
    std::fs::copy(&src, frames.join(&file)).expect("the COCO image is in cv_dataset");
    let session = ok(&[
        "ingest",
        "--site",
        s(&site),
        "--out",
        s(&tmp.path().join("cs")),
        "--fps",
        "1",
        s(&frames),
    ]);
    let session = session.lines().last().expect("session").to_string();
    let out = tmp.path().join("coco.gt.mcap");
    ok(&[
        "annotate",
        "import",
        "--session",
        &session,
        "--format",
        "coco",
        "--out",
        s(&out),
        s(&coco),
    ]);
    assert_eq!(Annotations::read(&out).expect("layer").object_count(), 35);
}
