//! Store URIs: a local directory (`/srv/archive`, `./archive`, `file:///srv/archive`) or
//! `s3://bucket/prefix` on any S3-compatible server. For S3, the endpoint, region and
//! credentials come from the usual AWS environment variables (`AWS_ENDPOINT_URL`,
//! `AWS_REGION`, `AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`, `AWS_SESSION_TOKEN`) and,
//! for what they leave unset, from the profile (`AWS_PROFILE`, else `default`) of
//! `~/.aws/credentials` and `~/.aws/config` (or `AWS_SHARED_CREDENTIALS_FILE`,
//! `AWS_CONFIG_FILE`).

use crate::s3_parts::PartTarget;
use crate::ArchiveError;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey, Checksum, S3CopyIfNotExists};
use object_store::local::LocalFileSystem;
use object_store::{BackoffConfig, ObjectStore, RetryConfig};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// A store's URI, opened: the object store, the key prefix inside it, and for S3 where
/// multipart uploads go.
pub(crate) struct Opened {
    pub store: Arc<dyn ObjectStore>,
    pub prefix: String,
    pub parts: Option<PartTarget>,
}

/// Where a store lives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreUri {
    Local(PathBuf),
    S3 { bucket: String, prefix: String },
}

impl StoreUri {
    /// Parses `s3://bucket/prefix`, `file:///dir` or a plain directory path.
    pub fn parse(uri: &str) -> Result<StoreUri, ArchiveError> {
        if let Some(rest) = uri.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            if bucket.is_empty() {
                return Err(ArchiveError::Uri {
                    uri: uri.into(),
                    message: "no bucket; write s3://BUCKET/PREFIX".into(),
                });
            }
            return Ok(StoreUri::S3 {
                bucket: bucket.into(),
                prefix: prefix.trim_matches('/').into(),
            });
        }
        if uri.contains("://") && !uri.starts_with("file://") {
            return Err(ArchiveError::Uri {
                uri: uri.into(),
                message: "unknown scheme; a store is a local directory or s3://BUCKET/PREFIX"
                    .into(),
            });
        }
        let path = uri.strip_prefix("file://").unwrap_or(uri);
        if path.is_empty() {
            return Err(ArchiveError::Uri {
                uri: uri.into(),
                message: "empty path".into(),
            });
        }
        Ok(StoreUri::Local(PathBuf::from(path)))
    }

    /// The URI as a user writes it, with a local path made absolute.
    pub fn display(&self) -> String {
        match self {
            StoreUri::Local(p) => std::path::absolute(p)
                .unwrap_or_else(|_| p.clone())
                .display()
                .to_string(),
            StoreUri::S3 { bucket, prefix } if prefix.is_empty() => format!("s3://{bucket}"),
            StoreUri::S3 { bucket, prefix } => format!("s3://{bucket}/{prefix}"),
        }
    }

    /// Opens the store (for S3 also where multipart uploads go, `s3_parts`). A local
    /// directory is created when `create` is set (by `archive init`), and must exist
    /// otherwise.
    pub(crate) fn open(&self, create: bool) -> Result<Opened, ArchiveError> {
        match self {
            StoreUri::Local(dir) => {
                if create {
                    std::fs::create_dir_all(dir).map_err(|e| ArchiveError::io(dir, e))?;
                } else if !dir.is_dir() {
                    return Err(ArchiveError::Uri {
                        uri: self.display(),
                        message: "no such directory; create a store with `sitecap archive init`"
                            .into(),
                    });
                }
                let fs = LocalFileSystem::new_with_prefix(dir).map_err(|e| ArchiveError::Uri {
                    uri: self.display(),
                    message: e.to_string(),
                })?;
                Ok(Opened {
                    store: Arc::new(fs),
                    prefix: String::new(),
                    parts: None,
                })
            }
            StoreUri::S3 { bucket, prefix } => {
                let (s3, parts) = s3(self, bucket)?;
                Ok(Opened {
                    store: Arc::new(s3),
                    prefix: prefix.clone(),
                    parts,
                })
            }
        }
    }
}

fn s3(
    uri: &StoreUri,
    bucket: &str,
) -> Result<(object_store::aws::AmazonS3, Option<PartTarget>), ArchiveError> {
    let mut builder = AmazonS3Builder::from_env()
        .with_bucket_name(bucket)
        // Copy-if-absent through a one-part multipart upload completed with
        // `If-None-Match: *`: the commit point of a large push (see `store`).
        .with_copy_if_not_exists(S3CopyIfNotExists::Multipart)
        .with_retry(retry_config());
    // The payload of each request unsigned (unless AWS_UNSIGNED_PAYLOAD says otherwise): a
    // signed one costs a sha256 pass per part on top of the whole file's, which the push
    // checks before completing and every pull checks again.
    if std::env::var_os("AWS_UNSIGNED_PAYLOAD").is_none() {
        builder = builder.with_unsigned_payload(true);
    }
    // Each part carries its SHA-256 and the upload declares the algorithm: an upload that
    // declares none gets a full-object CRC64NVME at complete (S3's default since 2025, and
    // moto's), for which moto copies and checksums the whole object once more while the
    // complete waits: 3.1-3.6 s against 2.5 s for 34 parts of 8 MiB (docs/decisions.md).
    if builder
        .get_config_value(&AmazonS3ConfigKey::Checksum)
        .is_none()
    {
        builder = builder.with_checksum_algorithm(Checksum::SHA256);
    }
    for (key, value) in profile_settings() {
        if builder.get_config_value(&key).is_none() {
            builder = builder.with_config(key, value);
        }
    }
    let endpoint = builder.get_config_value(&AmazonS3ConfigKey::Endpoint);
    if endpoint
        .as_deref()
        .is_some_and(|e| e.starts_with("http://"))
    {
        builder = builder.with_allow_http(true);
    }
    if builder
        .get_config_value(&AmazonS3ConfigKey::Region)
        .is_none()
    {
        builder = builder.with_region("us-east-1");
    }
    let s3 = builder.clone().build().map_err(|e| ArchiveError::Uri {
        uri: uri.display(),
        message: format!("{e}; set AWS_ENDPOINT_URL, AWS_REGION and credentials"),
    })?;
    let parts = PartTarget::from_config(&builder, s3.credentials().clone(), retries());
    Ok((s3, parts))
}

/// Retries of one request (`SITECAP_S3_RETRIES`, default 3).
fn retries() -> usize {
    std::env::var("SITECAP_S3_RETRIES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(3)
}

/// Few, short retries: a store that is down or refuses the credentials should say so
/// within seconds, not after the library's default three minutes.
fn retry_config() -> RetryConfig {
    RetryConfig {
        backoff: BackoffConfig {
            init_backoff: Duration::from_millis(100),
            max_backoff: Duration::from_secs(2),
            base: 2.0,
        },
        max_retries: retries(),
        retry_timeout: Duration::from_secs(30),
    }
}

/// The settings of the AWS profile in the shared credentials and config files.
fn profile_settings() -> Vec<(AmazonS3ConfigKey, String)> {
    let home = std::env::var_os("HOME").map(PathBuf::from);
    let file = |var: &str, name: &str| {
        std::env::var_os(var)
            .map(PathBuf::from)
            .or_else(|| home.as_ref().map(|h| h.join(".aws").join(name)))
    };
    let profile = std::env::var("AWS_PROFILE").unwrap_or_else(|_| "default".into());
    let mut found = BTreeMap::new();
    let sections = [
        (
            file("AWS_SHARED_CREDENTIALS_FILE", "credentials"),
            profile.clone(),
        ),
        (
            file("AWS_CONFIG_FILE", "config"),
            if profile == "default" {
                profile.clone()
            } else {
                format!("profile {profile}")
            },
        ),
    ];
    for (path, section) in sections {
        let Some(text) = path.and_then(|p| std::fs::read_to_string(p).ok()) else {
            continue;
        };
        for (k, v) in ini_section(&text, &section) {
            found.entry(k).or_insert(v);
        }
    }
    let key = |k: &str| match k {
        "aws_access_key_id" => Some(AmazonS3ConfigKey::AccessKeyId),
        "aws_secret_access_key" => Some(AmazonS3ConfigKey::SecretAccessKey),
        "aws_session_token" => Some(AmazonS3ConfigKey::Token),
        "region" => Some(AmazonS3ConfigKey::Region),
        "endpoint_url" => Some(AmazonS3ConfigKey::Endpoint),
        _ => None,
    };
    found
        .into_iter()
        .filter_map(|(k, v)| key(&k).map(|k| (k, v)))
        .collect()
}

/// `key = value` lines of one `[section]` of an INI file.
fn ini_section(text: &str, section: &str) -> Vec<(String, String)> {
    let mut inside = false;
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            inside = name.trim() == section;
        } else if inside {
            if let Some((k, v)) = line.split_once('=') {
                out.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_uri_forms() {
        assert_eq!(
            StoreUri::parse("s3://b/p/q/").unwrap(),
            StoreUri::S3 {
                bucket: "b".into(),
                prefix: "p/q".into()
            }
        );
        assert_eq!(
            StoreUri::parse("file:///srv/a").unwrap(),
            StoreUri::Local("/srv/a".into())
        );
        assert_eq!(
            StoreUri::parse("rel/dir").unwrap(),
            StoreUri::Local("rel/dir".into())
        );
        assert!(StoreUri::parse("s3:///x").is_err());
        assert!(StoreUri::parse("gs://b").is_err());
    }

    #[test]
    fn reads_one_ini_section() {
        let text =
            "[other]\naws_access_key_id = A\n[default]\naws_access_key_id = B\nregion=eu-west-1\n";
        assert_eq!(
            ini_section(text, "default"),
            vec![
                ("aws_access_key_id".to_string(), "B".to_string()),
                ("region".to_string(), "eu-west-1".to_string())
            ]
        );
    }
}
