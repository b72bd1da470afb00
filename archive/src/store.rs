//! The content-addressed store over `object_store`: immutable puts, large files uploaded
//! in parts and hashed on the way, visibility only when complete, pulls that check the
//! hash on arrival.
//!
//! How an object becomes visible only when complete:
//! - a small file (up to [`MULTIPART_THRESHOLD`]) is read and hashed first, then put in
//!   one request under its final key with put-if-absent (`If-None-Match: *` on S3, a
//!   no-clobber link on a local directory); an object store never shows half a put;
//! - a large file on S3 is uploaded in parts straight under its final key (known first: a
//!   session's id is its name, anything else is hashed first) while it is hashed again,
//!   and the upload is completed only when that hash is the key's, else aborted; S3 shows
//!   an object only once its upload completes, so an interrupted push leaves an unfinished
//!   upload that no reader ever lists;
//! - a large file on a local directory is uploaded under `staging/<random>` and linked to
//!   its final key with a no-clobber hard link when its hash checks.
//! - a directory's files go up first, each under `blobs/<sha256>`; its manifest last, and
//!   the manifest's key is what readers list.
//!
//! A put that finds its key taken is a push of the same bytes (the key is their hash): it
//! succeeds as a no-op, so concurrent pushes from several processes or machines are safe.
//! Two S3 pushes of the same large file that start before either completes both complete:
//! the second writes the same bytes under the same key, so a reader sees those bytes either
//! way (object_store exposes no conditional multipart complete yet).

use crate::describe::{self, Described};
use crate::layout::{self, Kind};
use crate::s3_parts::{Part, PartError, PartTarget, Upload};
use crate::uri::StoreUri;
use crate::ArchiveError;
use futures::StreamExt;
use object_store::path::Path as ObjPath;
use object_store::{
    GetOptions, GetRange, ObjectStore, ObjectStoreExt, PutMode, PutOptions, PutPayload,
    WriteMultipart,
};
use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Files larger than this go up in parts.
pub const MULTIPART_THRESHOLD: u64 = 16 << 20;
/// The size of one uploaded part (MiB), unless `SITECAP_PUSH_PART_MIB` says otherwise.
/// Measured against moto (docs/decisions.md, "Push throughput against boto3"): 8 MiB
/// parts, as boto3's, beat 16 and 32 MiB ones.
const PART_MIB: usize = 8;
/// Parts in flight at once, unless `SITECAP_PUSH_PARTS_IN_FLIGHT` says otherwise (64 MiB
/// of buffers): fewer left the server idle between parts, more gained nothing.
const PARTS_IN_FLIGHT: usize = 8;

/// A store, opened.
pub struct Store {
    uri: StoreUri,
    inner: Arc<dyn ObjectStore>,
    prefix: String,
    /// S3's multipart uploads with CRC32 parts (None: a local store, or an S3 configuration
    /// `s3_parts` does not cover, whose uploads stay with object_store).
    parts: Option<Arc<PartTarget>>,
    rt: tokio::runtime::Runtime,
}

/// What a push did with one object.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Pushed {
    pub kind: Kind,
    pub sha256: String,
    pub key: String,
    pub bytes: u64,
    /// The store had it already (a no-op).
    pub existed: bool,
    pub path: PathBuf,
    /// What the file says about itself, for the catalog.
    #[serde(skip)]
    pub described: Option<Described>,
}

/// One object as the store lists it.
#[derive(Debug, Clone)]
pub struct Listed {
    pub kind: Kind,
    pub sha256: String,
    pub bytes: u64,
}

impl Store {
    /// Creates a store at `uri` (a local directory is made; an S3 bucket must exist), or
    /// opens the one already there.
    pub fn init(uri: &str) -> Result<Store, ArchiveError> {
        let store = Store::connect(uri, true)?;
        let marker = format!("{{\"format\":\"{}\"}}\n", layout::MARKER_FORMAT);
        match store.put_new(layout::MARKER, marker.into_bytes()) {
            Ok(_) => Ok(store),
            Err(_) if store.read_marker().is_ok() => Ok(store),
            Err(e) => Err(e),
        }
    }

    /// Opens the store at `uri`, which `init` made.
    pub fn open(uri: &str) -> Result<Store, ArchiveError> {
        let store = Store::connect(uri, false)?;
        store.read_marker()?;
        Ok(store)
    }

    fn connect(uri: &str, create: bool) -> Result<Store, ArchiveError> {
        let uri = StoreUri::parse(uri)?;
        let opened = uri.open(create)?;
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| ArchiveError::Other(format!("cannot start the I/O runtime: {e}")))?;
        Ok(Store {
            uri,
            inner: opened.store,
            prefix: opened.prefix,
            parts: opened.parts.map(Arc::new),
            rt,
        })
    }

    fn read_marker(&self) -> Result<(), ArchiveError> {
        let bytes = self.get_bytes(layout::MARKER).map_err(|e| match e {
            ArchiveError::Object { key, message, .. } if message.starts_with("no such object") => {
                ArchiveError::Store {
                    store: self.uri(),
                    message: format!(
                        "not a sitecap store (no {key}); create one with `sitecap archive init {}`",
                        self.uri()
                    ),
                }
            }
            e => e,
        })?;
        let ok = serde_json::from_slice::<serde_json::Value>(&bytes)
            .ok()
            .and_then(|v| v.get("format").and_then(|f| f.as_str()).map(str::to_owned))
            .is_some_and(|f| f == layout::MARKER_FORMAT);
        if !ok {
            return Err(ArchiveError::Store {
                store: self.uri(),
                message: format!(
                    "{} is not a {} marker",
                    layout::MARKER,
                    layout::MARKER_FORMAT
                ),
            });
        }
        Ok(())
    }

    /// The store's URI, as a user writes it.
    pub fn uri(&self) -> String {
        self.uri.display()
    }

    /// The parsed URI.
    pub fn store_uri(&self) -> &StoreUri {
        &self.uri
    }

    fn path(&self, key: &str) -> ObjPath {
        if self.prefix.is_empty() {
            ObjPath::from(key)
        } else {
            ObjPath::from(format!("{}/{key}", self.prefix))
        }
    }

    /// Turns an object_store error into one that names the store, the key and the fix.
    fn error(&self, key: &str, e: object_store::Error) -> ArchiveError {
        let denied = matches!(
            e,
            object_store::Error::Unauthenticated { .. }
                | object_store::Error::PermissionDenied { .. }
        );
        let missing = matches!(e, object_store::Error::NotFound { .. });
        self.refusal(key, e.to_string(), denied, missing)
    }

    /// The same for a refused multipart request of `s3_parts`.
    fn part_error(&self, key: &str, e: PartError) -> ArchiveError {
        self.refusal(key, e.0, false, false)
    }

    fn refusal(&self, key: &str, text: String, denied: bool, missing: bool) -> ArchiveError {
        let denied = denied
            || text.contains("InvalidAccessKeyId")
            || text.contains("SignatureDoesNotMatch")
            || text.contains("AccessDenied");
        let message = if text.contains("NoSuchBucket") {
            "the bucket does not exist; create it first (sitecap does not create buckets)"
                .to_string()
        } else if missing {
            "no such object in the store".to_string()
        } else if denied {
            format!(
                "the store refused the credentials ({text}); check AWS_ACCESS_KEY_ID, \
                 AWS_SECRET_ACCESS_KEY and AWS_PROFILE"
            )
        } else {
            text
        };
        ArchiveError::Object {
            store: self.uri(),
            key: key.to_string(),
            message,
        }
    }

    /// Puts `bytes` under `key` unless the key is taken; Ok(false) when it was.
    fn put_new(&self, key: &str, bytes: Vec<u8>) -> Result<bool, ArchiveError> {
        let opts = PutOptions {
            mode: PutMode::Create,
            ..Default::default()
        };
        let put = self.rt.block_on(self.inner.put_opts(
            &self.path(key),
            PutPayload::from(bytes),
            opts,
        ));
        match put {
            Ok(_) => Ok(true),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(false),
            Err(e) => Err(self.error(key, e)),
        }
    }

    /// The whole object under `key` (small objects only: markers, manifests).
    pub fn get_bytes(&self, key: &str) -> Result<Vec<u8>, ArchiveError> {
        let path = self.path(key);
        self.rt
            .block_on(async { self.inner.get(&path).await?.bytes().await })
            .map(|b| b.to_vec())
            .map_err(|e| self.error(key, e))
    }

    /// The object's size, or None when the store does not have it.
    pub fn size(&self, key: &str) -> Result<Option<u64>, ArchiveError> {
        match self.rt.block_on(self.inner.head(&self.path(key))) {
            Ok(meta) => Ok(Some(meta.size)),
            Err(object_store::Error::NotFound { .. }) => Ok(None),
            Err(e) => Err(self.error(key, e)),
        }
    }

    /// Bytes `range` of the object under `key`. A range that starts past the end is an
    /// error naming the object's size; one that ends past it is cut at the end.
    pub fn get_range(&self, key: &str, range: Range<u64>) -> Result<Vec<u8>, ArchiveError> {
        self.get_with(key, GetRange::Bounded(range))
    }

    /// The last `n` bytes of the object under `key` (all of it when it is shorter).
    pub fn get_suffix(&self, key: &str, n: u64) -> Result<Vec<u8>, ArchiveError> {
        self.get_with(key, GetRange::Suffix(n))
    }

    fn get_with(&self, key: &str, range: GetRange) -> Result<Vec<u8>, ArchiveError> {
        let path = self.path(key);
        let opts = GetOptions {
            range: Some(range.clone()),
            ..Default::default()
        };
        let got = self
            .rt
            .block_on(async { self.inner.get_opts(&path, opts).await?.bytes().await });
        match got {
            Ok(b) => Ok(b.to_vec()),
            Err(e) => {
                let size = self.size(key).ok().flatten();
                let mut err = self.error(key, e);
                if let (ArchiveError::Object { message, .. }, Some(size), GetRange::Bounded(r)) =
                    (&mut err, size, &range)
                {
                    if r.start >= size {
                        *message = format!(
                            "range {}..{} starts past the end of the object ({size} bytes)",
                            r.start, r.end
                        );
                    }
                }
                Err(err)
            }
        }
    }

    /// Pushes a session, annotation layer or run file, or a metrics, compare or report
    /// directory (with its manifest). Returns one entry per object the push concerned.
    pub fn push(&self, path: &Path) -> Result<Vec<Pushed>, ArchiveError> {
        if path.is_dir() {
            self.push_dir(path)
        } else {
            self.push_file(path).map(|p| vec![p])
        }
    }

    /// Pushes one MCAP layer file under its kind's prefix.
    pub fn push_file(&self, path: &Path) -> Result<Pushed, ArchiveError> {
        let described = describe::describe_file(path)?;
        let kind = described.kind;
        // A session's file name is its id: the push checks that the bytes agree.
        let claimed = path
            .file_stem()
            .and_then(|s| s.to_str())
            .filter(|s| kind == Kind::Session && layout::is_sha256(s))
            .map(str::to_owned);
        let mut pushed = self.put_file(kind, path, claimed.as_deref())?;
        pushed.described = Some(described);
        Ok(pushed)
    }

    /// Uploads `path` as an object of `kind`, checking its sha256 against `expected`.
    fn put_file(
        &self,
        kind: Kind,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<Pushed, ArchiveError> {
        let bytes = std::fs::metadata(path)
            .map_err(|e| ArchiveError::io(path, e))?
            .len();
        if let Some(sha) = expected {
            let key = layout::key(kind, sha);
            if self.size(&key)?.is_some() {
                // Hash it anyway: a push must not report success for a file whose bytes
                // are not the ones the store holds under its name.
                let (actual, _) = hash_path(path)?;
                check_hash(path, sha, &actual)?;
                return Ok(pushed(kind, sha, key, bytes, true, path));
            }
        }
        let (sha, existed) = if bytes <= MULTIPART_THRESHOLD {
            self.put_small(kind, path, expected)?
        } else {
            self.put_large(kind, path, expected)?
        };
        Ok(pushed(
            kind,
            &sha,
            layout::key(kind, &sha),
            bytes,
            existed,
            path,
        ))
    }

    fn put_small(
        &self,
        kind: Kind,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<(String, bool), ArchiveError> {
        let data = std::fs::read(path).map_err(|e| ArchiveError::io(path, e))?;
        let sha = hex::encode(Sha256::digest(&data));
        if let Some(expected) = expected {
            check_hash(path, expected, &sha)?;
        }
        let created = self.put_new(&layout::key(kind, &sha), data)?;
        Ok((sha, !created))
    }

    fn put_large(
        &self,
        kind: Kind,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<(String, bool), ArchiveError> {
        match self.uri {
            StoreUri::S3 { .. } => self.put_large_direct(kind, path, expected),
            StoreUri::Local(_) => self.put_large_staged(kind, path, expected),
        }
    }

    /// On S3: the parts go straight under the final key, and the upload is completed only
    /// when the bytes sent hash to that key (else it is aborted), so the key never holds
    /// other bytes and nothing is visible before the complete. The key must be known before
    /// the first part: a session's id is its name; anything else is hashed first (a local
    /// read, far faster than the upload). Why not staging and a conditional copy: see
    /// docs/decisions.md, "Push without the staging copy".
    fn put_large_direct(
        &self,
        kind: Kind,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<(String, bool), ArchiveError> {
        let sha = match expected {
            Some(sha) => sha.to_string(),
            None => {
                let (sha, _) = hash_path(path)?;
                if self.size(&layout::key(kind, &sha))?.is_some() {
                    return Ok((sha, true));
                }
                sha
            }
        };
        self.upload_parts(&layout::key(kind, &sha), path, Some(&sha))?;
        Ok((sha, false))
    }

    /// On a local directory: parts into `staging/`, then a no-clobber hard link to the final
    /// key (a rename would replace an object pushed meanwhile).
    fn put_large_staged(
        &self,
        kind: Kind,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<(String, bool), ArchiveError> {
        let staging = format!("staging/{}", staging_name());
        let sha = self.upload_parts(&staging, path, expected);
        let result = sha.and_then(|sha| {
            let created = self.copy_new(&staging, &layout::key(kind, &sha))?;
            Ok((sha, !created))
        });
        // The staging object is garbage whether the copy worked or not.
        let _ = self.rt.block_on(self.inner.delete(&self.path(&staging)));
        result
    }

    /// Streams `path` into a multipart upload at `key`, hashing it; returns the sha256.
    /// With `expected`, an upload whose bytes hash otherwise is aborted, never completed.
    fn upload_parts(
        &self,
        key: &str,
        path: &Path,
        expected: Option<&str>,
    ) -> Result<String, ArchiveError> {
        let (part_bytes, in_flight) = part_plan()?;
        let mut file = std::fs::File::open(path).map_err(|e| ArchiveError::io(path, e))?;
        let plan = PartPlan {
            path,
            part_bytes,
            in_flight,
        };
        match &self.parts {
            Some(target) => self.upload_crc32_parts(target, key, &mut file, &plan, expected),
            None => self.upload_store_parts(key, &mut file, &plan, expected),
        }
    }

    /// S3: the parts carry CRC32 checksums (`s3_parts`), `in_flight` at once.
    fn upload_crc32_parts(
        &self,
        target: &Arc<PartTarget>,
        key: &str,
        file: &mut std::fs::File,
        plan: &PartPlan<'_>,
        expected: Option<&str>,
    ) -> Result<String, ArchiveError> {
        let location = self.path(key).to_string();
        self.rt.block_on(async {
            let upload = target
                .create(&location)
                .await
                .map_err(|e| self.part_error(key, e))?;
            let sent = send_parts(target, &upload, file, plan)
                .await
                .and_then(|(sha, parts)| match expected {
                    Some(e) => check_hash(plan.path, e, &sha)
                        .map(|()| (sha, parts))
                        .map_err(SendError::Local),
                    None => Ok((sha, parts)),
                });
            let (sha, parts) = match sent {
                Ok(done) => done,
                Err(e) => {
                    target.abort(&upload).await;
                    return Err(match e {
                        SendError::Local(e) => e,
                        SendError::Refused(e) => self.part_error(key, e),
                    });
                }
            };
            if let Err(e) = target.complete(&upload, &parts).await {
                target.abort(&upload).await;
                return Err(self.part_error(key, e));
            }
            Ok(sha)
        })
    }

    /// A local store (or an S3 configuration `s3_parts` does not cover): object_store's
    /// multipart upload.
    fn upload_store_parts(
        &self,
        key: &str,
        file: &mut std::fs::File,
        plan: &PartPlan<'_>,
        expected: Option<&str>,
    ) -> Result<String, ArchiveError> {
        let path = plan.path;
        let location = self.path(key);
        self.rt.block_on(async {
            let upload = self
                .inner
                .put_multipart(&location)
                .await
                .map_err(|e| self.error(key, e))?;
            let mut writer = WriteMultipart::new_with_chunk_size(upload, plan.part_bytes);
            let mut hasher = Sha256::new();
            loop {
                let buf = match next_part(file, plan, &mut hasher) {
                    Ok(Some(buf)) => buf,
                    Ok(None) => break,
                    Err(e) => {
                        let _ = writer.abort().await;
                        return Err(e);
                    }
                };
                if let Err(e) = writer.wait_for_capacity(plan.in_flight).await {
                    let _ = writer.abort().await;
                    return Err(self.error(key, e));
                }
                writer.put(bytes::Bytes::from(buf));
            }
            let sha = hex::encode(hasher.finalize());
            if let Some(Err(e)) = expected.map(|e| check_hash(path, e, &sha)) {
                let _ = writer.abort().await;
                return Err(e);
            }
            writer.finish().await.map_err(|e| self.error(key, e))?;
            Ok(sha)
        })
    }

    /// Copies `from` to `to` unless `to` exists; Ok(false) when it did.
    fn copy_new(&self, from: &str, to: &str) -> Result<bool, ArchiveError> {
        let copied = self.rt.block_on(
            self.inner
                .copy_if_not_exists(&self.path(from), &self.path(to)),
        );
        match copied {
            Ok(()) => Ok(true),
            Err(object_store::Error::AlreadyExists { .. }) => Ok(false),
            Err(e) => Err(self.error(to, e)),
        }
    }

    /// Pushes a metrics, compare or report directory: its files as blobs, each checked
    /// against the manifest, then its signature, then its manifest (the commit point).
    pub fn push_dir(&self, dir: &Path) -> Result<Vec<Pushed>, ArchiveError> {
        let (manifest, manifest_bytes) =
            audit::Manifest::read(dir).map_err(|e| ArchiveError::file(dir, e.to_string()))?;
        let sha = hex::encode(Sha256::digest(&manifest_bytes));
        let key = layout::key(Kind::Dir, &sha);
        let manifest_path = dir.join(audit::MANIFEST);
        let described = describe::describe_manifest(&manifest);
        if self.size(&key)?.is_some() {
            let mut p = pushed(
                Kind::Dir,
                &sha,
                key,
                manifest_bytes.len() as u64,
                true,
                &manifest_path,
            );
            p.described = Some(described);
            return Ok(vec![p]);
        }
        let mut out = Vec::new();
        for entry in &manifest.outputs {
            let file = dir.join(&entry.path);
            let blob = self.put_file(Kind::Blob, &file, Some(&entry.sha256)).map_err(|e| match e {
                ArchiveError::File { path, message } => ArchiveError::file(
                    path,
                    format!("{message}; the directory changed since its manifest was written (re-run the command that made it)"),
                ),
                e => e,
            })?;
            out.push(blob);
        }
        let sig_path = dir.join(audit::SIGNATURE);
        if sig_path.exists() {
            let sig = std::fs::read(&sig_path).map_err(|e| ArchiveError::io(&sig_path, e))?;
            self.put_new(&layout::signature_key(&sha), sig)?;
        }
        let created = self.put_new(&key, manifest_bytes.clone())?;
        let mut p = pushed(
            Kind::Dir,
            &sha,
            key,
            manifest_bytes.len() as u64,
            !created,
            &manifest_path,
        );
        p.described = Some(described);
        out.push(p);
        Ok(out)
    }

    /// Downloads the object of `kind` and hash `sha` to `dest`, through a hidden partial
    /// file beside it, refusing it when its bytes do not hash to `sha`.
    pub fn pull_file(&self, kind: Kind, sha: &str, dest: &Path) -> Result<(), ArchiveError> {
        let key = layout::key(kind, sha);
        let dir = dest
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(|e| ArchiveError::io(dir, e))?;
        let mut partial = tempfile::Builder::new()
            .prefix(".sitecap-pull.")
            .suffix(".partial")
            .tempfile_in(dir)
            .map_err(|e| ArchiveError::io(dir, e))?;
        let actual = self.stream_into(&key, partial.as_file_mut(), dest)?;
        if actual != sha {
            return Err(self.damaged(&key, &actual));
        }
        partial
            .as_file()
            .sync_all()
            .map_err(|e| ArchiveError::io(dest, e))?;
        match partial.persist_noclobber(dest) {
            Ok(_) => Ok(()),
            // The same content is there already (its name is its hash, or a manifest lists it).
            Err(_) if hash_path(dest).is_ok_and(|(h, _)| h == sha) => Ok(()),
            Err(e) => Err(ArchiveError::file(
                dest,
                format!(
                    "exists with other content; not overwriting it ({})",
                    e.error
                ),
            )),
        }
    }

    fn damaged(&self, key: &str, actual: &str) -> ArchiveError {
        ArchiveError::Object {
            store: self.uri(),
            key: key.into(),
            message: format!(
                "damaged: its bytes hash to {actual}, not the hash its name says; refusing it \
                 (run `sitecap archive verify --deep`, and push the object again from a good copy)"
            ),
        }
    }

    /// Streams the object under `key` into `out`, hashing it; returns the sha256.
    fn stream_into(
        &self,
        key: &str,
        out: &mut std::fs::File,
        dest: &Path,
    ) -> Result<String, ArchiveError> {
        let (sha, _) = self.stream_hashed(key, |piece| {
            out.write_all(piece).map_err(|e| ArchiveError::io(dest, e))
        })?;
        Ok(sha)
    }

    /// Re-hashes the object under `key`; returns the sha256 and the size.
    pub fn hash_object(&self, key: &str) -> Result<(String, u64), ArchiveError> {
        self.stream_hashed(key, |_| Ok(()))
    }

    /// Streams the object under `key` through `sink` piece by piece, hashing and counting
    /// it; returns the sha256 and the size.
    fn stream_hashed(
        &self,
        key: &str,
        mut sink: impl FnMut(&[u8]) -> Result<(), ArchiveError>,
    ) -> Result<(String, u64), ArchiveError> {
        let location = self.path(key);
        self.rt.block_on(async {
            let mut stream = self
                .inner
                .get(&location)
                .await
                .map_err(|e| self.error(key, e))?
                .into_stream();
            let mut hasher = Sha256::new();
            let mut n = 0u64;
            while let Some(piece) = stream.next().await {
                let piece = piece.map_err(|e| self.error(key, e))?;
                n += piece.len() as u64;
                hasher.update(&piece);
                sink(&piece)?;
            }
            Ok((hex::encode(hasher.finalize()), n))
        })
    }

    /// A directory's manifest, checked against its hash.
    pub fn manifest(&self, sha: &str) -> Result<(audit::Manifest, Vec<u8>), ArchiveError> {
        let key = layout::key(Kind::Dir, sha);
        let bytes = self.get_bytes(&key)?;
        let actual = hex::encode(Sha256::digest(&bytes));
        if actual != sha {
            return Err(self.damaged(&key, &actual));
        }
        let manifest = serde_json::from_slice(&bytes).map_err(|e| ArchiveError::Object {
            store: self.uri(),
            key: key.clone(),
            message: format!("not a sitecap manifest: {e}"),
        })?;
        Ok((manifest, bytes))
    }

    /// A directory's signature line, when it was signed.
    pub fn signature(&self, sha: &str) -> Result<Option<Vec<u8>>, ArchiveError> {
        let key = layout::signature_key(sha);
        match self.size(&key)? {
            Some(_) => self.get_bytes(&key).map(Some),
            None => Ok(None),
        }
    }

    /// Pulls a directory into `dest` (made through a hidden partial directory, then
    /// renamed): every file checked against the manifest, the manifest against its hash.
    pub fn pull_dir(&self, sha: &str, dest: &Path) -> Result<(), ArchiveError> {
        if dest.exists() {
            return Err(ArchiveError::file(
                dest,
                "exists; pull a directory into a new path",
            ));
        }
        let (manifest, bytes) = self.manifest(sha)?;
        let parent = dest
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|e| ArchiveError::io(parent, e))?;
        let partial = tempfile::Builder::new()
            .prefix(".sitecap-pull.")
            .suffix(".partial")
            .tempdir_in(parent)
            .map_err(|e| ArchiveError::io(parent, e))?;
        for entry in &manifest.outputs {
            let rel = Path::new(&entry.path);
            if rel.is_absolute()
                || rel
                    .components()
                    .any(|c| matches!(c, std::path::Component::ParentDir))
            {
                return Err(ArchiveError::Object {
                    store: self.uri(),
                    key: layout::key(Kind::Dir, sha),
                    message: format!("lists a file outside its directory: {}", entry.path),
                });
            }
            self.pull_file(Kind::Blob, &entry.sha256, &partial.path().join(rel))?;
        }
        let write = |name: &str, data: &[u8]| {
            let p = partial.path().join(name);
            std::fs::write(&p, data).map_err(|e| ArchiveError::io(&p, e))
        };
        if let Some(sig) = self.signature(sha)? {
            write(audit::SIGNATURE, &sig)?;
        }
        write(audit::MANIFEST, &bytes)?;
        let tmp = partial.keep();
        std::fs::rename(&tmp, dest).map_err(|e| {
            let _ = std::fs::remove_dir_all(&tmp);
            ArchiveError::io(dest, e)
        })
    }

    /// Every object of `kind` in the store, by its final key.
    pub fn list(&self, kind: Kind) -> Result<Vec<Listed>, ArchiveError> {
        let prefix = self.path(kind.dir());
        let strip = if self.prefix.is_empty() {
            String::new()
        } else {
            format!("{}/", self.prefix)
        };
        self.rt.block_on(async {
            let mut out = Vec::new();
            let mut stream = self.inner.list(Some(&prefix));
            while let Some(meta) = stream.next().await {
                let meta = meta.map_err(|e| self.error(kind.dir(), e))?;
                let loc = meta.location.to_string();
                let rel = loc.strip_prefix(&strip).unwrap_or(&loc);
                if let Some((k, sha)) = layout::parse_key(rel) {
                    if k == kind {
                        out.push(Listed {
                            kind,
                            sha256: sha,
                            bytes: meta.size,
                        });
                    }
                }
            }
            out.sort_by(|a, b| a.sha256.cmp(&b.sha256));
            Ok(out)
        })
    }
}

/// How a file goes up in parts.
struct PartPlan<'a> {
    path: &'a Path,
    part_bytes: usize,
    in_flight: usize,
}

/// Why sending the parts stopped: on this side (the file could not be read, or its bytes
/// were not the key's), or the store refused a part after its retries.
enum SendError {
    Local(ArchiveError),
    Refused(PartError),
}

impl From<ArchiveError> for SendError {
    fn from(e: ArchiveError) -> Self {
        SendError::Local(e)
    }
}

/// The next part of `file`, hashed into `hasher`; None at its end. Each part is read into a
/// buffer of its own and handed over whole: the bytes are read once and never copied again
/// on this side of the socket.
fn next_part(
    file: &mut std::fs::File,
    plan: &PartPlan<'_>,
    hasher: &mut Sha256,
) -> Result<Option<Vec<u8>>, ArchiveError> {
    let mut buf = vec![0u8; plan.part_bytes];
    let n = read_full(file, &mut buf).map_err(|e| ArchiveError::io(plan.path, e))?;
    if n == 0 {
        return Ok(None);
    }
    buf.truncate(n);
    hasher.update(&buf);
    Ok(Some(buf))
}

/// Reads `file` part by part (`next_part`) and sends each part on the runtime's workers,
/// `in_flight` at once; returns the file's sha256 and the sent parts in order.
async fn send_parts(
    target: &Arc<PartTarget>,
    upload: &Upload,
    file: &mut std::fs::File,
    plan: &PartPlan<'_>,
) -> Result<(String, Vec<Part>), SendError> {
    let mut hasher = Sha256::new();
    let mut running = std::collections::VecDeque::new();
    let mut parts = Vec::new();
    let result = async {
        for number in 1.. {
            let Some(buf) = next_part(file, plan, &mut hasher)? else {
                break;
            };
            if running.len() >= plan.in_flight {
                if let Some(oldest) = running.pop_front() {
                    parts.push(joined(oldest).await?);
                }
            }
            let (target, upload) = (Arc::clone(target), upload.clone());
            running.push_back(tokio::spawn(async move {
                target
                    .put_part(&upload, number, bytes::Bytes::from(buf))
                    .await
            }));
        }
        while let Some(oldest) = running.pop_front() {
            parts.push(joined(oldest).await?);
        }
        Ok::<(), SendError>(())
    }
    .await;
    if result.is_err() {
        // Parts still on their way are of an upload about to be aborted.
        for handle in running {
            handle.abort();
        }
    }
    result.map(|()| (hex::encode(hasher.finalize()), parts))
}

/// The part a spawned upload sent, or why it did not.
async fn joined(
    handle: tokio::task::JoinHandle<Result<Part, PartError>>,
) -> Result<Part, SendError> {
    match handle.await {
        Ok(part) => part.map_err(SendError::Refused),
        Err(e) => Err(SendError::Refused(PartError(format!(
            "a part's upload stopped: {e}"
        )))),
    }
}

fn pushed(kind: Kind, sha: &str, key: String, bytes: u64, existed: bool, path: &Path) -> Pushed {
    Pushed {
        kind,
        sha256: sha.to_string(),
        key,
        bytes,
        existed,
        path: path.to_path_buf(),
        described: None,
    }
}

fn check_hash(path: &Path, expected: &str, actual: &str) -> Result<(), ArchiveError> {
    if expected == actual {
        return Ok(());
    }
    Err(ArchiveError::file(
        path,
        format!("its bytes hash to {actual}, not {expected} as its name or manifest says; not pushing it"),
    ))
}

/// sha256 and size of a local file, streamed.
pub fn hash_path(path: &Path) -> Result<(String, u64), ArchiveError> {
    audit::hash_file(path).map_err(|e| ArchiveError::file(path, e.to_string()))
}

/// The part size in bytes and the parts in flight of a multipart upload: the defaults, or
/// what `SITECAP_PUSH_PART_MIB` (5 to 5120: S3's limits) and `SITECAP_PUSH_PARTS_IN_FLIGHT`
/// (1 to 64) say.
fn part_plan() -> Result<(usize, usize), ArchiveError> {
    let mib = env_in("SITECAP_PUSH_PART_MIB", PART_MIB, 5..=5120)?;
    let in_flight = env_in("SITECAP_PUSH_PARTS_IN_FLIGHT", PARTS_IN_FLIGHT, 1..=64)?;
    Ok((mib << 20, in_flight))
}

/// The whole number in environment variable `name`, or `default` when it is unset.
fn env_in(
    name: &str,
    default: usize,
    range: std::ops::RangeInclusive<usize>,
) -> Result<usize, ArchiveError> {
    let Ok(text) = std::env::var(name) else {
        return Ok(default);
    };
    match text.trim().parse::<usize>() {
        Ok(n) if range.contains(&n) => Ok(n),
        _ => Err(ArchiveError::Other(format!(
            "{name}={text} is not a whole number from {} to {}; unset it for the default ({default})",
            range.start(),
            range.end()
        ))),
    }
}

/// Reads until `buf` is full or the file ends.
fn read_full(file: &mut std::fs::File, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match file.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

/// A staging name no other process picks: pid, time and a counter.
fn staging_name() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    format!(
        "{}-{nanos}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

#[cfg(test)]
mod tests {
    use super::env_in;

    #[test]
    fn a_push_setting_is_its_default_when_unset_and_refused_out_of_range() {
        // Names of this test's own: tests run in parallel and share the environment.
        assert_eq!(
            env_in("SITECAP_TEST_ENV_IN_UNSET", 16, 5..=5120).unwrap(),
            16
        );
        std::env::set_var("SITECAP_TEST_ENV_IN_GOOD", " 32 ");
        assert_eq!(
            env_in("SITECAP_TEST_ENV_IN_GOOD", 16, 5..=5120).unwrap(),
            32
        );
        for bad in ["4", "6000", "sixteen", ""] {
            std::env::set_var("SITECAP_TEST_ENV_IN_BAD", bad);
            let err = env_in("SITECAP_TEST_ENV_IN_BAD", 16, 5..=5120).unwrap_err();
            assert!(err.to_string().contains("SITECAP_TEST_ENV_IN_BAD"), "{err}");
            assert!(err.to_string().contains("5 to 5120"), "{err}");
        }
    }
}
