//! Multipart uploads to S3 whose parts carry CRC32 checksums, sent through object_store's
//! own HTTP client and signed by its SigV4 signer.
//!
//! Why not object_store's `put_multipart`: it declares SHA-256 or CRC64NVME per part, and
//! nothing else. SHA-256 costs the client a hash pass per part on top of the whole file's
//! (which the push needs for the id), and the server another at complete; a CRC64NVME
//! upload is checksummed as a full object, so the server copies it once more. CRC32 is what
//! the AWS SDKs declare: measured against moto, its complete takes 1.46–1.50 s where
//! SHA-256's takes 1.65–1.73 s for the same 67 parts of 8 MiB (docs/decisions.md, "Push
//! throughput against boto3"). The id check is unchanged: the push hashes the whole file
//! with SHA-256 and completes the upload only when that hash is the key's.
//!
//! Only the three multipart calls (create, part, complete) and abort live here; everything
//! else stays with object_store. Stores configured for what these requests do not send
//! (server-side encryption, requester pays, S3 Express, unsigned requests) keep
//! object_store's upload.

use base64::Engine;
use bytes::Bytes;
use object_store::aws::{AmazonS3Builder, AmazonS3ConfigKey, AwsAuthorizer, AwsCredentialProvider};
use object_store::client::{
    HttpClient, HttpConnector, HttpRequest, HttpRequestBody, ReqwestConnector,
};
use object_store::ClientOptions;
use std::time::Duration;

/// Where and how parts are sent: the bucket's URL, the region and credentials the
/// signature needs, and the retry budget of one request.
pub(crate) struct PartTarget {
    /// Made at the first upload: most commands that open a store never send a part.
    http: std::sync::OnceLock<HttpClient>,
    options: ClientOptions,
    bucket_url: String,
    region: String,
    credentials: AwsCredentialProvider,
    sign_payload: bool,
    retries: usize,
}

/// One uploaded part, as the complete request lists it.
pub(crate) struct Part {
    pub number: usize,
    etag: String,
    crc32: String,
}

/// A multipart upload in progress under one key.
#[derive(Clone)]
pub(crate) struct Upload {
    object_url: String,
    upload_id: String,
}

impl Upload {
    /// The upload's URL with `query` before its `uploadId` (empty for none).
    fn url(&self, query: &str) -> String {
        format!(
            "{}?{query}uploadId={}",
            self.object_url,
            encode(&self.upload_id)
        )
    }
}

/// A request the store refused or could not be reached for: the text names the S3 error
/// code when there was one, so the caller can say what to fix.
#[derive(Debug)]
pub(crate) struct PartError(pub String);

impl PartTarget {
    /// The target for `builder`'s bucket, or None when its configuration asks for what
    /// these requests do not do (the upload then stays with object_store).
    pub(crate) fn from_config(
        builder: &AmazonS3Builder,
        credentials: AwsCredentialProvider,
        retries: usize,
    ) -> Option<PartTarget> {
        let on = |key: AmazonS3ConfigKey| {
            builder
                .get_config_value(&key)
                .is_some_and(|v| v.eq_ignore_ascii_case("true"))
        };
        // Server-side encryption as the builder has it (from the environment or set),
        // named by its config strings: object_store does not export their key type.
        let encrypted = ["aws_server_side_encryption", "aws_sse_customer_key_base64"]
            .iter()
            .filter_map(|name| name.parse::<AmazonS3ConfigKey>().ok())
            .any(|key| builder.get_config_value(&key).is_some());
        let unsupported = on(AmazonS3ConfigKey::SkipSignature)
            || on(AmazonS3ConfigKey::RequestPayer)
            || on(AmazonS3ConfigKey::S3Express)
            || encrypted;
        if unsupported {
            return None;
        }
        let bucket = builder.get_config_value(&AmazonS3ConfigKey::Bucket)?;
        let region = builder
            .get_config_value(&AmazonS3ConfigKey::Region)
            .unwrap_or_else(|| "us-east-1".into());
        let endpoint = builder
            .get_config_value(&AmazonS3ConfigKey::S3Endpoint)
            .or_else(|| builder.get_config_value(&AmazonS3ConfigKey::Endpoint));
        // The same rule object_store uses, so both clients address the same objects.
        let bucket_url = match (endpoint, on(AmazonS3ConfigKey::VirtualHostedStyleRequest)) {
            (Some(e), true) => e.trim_end_matches('/').to_string(),
            (Some(e), false) => format!("{}/{bucket}", e.trim_end_matches('/')),
            (None, true) => format!("https://{bucket}.s3.{region}.amazonaws.com"),
            (None, false) => format!("https://s3.{region}.amazonaws.com/{bucket}"),
        };
        let options = ClientOptions::new()
            .with_allow_http(bucket_url.starts_with("http://"))
            .with_timeout(Duration::from_secs(120));
        Some(PartTarget {
            http: std::sync::OnceLock::new(),
            options,
            bucket_url,
            region,
            credentials,
            sign_payload: !on(AmazonS3ConfigKey::UnsignedPayload),
            retries,
        })
    }

    /// Starts an upload under `key` (the full object path) that declares CRC32.
    pub(crate) async fn create(&self, key: &str) -> Result<Upload, PartError> {
        let object_url = format!("{}/{}", self.bucket_url, encode_path(key));
        let url = format!("{object_url}?uploads=");
        let headers = [("x-amz-checksum-algorithm", "CRC32".to_string())];
        let body = self.send("POST", &url, &headers, Bytes::new()).await?;
        let upload_id = xml_text(&body, "UploadId").ok_or_else(|| {
            PartError(format!(
                "the store's reply to CreateMultipartUpload has no UploadId: {}",
                text(&body)
            ))
        })?;
        Ok(Upload {
            object_url,
            upload_id,
        })
    }

    /// Sends part `number` (from 1) of `upload`.
    pub(crate) async fn put_part(
        &self,
        upload: &Upload,
        number: usize,
        data: Bytes,
    ) -> Result<Part, PartError> {
        let crc32 =
            base64::engine::general_purpose::STANDARD.encode(crc32fast::hash(&data).to_be_bytes());
        let url = upload.url(&format!("partNumber={number}&"));
        let headers = [("x-amz-checksum-crc32", crc32.clone())];
        let (etag, _) = self.request("PUT", &url, &headers, data).await?;
        let etag =
            etag.ok_or_else(|| PartError(format!("the store returned no ETag for part {number}")))?;
        Ok(Part {
            number,
            etag,
            crc32,
        })
    }

    /// Completes `upload` from `parts` (in part order): the object becomes visible.
    pub(crate) async fn complete(&self, upload: &Upload, parts: &[Part]) -> Result<(), PartError> {
        let mut xml = String::from(
            r#"<CompleteMultipartUpload xmlns="http://s3.amazonaws.com/doc/2006-03-01/">"#,
        );
        for p in parts {
            xml.push_str(&format!(
                "<Part><PartNumber>{}</PartNumber><ETag>{}</ETag><ChecksumCRC32>{}</ChecksumCRC32></Part>",
                p.number,
                escape(&p.etag),
                p.crc32
            ));
        }
        xml.push_str("</CompleteMultipartUpload>");
        let body = self
            .send("POST", &upload.url(""), &[], Bytes::from(xml))
            .await?;
        // S3 may answer 200 and still report an error in the body.
        if body.windows(7).any(|w| w == b"<Error>") {
            return Err(PartError(error_text(200, &body)));
        }
        Ok(())
    }

    /// Abandons `upload` (best effort: an unfinished upload is never visible anyway).
    pub(crate) async fn abort(&self, upload: &Upload) {
        let _ = self
            .send("DELETE", &upload.url(""), &[], Bytes::new())
            .await;
    }

    async fn send(
        &self,
        method: &str,
        url: &str,
        headers: &[(&str, String)],
        body: Bytes,
    ) -> Result<Bytes, PartError> {
        self.request(method, url, headers, body)
            .await
            .map(|(_, b)| b)
    }

    /// One signed request, retried on transport errors, throttling and server errors;
    /// returns the ETag header and the body of the first success.
    async fn request(
        &self,
        method: &str,
        url: &str,
        headers: &[(&str, String)],
        body: Bytes,
    ) -> Result<(Option<String>, Bytes), PartError> {
        let mut attempt = 0;
        loop {
            let outcome = self.attempt(method, url, headers, body.clone()).await;
            let retry = match &outcome {
                Ok(_) => false,
                Err((status, _)) => status.is_none_or(|s| s == 429 || s >= 500),
            };
            if !retry || attempt >= self.retries {
                return outcome.map_err(|(_, e)| e);
            }
            tokio::time::sleep(Duration::from_millis(100 << attempt.min(4))).await;
            attempt += 1;
        }
    }

    async fn attempt(
        &self,
        method: &str,
        url: &str,
        headers: &[(&str, String)],
        body: Bytes,
    ) -> Result<(Option<String>, Bytes), (Option<u16>, PartError)> {
        let request = self
            .signed(method, url, headers, body)
            .await
            .map_err(|e| (Some(0), e))?;
        let response = self
            .client()
            .map_err(|e| (Some(0), e))?
            .execute(request)
            .await
            .map_err(|e| (None, PartError(format!("{method} {url}: {e}"))))?;
        let status = response.status().as_u16();
        let etag = response
            .headers()
            .get("etag")
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned);
        let body = response
            .into_body()
            .bytes()
            .await
            .map_err(|e| (None, PartError(format!("{method} {url}: {e}"))))?;
        if status >= 300 {
            return Err((Some(status), PartError(error_text(status, &body))));
        }
        Ok((etag, body))
    }

    fn client(&self) -> Result<&HttpClient, PartError> {
        if let Some(client) = self.http.get() {
            return Ok(client);
        }
        let client = ReqwestConnector::default()
            .connect(&self.options)
            .map_err(|e| PartError(format!("cannot make the S3 client: {e}")))?;
        Ok(self.http.get_or_init(|| client))
    }

    async fn signed(
        &self,
        method: &str,
        url: &str,
        headers: &[(&str, String)],
        body: Bytes,
    ) -> Result<HttpRequest, PartError> {
        let credential = self
            .credentials
            .get_credential()
            .await
            .map_err(|e| PartError(format!("no credentials: {e}")))?;
        let mut builder = http::Request::builder().method(method).uri(url);
        for (name, value) in headers {
            builder = builder.header(*name, value);
        }
        let mut request = builder
            .header("content-length", body.len())
            .body(HttpRequestBody::from(body))
            .map_err(|e| PartError(format!("{method} {url}: {e}")))?;
        AwsAuthorizer::new(&credential, "s3", &self.region)
            .with_sign_payload(self.sign_payload)
            .try_authorize(&mut request, None)
            .map_err(|e| PartError(format!("cannot sign {method} {url}: {e}")))?;
        Ok(request)
    }
}

/// `S3 error <status> <Code>: <Message>` of an error reply (its body when it is not XML).
fn error_text(status: u16, body: &[u8]) -> String {
    match (xml_text(body, "Code"), xml_text(body, "Message")) {
        (Some(code), Some(message)) => format!("S3 error {status} {code}: {message}"),
        (Some(code), None) => format!("S3 error {status} {code}"),
        _ => format!("S3 error {status}: {}", text(body)),
    }
}

fn text(body: &[u8]) -> String {
    String::from_utf8_lossy(&body[..body.len().min(500)]).into_owned()
}

/// The text of the first `<tag>` element of an XML reply, unescaped.
fn xml_text(body: &[u8], tag: &str) -> Option<String> {
    let s = std::str::from_utf8(body).ok()?;
    let open = format!("<{tag}>");
    let start = s.find(&open)? + open.len();
    let end = start + s[start..].find(&format!("</{tag}>"))?;
    Some(
        s[start..end]
            .replace("&quot;", "\"")
            .replace("&apos;", "'")
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&amp;", "&"),
    )
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Percent-encodes all but SigV4's unreserved characters.
fn encode(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// Each segment of an object path encoded, the slashes kept.
fn encode_path(key: &str) -> String {
    key.split('/').map(encode).collect::<Vec<_>>().join("/")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xml_replies_are_read_and_errors_name_their_code() {
        let reply = b"<InitiateMultipartUploadResult><Bucket>b</Bucket><UploadId>a&amp;b+c</UploadId></InitiateMultipartUploadResult>";
        assert_eq!(xml_text(reply, "UploadId").as_deref(), Some("a&b+c"));
        let err = b"<Error><Code>NoSuchBucket</Code><Message>The specified bucket does not exist</Message></Error>";
        assert_eq!(
            error_text(404, err),
            "S3 error 404 NoSuchBucket: The specified bucket does not exist"
        );
        assert_eq!(error_text(502, b"bad gateway"), "S3 error 502: bad gateway");
    }

    #[test]
    fn keys_and_ids_are_encoded_for_the_signature() {
        assert_eq!(encode("a+b/c=="), "a%2Bb%2Fc%3D%3D");
        assert_eq!(
            encode_path("site a/sessions/x.mcap"),
            "site%20a/sessions/x.mcap"
        );
    }
}
