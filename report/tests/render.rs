//! The rendered page against the fixture directories: sections, plots, escaping,
//! determinism, and the errors for bad inputs.

mod common;

use common::*;

fn full_html(f: &Fixture) -> String {
    report::render(&f.metrics, Some(&f.compare)).expect("render")
}

#[test]
fn every_section_is_present_in_order() {
    let f = full();
    let html = full_html(&f);
    let mut last = 0;
    for id in report::SECTION_IDS {
        let at = html
            .find(&format!("<section id=\"{id}\">"))
            .unwrap_or_else(|| panic!("section {id} missing"));
        assert!(at > last, "section {id} out of order");
        last = at;
        assert!(section(&html, id).contains("<h2>"), "{id} has a heading");
    }
    assert_eq!(html.matches("<section ").count(), report::SECTION_IDS.len());
}

#[test]
fn summary_has_one_row_per_run_with_the_headline_numbers() {
    let f = full();
    let html = full_html(&f);
    let s = section(&html, "summary");
    assert!(s.contains("det-v1") && s.contains("det-v2"));
    assert!(s.contains(RUN_A.run_id) && s.contains(RUN_B.run_id));
    assert_eq!(s.matches("<tr>").count(), 3, "header and two runs");
    let (a, b) = (s.find(RUN_A.run_id), s.find(RUN_B.run_id));
    assert!(a < b, "runs in model-version order, not directory order");
    // COCO AP is the dataset-wide row, not a per-class one; VOC11 mAP, MADE, rates follow.
    assert!(s.contains("<td class=\"n\">0.41</td>"), "COCO AP of run A");
    assert!(s.contains("<td class=\"n\">0.46</td>"), "COCO AP of run B");
    assert!(
        s.contains("<td class=\"n\">0.125</td>"),
        "missed-hazard rate"
    );
    assert!(
        s.contains("<td class=\"n\">—</td>"),
        "run B has no verdict rates"
    );
}

#[test]
fn localization_shows_ale_for_every_run_and_the_position_error_only_where_defined() {
    let f = full();
    let html = full_html(&f);
    let s = section(&html, "localization");
    assert!(s.contains("ALE (m, eq. 2.3)") && s.contains("position error (m)"));
    assert_eq!(
        s.matches("<tr>").count(),
        5,
        "header, two runs × (all, worker)"
    );
    assert_eq!(
        s.matches("<td class=\"n\">0.27</td>").count(),
        2,
        "run A only"
    );
    assert!(s.contains("<td class=\"n\">0.21</td>"), "run B's ALE");
    assert!(!s.contains("—"), "nothing undefined is tabled");
    assert!(section(&html, "summary").contains("ALE (m)"));
    let m = minimal();
    let html = report::render(&m.metrics, None).expect("render");
    let s = section(&html, "localization");
    assert!(!s.contains("position error"), "no run has one: no column");
    assert_eq!(s.matches("<tr>").count(), 3);
}

#[test]
fn ap_bars_have_one_bar_per_class_and_run() {
    let f = full();
    let html = full_html(&f);
    let plots = svgs(section(&html, "ap-bars"));
    assert_eq!(plots.len(), 2, "VOC and COCO charts");
    // VOC: 3 classes × 2 runs, run A's last class undefined.
    assert_eq!(plots[0].matches("class=\"bar\"").count(), 5);
    assert_eq!(plots[0].matches("class=\"missing\"").count(), 1);
    assert_eq!(plots[1].matches("class=\"bar\"").count(), 6);
    for p in &plots {
        assert!(p.starts_with("<svg class=\"plot\"") && p.contains("<title>"));
        assert_eq!(p.matches("class=\"legend-entry\"").count(), 2);
    }
}

#[test]
fn pr_curves_proximity_prediction_and_verdict_plots_match_the_fixture() {
    let f = full();
    let html = full_html(&f);
    let pr = section(&html, "pr-curves");
    let pr_plots = svgs(pr);
    assert_eq!(pr_plots.len(), 1, "run B has no pr_curves.parquet");
    assert_eq!(pr_plots[0].matches("class=\"series\"").count(), 3);
    assert!(pr.contains("no pr_curves.parquet"));

    let prox = svgs(section(&html, "proximity"));
    assert_eq!(
        prox.len(),
        6 + 2,
        "six busiest pairs of run A, both of run B"
    );
    for p in &prox {
        assert_eq!(p.matches("class=\"series\"").count(), 2, "truth and run");
    }
    assert!(prox[0].contains("(12 frames)"), "busiest pair first");
    assert!(
        !section(&html, "proximity").contains("(3 frames)"),
        "seventh pair dropped"
    );
    // Run A's busiest pair lacks a run distance in one frame: the run line is split.
    assert_eq!(prox[0].matches("<polyline").count(), 3);

    let pred = svgs(section(&html, "prediction"));
    assert_eq!(pred.len(), 1);
    assert_eq!(
        pred[0].matches("class=\"series\"").count(),
        2,
        "ADE and FDE of run A"
    );

    let verdicts = section(&html, "verdicts");
    let heat = svgs(verdicts);
    assert_eq!(heat.len(), 1);
    assert_eq!(heat[0].matches("class=\"cell\"").count(), 9);
    assert!(verdicts.contains("no verdict rows"), "run B");
}

#[test]
fn ab_deltas_show_every_metric_a_forest_and_fifty_regressions() {
    let f = full();
    let html = full_html(&f);
    let s = section(&html, "ab-deltas");
    let forest = svgs(s);
    assert_eq!(forest.len(), 1);
    assert_eq!(forest[0].matches("class=\"forest-row\"").count(), 4);
    assert_eq!(forest[0].matches("class=\"delta\"").count(), 4);
    let table = &s[s.find("<table class=\"deltas\"").expect("deltas")..];
    let table = &table[..table.find("</table>").expect("end")];
    assert_eq!(table.matches("<tr>").count(), 5, "header and four metrics");
    let regs = &s[s.find("<table class=\"regressions\"").expect("regressions")..];
    let regs = &regs[..regs.find("</table>").expect("end")];
    assert_eq!(regs.matches("<tr>").count(), 51, "header and the first 50");
    assert!(s.contains("<td>missed_by_b</td><td class=\"n\">12</td>"));
    assert!(s.contains("60 frame-level differences"));
}

#[test]
fn provenance_lists_manifest_inputs_and_outputs() {
    let f = full();
    let html = full_html(&f);
    let s = section(&html, "provenance");
    for needle in [
        "sess-1.gt.mcap",
        "models/det.onnx",
        "pipeline.toml",
        &"01".repeat(32),
        &"ab".repeat(32),
        "deadbeefcafe",
        "run-a/detection_summary.parquet",
        "labels &lt;v2&gt; &amp; more",
    ] {
        assert!(s.contains(needle), "provenance lacks {needle}");
    }
    assert_eq!(
        s.matches("<table class=\"manifest\"").count(),
        2,
        "metrics and compare"
    );
}

#[test]
fn input_text_is_escaped_and_the_page_is_self_contained() {
    let f = full();
    let html = full_html(&f);
    assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt;"));
    assert!(
        !html.to_lowercase().contains("<script"),
        "no script, and none injected"
    );
    for external in ["<link", " src=", "url(", "@import"] {
        assert!(!html.contains(external), "external reference {external}");
    }
    let http = html.matches("http").count();
    let ns = html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count();
    assert_eq!(http, ns, "the only URLs are the SVG namespace");
}

#[test]
fn rendering_twice_gives_identical_bytes() {
    let f = full();
    assert_eq!(full_html(&f), full_html(&f));
    let m = minimal();
    let once = report::render(&m.metrics, None).expect("render");
    assert_eq!(once, report::render(&m.metrics, None).expect("render"));
}

#[test]
fn absent_inputs_are_stated_in_their_sections() {
    let f = minimal();
    let html = report::render(&f.metrics, None).expect("render");
    for id in report::SECTION_IDS {
        assert!(html.contains(&format!("<section id=\"{id}\">")), "{id}");
    }
    let has = |id: &str, text: &str| {
        assert!(
            section(&html, id).contains(text),
            "{id} should say {text:?}"
        );
    };
    has("pr-curves", "no precision–recall curves in these runs");
    has("proximity", "no pairs_per_frame.parquet");
    has("prediction", "no trajectory predictions in these runs");
    has("verdicts", "no verdict rows in these runs");
    has("pose", "no 3D poses or 2D keypoints in these runs");
    has("ab-deltas", "no comparison was given");
    has("provenance", "has no manifest.json");
    has("provenance", RUN_A.run_id);
    has("provenance", RUN_A.session);
    has("provenance", RUN_A.model);
}

#[test]
fn a_standalone_metrics_directory_is_one_run() {
    let root = tempfile::tempdir().expect("tempdir");
    let spec = RunSpec {
        dir: ".",
        run_id: "",
        session: "",
        model: "",
    };
    write_summary(root.path(), &spec, &summary_rows(0.0, false, false));
    let html = report::render(root.path(), None).expect("render");
    let s = section(&html, "summary");
    assert_eq!(
        s.matches("<tr>").count(),
        2,
        "header and the directory itself"
    );
}

#[test]
fn a_missing_column_names_the_file_and_the_column() {
    let root = tempfile::tempdir().expect("tempdir");
    write_parquet(
        &root.path().join("r1/detection_summary.parquet"),
        vec![
            ("run_id", strs(&["r1"])),
            ("session_id", strs(&["s"])),
            ("model_version", strs(&["m"])),
            ("family", strs(&["coco"])),
            ("metric", strs(&["AP"])),
            ("category_id", opt_ints(&[None])),
            ("category_name", opt_strs(&[None])),
        ],
    );
    let e = report::render(root.path(), None).expect_err("no value column");
    let msg = e.to_string();
    assert!(
        msg.contains("r1/detection_summary.parquet") && msg.contains("missing column `value`"),
        "{msg}"
    );
    assert!(
        matches!(e, report::ReportError::MissingColumn { ref column, .. } if column == "value")
    );
}

#[test]
fn a_column_of_the_wrong_type_names_file_column_and_types() {
    let f = minimal();
    write_parquet(
        &f.metrics.join(RUN_A.dir).join("pairs_per_frame.parquet"),
        vec![
            ("camera", strs(&["cam0"])),
            ("timestamp_ns", strs(&["yesterday"])),
        ],
    );
    let msg = report::render(&f.metrics, None)
        .expect_err("bad type")
        .to_string();
    assert!(
        msg.contains("pairs_per_frame.parquet")
            && msg.contains("column `timestamp_ns` has type Utf8, expected Int64"),
        "{msg}"
    );
}

#[test]
fn a_bad_compare_directory_names_its_file() {
    let f = full();
    std::fs::remove_file(f.compare.join("compare_summary.parquet")).expect("rm");
    let msg = report::render(&f.metrics, Some(&f.compare))
        .expect_err("no compare summary")
        .to_string();
    assert!(msg.contains("compare_summary.parquet"), "{msg}");
    let gone = f.root.path().join("nope");
    let msg = report::render(&f.metrics, Some(&gone))
        .expect_err("no dir")
        .to_string();
    assert!(
        msg.contains("nope") && msg.contains("compare directory does not exist"),
        "{msg}"
    );
}

#[test]
fn a_missing_or_empty_metrics_directory_is_a_clear_error() {
    let root = tempfile::tempdir().expect("tempdir");
    let gone = root.path().join("does-not-exist");
    let msg = report::render(&gone, None)
        .expect_err("missing")
        .to_string();
    assert!(
        msg.contains("does-not-exist") && msg.contains("metrics directory does not exist"),
        "{msg}"
    );
    let msg = report::render(root.path(), None)
        .expect_err("empty")
        .to_string();
    assert!(msg.contains("no run in this metrics directory"), "{msg}");
    let file = root.path().join("file");
    std::fs::write(&file, "x").expect("write");
    let msg = report::render(&file, None).expect_err("file").to_string();
    assert!(msg.contains("not a directory"), "{msg}");
}

#[test]
fn a_malformed_manifest_names_the_file() {
    let f = minimal();
    std::fs::write(f.metrics.join("manifest.json"), "{\"inputs\": 3}").expect("write");
    let msg = report::render(&f.metrics, None)
        .expect_err("bad manifest")
        .to_string();
    assert!(
        msg.contains("manifest.json") && msg.contains("not a valid manifest"),
        "{msg}"
    );
}
