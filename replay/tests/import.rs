//! `models import` on small ONNX files built here (graphs with the tensors and metadata of
//! each case; import reads, never runs, them) and on the shared Ultralytics exports.

use prost::Message;
use replay::import::{import, ImportError, ImportRequest};
use replay::onnx_graph::*;
use replay::registry::Registry;
use std::path::{Path, PathBuf};

/// A dimension: a size, or a named axis for 0.
fn dim(n: i64, name: &str) -> Dimension {
    match n {
        0 => Dimension {
            dim_value: None,
            dim_param: Some(name.into()),
        },
        n => Dimension {
            dim_value: Some(n),
            dim_param: None,
        },
    }
}

fn value(name: &str, elem: i32, dims: &[i64]) -> ValueInfoProto {
    let axes = ["batch", "c", "height", "width"];
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: elem,
                shape: Some(TensorShapeProto {
                    dim: dims
                        .iter()
                        .enumerate()
                        .map(|(i, &n)| dim(n, axes.get(i).copied().unwrap_or("anchors")))
                        .collect(),
                }),
            }),
        }),
    }
}

/// An ONNX file with one image input, the given outputs and metadata.
fn onnx(input: &[i64], outputs: &[(&str, &[i64])], meta: &[(&str, &str)]) -> Vec<u8> {
    ModelProto {
        ir_version: 8,
        producer_name: "test".into(),
        producer_version: "1".into(),
        graph: Some(GraphProto {
            node: vec![NodeProto {
                input: vec!["images".into()],
                output: outputs.iter().map(|(n, _)| n.to_string()).collect(),
                op_type: "Identity".into(),
            }],
            name: "g".into(),
            initializer: vec![],
            input: vec![value("images", 1, input)],
            output: outputs.iter().map(|(n, d)| value(n, 1, d)).collect(),
        }),
        opset_import: vec![OperatorSetId {
            domain: String::new(),
            version: 17,
        }],
        metadata_props: meta
            .iter()
            .map(|(k, v)| StringStringEntry {
                key: k.to_string(),
                value: v.to_string(),
            })
            .collect(),
    }
    .encode_to_vec()
}

const NAMES3: &str = "{0: 'person', 1: 'car', 2: 'truck'}";

fn ultralytics(names: &'static str) -> Vec<(&'static str, &'static str)> {
    vec![
        ("author", "Ultralytics"),
        ("task", "detect"),
        ("stride", "32"),
        ("batch", "1"),
        ("imgsz", "[640, 640]"),
        ("names", names),
    ]
}

fn try_import(dir: &Path, bytes: &[u8], version: &str) -> Result<PathBuf, ImportError> {
    let file = dir.join(format!("m-{version}.onnx"));
    std::fs::write(&file, bytes).expect("write");
    let req = ImportRequest {
        model: file,
        name: "m".into(),
        version: version.into(),
        classes: None,
        keypoint_order: None,
    };
    import(&Registry::new(dir.join("reg")), &req)
}

fn refused(bytes: &[u8], want: &[&str]) {
    let tmp = tempfile::tempdir().expect("tmp");
    let e = try_import(tmp.path(), bytes, "v1")
        .expect_err("refused")
        .to_string();
    for w in want {
        assert!(e.contains(w), "{w:?} not in {e}");
    }
    assert!(
        !tmp.path().join("reg/m/v1").exists(),
        "nothing is written for a refused model"
    );
}

#[test]
fn a_yolov8_export_gets_its_card_from_the_model() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bytes = onnx(
        &[1, 3, 640, 640],
        &[("output0", &[1, 7, 8400])],
        &ultralytics(NAMES3),
    );
    let dir = try_import(tmp.path(), &bytes, "v1").expect("imports");
    let reg = Registry::new(tmp.path().join("reg"));
    let m = reg.locate(&"m@v1".parse().expect("ref")).expect("located");
    assert_eq!(dir, tmp.path().join("reg/m/v1"));
    assert_eq!(m.card.classes, vec!["person", "car", "truck"]);
    assert_eq!(m.card.output.layout, "yolov8");
    assert_eq!(m.card.input.shape, vec![1, 3, 640, 640]);
    assert_eq!(m.card.input.preprocess, "ultralytics");
    assert!(m.card_text.contains("[source.metadata]") && m.card_text.contains("stride = \"32\""));
    assert_eq!(std::fs::read(&m.model_path).expect("copied"), bytes);
    // No leftovers of the temporary folder.
    let names: Vec<_> = std::fs::read_dir(tmp.path().join("reg/m"))
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert_eq!(names, vec!["v1"]);
    // A version is never overwritten.
    let other = onnx(
        &[1, 3, 640, 640],
        &[("output0", &[1, 7, 8400])],
        &ultralytics("{0: 'a', 1: 'b', 2: 'c'}"),
    );
    let e = try_import(tmp.path(), &other, "v1")
        .expect_err("exists")
        .to_string();
    assert!(e.contains("already exists") && e.contains("m/v1"), "{e}");
    assert_eq!(std::fs::read(&m.model_path).expect("kept"), bytes);
    // A card edited to a wrong sha256 is refused when the model is used.
    let card = m.card_text.replace(&m.card.sha256, &"0".repeat(64));
    std::fs::write(&m.card_path, card).expect("edit");
    let e = reg
        .locate(&"m@v1".parse().expect("ref"))
        .expect_err("sha")
        .to_string();
    assert!(e.contains("card says"), "{e}");
}

#[test]
fn yolov5_end2end_and_dynamic_layouts_are_told_apart() {
    let tmp = tempfile::tempdir().expect("tmp");
    let v5 = onnx(
        &[1, 3, 640, 640],
        &[("out", &[1, 25200, 8])],
        &ultralytics(NAMES3),
    );
    try_import(tmp.path(), &v5, "v5").expect("yolov5");
    let e2e = onnx(
        &[1, 3, 640, 640],
        &[("out", &[1, 300, 6])],
        &[("names", NAMES3), ("end2end", "True")],
    );
    try_import(tmp.path(), &e2e, "e2e").expect("end2end");
    let dynamic = onnx(
        &[0, 3, 0, 0],
        &[("output0", &[0, 0, 0])],
        &ultralytics(NAMES3),
    );
    try_import(tmp.path(), &dynamic, "dyn").expect("dynamic");
    let reg = Registry::new(tmp.path().join("reg"));
    let layout = |v: &str| {
        let m = reg
            .locate(&format!("m@{v}").parse().expect("ref"))
            .expect("ok");
        (m.card.output.layout, m.card.input.shape)
    };
    assert_eq!(layout("v5"), ("yolov5".into(), vec![1, 3, 640, 640]));
    assert_eq!(layout("e2e"), ("end2end".into(), vec![1, 3, 640, 640]));
    assert_eq!(layout("dyn"), ("yolov8".into(), vec![-1, 3, 640, 640]));
    let dynamic = reg.locate(&"m@dyn".parse().expect("ref")).expect("ok");
    assert_eq!(
        dynamic.card.output.shape,
        vec![-1, 7, -1],
        "the class axis filled in"
    );
    let listed: Vec<String> = reg
        .entries()
        .into_iter()
        .map(|e| e.expect("card").reference)
        .collect();
    assert_eq!(listed, vec!["m@dyn", "m@e2e", "m@v5"]);
}

#[test]
fn bad_models_are_refused_naming_the_tensor() {
    refused(b"{\"not\": \"a model\"}", &["not an ONNX model"]);
    refused(&[0x08, 0x07], &["not an ONNX model", "no graph"]);
    let meta = ultralytics(NAMES3);
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 84])], &meta),
        &["output output0 [1, 84] cannot be a detector's"],
    );
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[
                ("output0", &[1, 116, 8400]),
                ("output1", &[1, 32, 160, 160]),
            ],
            &meta,
        ),
        &[
            "2 outputs",
            "output0 [1, 116, 8400]",
            "output1 [1, 32, 160, 160]",
        ],
    );
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 84, 8400])], &meta),
        &[
            "output output0 [1, 84, 8400] disagrees with the 3 class names",
            "fits 80 classes",
        ],
    );
    let mut pose = ultralytics("{0: 'person'}");
    pose[1] = ("task", "pose");
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 56, 8400])], &pose),
        &["task \"pose\" has no kpt_shape"],
    );
}

fn pose_meta(kpt_shape: &'static str) -> Vec<(&'static str, &'static str)> {
    let mut meta = ultralytics("{0: 'person'}");
    meta[1] = ("task", "pose");
    meta.push(("kpt_shape", kpt_shape));
    meta
}

#[test]
fn a_yolo_pose_export_gets_a_keypoints_card() {
    let tmp = tempfile::tempdir().expect("tmp");
    let bytes = onnx(
        &[1, 3, 640, 640],
        &[("output0", &[1, 56, 8400])],
        &pose_meta("[17, 3]"),
    );
    try_import(tmp.path(), &bytes, "v1").expect("imports");
    let reg = Registry::new(tmp.path().join("reg"));
    let m = reg.locate(&"m@v1".parse().expect("ref")).expect("located");
    assert_eq!(m.card.task, "keypoints");
    assert_eq!(m.card.output.layout, "yolov8-pose");
    let k = m.card.keypoints.expect("keypoints");
    assert_eq!((k.count, k.dims, k.order.as_str()), (17, 3, "coco17"));
    assert!(m.card_text.contains("[keypoints]"), "{}", m.card_text);
    // A dynamic export: the row axis filled in from the classes and kpt_shape.
    let dynamic = onnx(
        &[0, 3, 0, 0],
        &[("output0", &[0, 0, 0])],
        &pose_meta("[17, 3]"),
    );
    try_import(tmp.path(), &dynamic, "dyn").expect("dynamic");
    let m = reg.locate(&"m@dyn".parse().expect("ref")).expect("located");
    assert_eq!(m.card.output.shape, vec![-1, 56, -1]);
}

#[test]
fn a_keypoint_count_that_disagrees_with_the_metadata_is_refused() {
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[("output0", &[1, 56, 8400])],
            &pose_meta("[16, 3]"),
        ),
        &[
            "output0 [1, 56, 8400] disagrees with metadata kpt_shape [16, 3]",
            "= 53 rows",
        ],
    );
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[("output0", &[1, 53, 8400])],
            &pose_meta("[17, 3]"),
        ),
        &["[1, 53, 8400] disagrees", "fits 16 keypoints"],
    );
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[("output0", &[1, 53, 8400])],
            &pose_meta("[16, 3]"),
        ),
        &["16 keypoints", "--keypoint-order"],
    );
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[("output0", &[1, 56, 8400])],
            &pose_meta("[17]"),
        ),
        &["kpt_shape \"[17]\" is not [keypoints, 2 or 3 values]"],
    );
}

#[test]
fn metadata_that_disagrees_with_the_graph_is_refused() {
    let mut meta = ultralytics(NAMES3);
    meta[4] = ("imgsz", "[320, 320]");
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 7, 8400])], &meta),
        &["imgsz [320, 320] disagrees with input images [1, 3, 640, 640]"],
    );
    refused(
        &onnx(
            &[1, 3, 640, 640],
            &[("output0", &[1, 7, 2100])],
            &ultralytics(NAMES3),
        ),
        &["output0 [1, 7, 2100] has 2100 anchors", "gives 8400"],
    );
    let mut meta = ultralytics(NAMES3);
    meta[3] = ("batch", "4");
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 7, 8400])], &meta),
        &["metadata batch 4 disagrees with input images"],
    );
    refused(
        &onnx(&[1, 3, 640, 640], &[("output0", &[1, 7, 8400])], &[]),
        &["no `names` metadata", "--classes"],
    );
}

fn shared(file: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/models/ultralytics")
        .join(file);
    assert!(p.is_file(), "{} is missing", p.display());
    p
}

#[test]
#[ignore = "needs ../shared/models/ultralytics"]
fn the_shared_ultralytics_exports_import_without_a_card() {
    let tmp = tempfile::tempdir().expect("tmp");
    let reg = Registry::new(tmp.path());
    for (file, batch) in [
        ("yolov8n.onnx", 1),
        ("yolo11n.onnx", 1),
        ("yolov8n-dynamic.onnx", -1),
    ] {
        let path = shared(file);
        let name = file.trim_end_matches(".onnx");
        let req = ImportRequest {
            model: path,
            name: name.into(),
            version: "v1".into(),
            classes: None,
            keypoint_order: None,
        };
        import(&reg, &req).expect("imports");
        let m = reg
            .locate(&format!("{name}@v1").parse().expect("ref"))
            .expect("ok");
        assert_eq!(m.card.classes.len(), 80, "{file}");
        assert_eq!(m.card.output.layout, "yolov8", "{file}");
        assert_eq!(m.card.input.shape, vec![batch, 3, 640, 640], "{file}");
        assert!(m.card_text.contains("version = \"8.4.190\""), "{file}");
    }
    let pose = shared("yolov8n-pose.onnx");
    let req = ImportRequest {
        model: pose,
        name: "pose".into(),
        version: "v1".into(),
        classes: None,
        keypoint_order: None,
    };
    import(&reg, &req).expect("a keypoint model");
    let m = reg.locate(&"pose@v1".parse().expect("ref")).expect("ok");
    assert_eq!(m.card.task, "keypoints");
    assert_eq!(m.card.output.shape, vec![1, 56, 8400]);
    let k = m.card.keypoints.expect("keypoints");
    assert_eq!((k.count, k.order.as_str()), (17, "coco17"));
}
