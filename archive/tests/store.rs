//! The store, the catalog and remote reads against a real S3 server (moto's, started
//! here on a free loopback port with authentication on) and against a local directory.

mod support;

use archive::catalog::{RunQuery, SessionFilter};
use archive::layout::{self, Kind};
use archive::remote::{ChunkCache, McapIndex, RangeSource, StoreObject};
use archive::{Catalog, Store};
use support::*;

/// A store of each kind: (URI, the server that must outlive it).
fn stores(tmp: &std::path::Path) -> Vec<(String, Option<S3Server>)> {
    let s3 = S3Server::start();
    s3.export(&s3.endpoint);
    vec![
        (tmp.join("local-store").display().to_string(), None),
        (s3.uri("archive"), Some(s3)),
    ]
}

#[test]
fn push_pull_round_trip_idempotent_on_both_stores() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    // One file under the multipart threshold, one well over it (parts and staging).
    let small = write_session(
        &tmp.path().join("in"),
        Spec {
            site: "north",
            cameras: &[("uav1", "uav")],
            start_ns: 1_000_000_000,
            frames: 20,
            payload: 10_000,
            ..Spec::default()
        },
    );
    let large = write_session(
        &tmp.path().join("in"),
        Spec {
            site: "north",
            cameras: &[("cctv1", "cctv")],
            start_ns: 2_000_000_000,
            frames: 60,
            payload: 400_000,
            chunk: 4 << 20,
        },
    );
    assert!(std::fs::metadata(&large).unwrap().len() > archive::store::MULTIPART_THRESHOLD);
    for (uri, _server) in stores(tmp.path()) {
        let store = Store::init(&uri).unwrap();
        Store::init(&uri).expect("init twice is fine");
        for file in [&small, &large] {
            let first = store.push(file).unwrap();
            assert_eq!(first.len(), 1);
            assert!(!first[0].existed, "{uri}: first push stored it");
            assert_eq!(first[0].sha256, sha256(file));
            let second = store.push(file).unwrap();
            assert!(second[0].existed, "{uri}: second push is a no-op");
            let out = tmp
                .path()
                .join(format!("pulled-{}", uri.len()))
                .join("s.mcap");
            store
                .pull_file(Kind::Session, &first[0].sha256, &out)
                .unwrap();
            assert_eq!(
                std::fs::read(&out).unwrap(),
                std::fs::read(file).unwrap(),
                "{uri}: same bytes back"
            );
            std::fs::remove_file(&out).unwrap();
        }
        let listed = store.list(Kind::Session).unwrap();
        assert_eq!(listed.len(), 2, "{uri}");
        assert!(store.list(Kind::Run).unwrap().is_empty());
    }
}

#[test]
fn a_session_whose_name_is_not_its_hash_is_refused_on_both_stores() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let spec = |frames, payload| Spec {
        site: "north",
        cameras: &[("uav1", "uav")],
        frames,
        payload,
        chunk: 4 << 20,
        ..Spec::default()
    };
    // One small (a single put) and one over the multipart threshold (parts straight under
    // the final key on S3: the upload must be aborted, never completed).
    let small = write_session(&tmp.path().join("in"), spec(3, 10_000));
    let large = write_session(&tmp.path().join("in"), spec(60, 400_000));
    assert!(std::fs::metadata(&large).unwrap().len() > archive::store::MULTIPART_THRESHOLD);
    let wrong = "0".repeat(64);
    for (uri, _server) in stores(tmp.path()) {
        let store = Store::init(&uri).unwrap();
        for (i, file) in [&small, &large].into_iter().enumerate() {
            let dir = tmp.path().join(format!("renamed-{}-{i}", uri.len()));
            std::fs::create_dir_all(&dir).unwrap();
            let renamed = dir.join(format!("{wrong}.mcap"));
            std::fs::copy(file, &renamed).unwrap();
            let err = store.push(&renamed).unwrap_err().to_string();
            assert!(
                err.contains("hash to") && err.contains(&wrong),
                "{uri}: {err}"
            );
            assert_eq!(
                store.size(&layout::key(Kind::Session, &wrong)).unwrap(),
                None,
                "{uri}: nothing under the claimed key"
            );
            assert!(
                store.list(Kind::Session).unwrap().is_empty(),
                "{uri}: nothing stored"
            );
        }
    }
}

#[test]
fn a_foreign_mcap_is_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("foreign.mcap");
    write_foreign(&path, 1, true);
    let store = Store::init(tmp.path().join("st").to_str().unwrap()).unwrap();
    let err = store.push(&path).unwrap_err().to_string();
    assert!(
        err.contains("foreign.mcap") && err.contains("not a sitecap"),
        "{err}"
    );
}

#[test]
fn opening_a_directory_that_is_no_store_says_how_to_make_one() {
    let tmp = tempfile::tempdir().unwrap();
    assert_refused(
        Store::open(tmp.path().to_str().unwrap()),
        &["not a sitecap store", "sitecap archive init"],
    );
}

#[test]
fn catalog_answers_and_reindex_gives_the_same_answers() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("in");
    let a = write_session(
        &dir,
        Spec {
            site: "north",
            cameras: &[("uav1", "uav"), ("cctv1", "cctv")],
            start_ns: 1_000_000_000_000,
            frames: 30,
            ..Spec::default()
        },
    );
    let b = write_session(
        &dir,
        Spec {
            site: "south",
            cameras: &[("cobot1", "cobot")],
            start_ns: 9_000_000_000_000,
            frames: 300,
            ..Spec::default()
        },
    );
    let (sa, sb) = (sha256(&a), sha256(&b));
    let gt = write_annotations(&dir, &sa, "truth");
    let r1 = write_run(&dir, &sa, "run-v1", ("detector", "v1"), &sha256(&gt));
    let r2 = write_run(&dir, &sa, "run-v2", ("detector", "v2"), &sha256(&gt));
    for (uri, _server) in stores(tmp.path()) {
        let store = Store::init(&uri).unwrap();
        let mut catalog =
            Catalog::open(&tmp.path().join(format!("cat-{}.sqlite", uri.len()))).unwrap();
        for f in [&a, &b, &gt, &r1, &r2] {
            for p in store.push(f).unwrap() {
                catalog
                    .add(&p.sha256, p.bytes, p.described.as_ref().unwrap())
                    .unwrap();
            }
        }
        let all = catalog.sessions(&SessionFilter::default()).unwrap();
        assert_eq!(
            all.iter().map(|s| s.id.clone()).collect::<Vec<_>>(),
            vec![sa.clone(), sb.clone()]
        );
        assert_eq!(all[0].cameras, vec!["cctv1", "uav1"]);
        let by_kind = catalog
            .sessions(&SessionFilter {
                kind: Some("cobot".into()),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(by_kind.len(), 1);
        assert_eq!(by_kind[0].id, sb);
        let by_site = catalog
            .sessions(&SessionFilter {
                site: Some("north".into()),
                camera: Some("uav1".into()),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(by_site.len(), 1);
        let long = catalog
            .sessions(&SessionFilter {
                min_duration_s: Some(10.0),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(
            long.iter().map(|s| &s.id).collect::<Vec<_>>(),
            vec![&sb],
            "30 frames at 10 Hz is 2.9 s, 300 is 29.9 s"
        );
        let late = catalog
            .sessions(&SessionFilter {
                from_ns: Some(5_000_000_000_000),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(late.len(), 1);

        let v2 = catalog
            .runs(&RunQuery {
                model: Some("detector@v2".into()),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(v2.len(), 1);
        assert_eq!(v2[0].run_id, "run-v2");
        assert_eq!(
            catalog
                .runs(&RunQuery {
                    model: Some("detector".into()),
                    ..Default::default()
                })
                .unwrap()
                .len(),
            2
        );
        assert_eq!(
            catalog
                .runs(&RunQuery {
                    session: Some(sa[..10].into()),
                    ..Default::default()
                })
                .unwrap()
                .len(),
            2
        );
        assert_eq!(
            catalog
                .runs(&RunQuery {
                    pipeline: Some("bbbb".into()),
                    ..Default::default()
                })
                .unwrap()
                .len(),
            2
        );
        assert_eq!(catalog.annotations_of(&sa).unwrap()[0].name, "truth");

        let lineage = catalog.lineage(&sa).unwrap();
        assert_eq!(lineage.kind, "session");
        let kinds: Vec<&str> = lineage.dependents.iter().map(|n| n.kind.as_str()).collect();
        assert_eq!(
            kinds.iter().filter(|k| **k == "run").count(),
            2,
            "{kinds:?}"
        );
        assert!(kinds.contains(&"annotations"), "{kinds:?}");
        let run = catalog.lineage("run-v1").unwrap();
        let model = run.inputs.iter().find(|n| n.role == "model").unwrap();
        assert!(
            !model.in_store && model.note.contains("detector@v1"),
            "{model:?}"
        );
        assert!(run.inputs.iter().any(|n| n.sha256 == sa && n.in_store));

        let before = catalog.dump().unwrap();
        catalog.reindex(&store).unwrap();
        assert_eq!(
            catalog.dump().unwrap(),
            before,
            "{uri}: reindex from the store alone gives the same catalog"
        );
        let mut fresh =
            Catalog::open(&tmp.path().join(format!("fresh-{}.sqlite", uri.len()))).unwrap();
        let synced = fresh.sync(&store).unwrap();
        assert_eq!(synced.added, 5);
        assert_eq!(fresh.dump().unwrap(), before);
    }
}

#[test]
fn one_camera_is_read_in_place_with_its_chunks_only_and_cached() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let session = write_session_per_camera_chunks(
        &tmp.path().join("in"),
        &["cam1", "cam2", "cam3"],
        40,
        5,
        50_000,
    );
    let size = std::fs::metadata(&session).unwrap().len();
    let sha = sha256(&session);
    for (uri, _server) in stores(tmp.path()) {
        let store = Store::init(&uri).unwrap();
        store.push(&session).unwrap();
        let cache = ChunkCache::new(tmp.path().join(format!("cache-{}", uri.len())), 1 << 30);
        let object = StoreObject::open(&store, Kind::Session, &sha, Some(cache.clone())).unwrap();
        let index = McapIndex::open(&object).unwrap().expect("a summary");
        let after_summary = object.fetched();
        assert_eq!(
            after_summary.requests, 2,
            "{uri}: one HEAD and one suffix read"
        );
        assert!(
            after_summary.bytes <= archive::remote::SUFFIX_BYTES,
            "{uri}: one suffix read: {after_summary:?}"
        );
        let mut count = 0;
        index
            .messages(&object, &["/cam/cam2/image"], |topic, _, _| {
                assert_eq!(topic, "/cam/cam2/image");
                count += 1;
                Ok(true)
            })
            .unwrap();
        assert_eq!(count, 40);
        let one_camera = object.fetched().bytes;
        assert!(
            one_camera < size * 2 / 5,
            "{uri}: one camera of three fetched {one_camera} of {size} bytes"
        );
        // The same read again comes from the cache.
        let again = StoreObject::open(&store, Kind::Session, &sha, Some(cache)).unwrap();
        let index = McapIndex::open(&again).unwrap().unwrap();
        let before = again.fetched();
        index
            .messages(&again, &["/cam/cam2/image"], |_, _, _| Ok(true))
            .unwrap();
        let after = again.fetched();
        assert_eq!(after.bytes, before.bytes, "{uri}: no chunk refetched");
        assert!(after.cache_hits > 0);
    }
}

#[test]
fn the_chunk_cache_keeps_to_its_bound() {
    let tmp = tempfile::tempdir().unwrap();
    let session = write_session(
        &tmp.path().join("in"),
        Spec {
            frames: 40,
            payload: 50_000,
            chunk: 128 << 10,
            ..Spec::default()
        },
    );
    let store = Store::init(tmp.path().join("st").to_str().unwrap()).unwrap();
    let sha = store.push(&session).unwrap()[0].sha256.clone();
    let cache = ChunkCache::new(tmp.path().join("cache"), 600 << 10);
    let object = StoreObject::open(&store, Kind::Session, &sha, Some(cache.clone())).unwrap();
    let index = McapIndex::open(&object).unwrap().unwrap();
    index.messages(&object, &[], |_, _, _| Ok(true)).unwrap();
    assert!(
        cache.used() <= 600 << 10,
        "cache holds {} bytes",
        cache.used()
    );
    assert!(cache.used() > 0);
}

#[test]
fn a_file_without_summary_is_read_by_streaming() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("nosummary.mcap");
    write_foreign(&path, 5, false);
    let source = archive::remote::LocalFile::open(&path).unwrap();
    assert!(McapIndex::open(&source).unwrap().is_none(), "no summary");
    let mut n = 0;
    archive::remote::stream_messages(&source, &["/x"], |_, _, _| {
        n += 1;
        Ok(true)
    })
    .unwrap();
    assert_eq!(n, 5);
}

#[test]
fn a_changed_object_is_named_by_verify_and_refused_by_pull() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("st");
    let store = Store::init(root.to_str().unwrap()).unwrap();
    let session = write_session(&tmp.path().join("in"), Spec::default());
    let sha = store.push(&session).unwrap()[0].sha256.clone();
    let mut catalog = Catalog::open(&tmp.path().join("c.sqlite")).unwrap();
    catalog.sync(&store).unwrap();
    assert!(archive::check::verify(&store, &mut catalog, true)
        .unwrap()
        .ok());
    // Someone flips a byte in the middle of the stored object.
    let key = root.join(layout::key(Kind::Session, &sha));
    let mut bytes = std::fs::read(&key).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0xff;
    std::fs::write(&key, &bytes).unwrap();
    let checked = archive::check::verify(&store, &mut catalog, true).unwrap();
    assert!(!checked.ok());
    assert!(
        checked.problems[0].contains(&layout::key(Kind::Session, &sha)),
        "{:?}",
        checked.problems
    );
    let dest = tmp.path().join("out").join("s.mcap");
    let err = store
        .pull_file(Kind::Session, &sha, &dest)
        .unwrap_err()
        .to_string();
    assert!(err.contains("damaged") && err.contains(&sha), "{err}");
    assert!(!dest.exists(), "nothing written under the final name");
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path().join("out")).unwrap().collect();
    assert!(leftovers.is_empty(), "no partial file left");
}

#[test]
fn s3_bad_inputs_get_clear_errors() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let s3 = S3Server::start();
    s3.export(&s3.endpoint);
    // A bucket that does not exist.
    assert_refused(
        Store::init("s3://no-such-bucket/x"),
        &["no-such-bucket", "bucket does not exist"],
    );
    // Ranges past the end.
    let store = Store::init(&s3.uri("p")).unwrap();
    let session = write_session(&tmp.path().join("in"), Spec::default());
    let sha = store.push(&session).unwrap()[0].sha256.clone();
    let key = layout::key(Kind::Session, &sha);
    let size = std::fs::metadata(&session).unwrap().len();
    let err = store
        .get_range(&key, size + 10..size + 20)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("past the end") && err.contains(&size.to_string()),
        "{err}"
    );
    let tail = store.get_range(&key, size - 10..size + 100).unwrap();
    assert_eq!(
        tail.len(),
        10,
        "a range that ends past the end is cut at the end"
    );
    // A wrong credential.
    // SAFETY: ENV_LOCK is held.
    unsafe { std::env::set_var("AWS_SECRET_ACCESS_KEY", "not-the-secret") };
    assert_refused(
        Store::open(&s3.uri("p")),
        &["refused the credentials", "AWS_SECRET_ACCESS_KEY"],
    );
}

#[test]
fn s3_connection_lost_mid_push_leaves_nothing_visible_and_the_retry_succeeds() {
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let s3 = S3Server::start();
    let proxy = CuttingProxy::start(s3.port);
    s3.export(&proxy.endpoint());
    let store = Store::init(&s3.uri("p")).unwrap();
    let large = write_session(
        &tmp.path().join("in"),
        Spec {
            frames: 100,
            payload: 400_000,
            chunk: 4 << 20,
            ..Spec::default()
        },
    );
    // The server goes away after 12 MB of the ~40 MB file: parts are in flight.
    proxy.cut_after(12 << 20);
    let err = store.push(&large).unwrap_err().to_string();
    assert!(proxy.is_down(), "the cut happened during the push: {err}");
    proxy.restore();
    assert!(
        store.list(Kind::Session).unwrap().is_empty(),
        "nothing visible after the interrupted push"
    );
    let sha = sha256(&large);
    assert_eq!(store.size(&layout::key(Kind::Session, &sha)).unwrap(), None);
    let pushed = store.push(&large).unwrap();
    assert!(!pushed[0].existed);
    assert_eq!(store.list(Kind::Session).unwrap().len(), 1);
}

/// A large push to S3 declares CRC32 and sends each part's CRC32 (`s3_parts`): the server
/// keeps the object's composite CRC32, the CRC32 of its parts' CRC32s.
#[test]
fn an_s3_push_in_parts_carries_crc32_checksums() {
    use base64::Engine;
    let _env = ENV_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = tempfile::tempdir().unwrap();
    let s3 = S3Server::start();
    s3.export(&s3.endpoint);
    let store = Store::init(&s3.uri("crc")).unwrap();
    let large = write_session(
        &tmp.path().join("in"),
        Spec {
            frames: 60,
            payload: 400_000,
            chunk: 4 << 20,
            ..Spec::default()
        },
    );
    let pushed = store.push(&large).unwrap();
    let key = format!("crc/{}", pushed[0].key);
    let head = r#"
import boto3, sys
e, b, k, a, s = sys.argv[1:]
h = boto3.client("s3", endpoint_url=e, region_name="us-east-1", aws_access_key_id=a,
                 aws_secret_access_key=s).head_object(Bucket=b, Key=k, ChecksumMode="ENABLED")
print(h.get("ChecksumCRC32", "none"), h["ContentLength"])
"#;
    let out = std::process::Command::new(python())
        .args([
            "-c",
            head,
            &s3.endpoint,
            &s3.bucket,
            &key,
            &s3.access_key,
            &s3.secret_key,
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let fields: Vec<&str> = text.split_whitespace().collect();
    let bytes = std::fs::read(&large).unwrap();
    let part_crcs: Vec<u8> = bytes
        .chunks(8 << 20)
        .flat_map(|part| crc32fast::hash(part).to_be_bytes())
        .collect();
    let composite =
        base64::engine::general_purpose::STANDARD.encode(crc32fast::hash(&part_crcs).to_be_bytes());
    assert_eq!(fields.len(), 2, "{text}");
    assert_eq!(
        fields[0].split('-').next().unwrap(),
        composite,
        "the composite CRC32 of {} parts: {text}",
        part_crcs.len() / 4
    );
    assert_eq!(fields[1], bytes.len().to_string());
}
