//! An RTSP camera over TCP (retina): connect, read access units, reconnect with backoff.

use crate::clock::{now_ns, Clock};
use crate::source::{Input, StreamDesc, ToWriter};
use futures::StreamExt;
use retina::client::{
    Credentials, Demuxed, PlayOptions, Session, SessionOptions, SetupOptions, TcpTransportOptions,
    Transport,
};
use retina::codec::{CodecItem, FrameFormat, ParametersRef};
use std::pin::Pin;
use std::time::Duration;
use tokio::sync::watch;

/// How long a connection may take to deliver its first keyframe.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// A stream silent this long is taken as dropped and reconnected.
const STALL: Duration = Duration::from_secs(3);
/// Reconnection delays double from the first to the last.
const BACKOFF_FIRST: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(8);

/// A playing connection, positioned after its first keyframe.
pub struct Connection {
    stream: Pin<Box<Demuxed>>,
    clock: Clock,
    pub desc: StreamDesc,
    /// The first keyframe: (log_time, data).
    first: Option<(u64, Vec<u8>)>,
}

impl Connection {
    pub fn first_time(&self) -> u64 {
        self.first.as_ref().map(|f| f.0).unwrap_or_else(now_ns)
    }
}

/// The URL without credentials, and the credentials for RTSP authentication.
fn split_credentials(url: &url::Url) -> (url::Url, Option<Credentials>) {
    let mut bare = url.clone();
    let creds = (!url.username().is_empty()).then(|| Credentials {
        username: percent_decoded(url.username()),
        password: percent_decoded(url.password().unwrap_or("")),
    });
    let _ = bare.set_username("");
    let _ = bare.set_password(None);
    (bare, creds)
}

fn percent_decoded(s: &str) -> String {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = bytes
            .get(i + 1..i + 3)
            .and_then(|h| std::str::from_utf8(h).ok());
        match (bytes[i], hex.and_then(|h| u8::from_str_radix(h, 16).ok())) {
            (b'%', Some(b)) => {
                out.push(b);
                i += 3;
            }
            (c, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// What a failed connection means, in words that say what to fix.
fn explain(url: &url::Url, stage: &str, e: &retina::Error) -> String {
    let msg = e.to_string();
    let host = format!(
        "{}:{}",
        url.host_str().unwrap_or("?"),
        url.port().unwrap_or(554)
    );
    let hint = if msg.contains("401") || msg.to_ascii_lowercase().contains("unauthorized") {
        "wrong or missing credentials: give rtsp://USER:PASSWORD@HOST/PATH".to_string()
    } else if msg.contains("refused") || msg.contains("timed out") || msg.contains("unreachable") {
        format!("unreachable: nothing answers RTSP at {host}")
    } else if msg.contains("404") {
        format!("the server at {host} has no stream at {}", url.path())
    } else {
        format!("{stage} failed")
    };
    format!("{hint} ({stage}: {msg})")
}

/// Connects, plays over TCP and reads up to the first keyframe. Errors say what to fix.
pub async fn open(url: &url::Url) -> Result<Connection, String> {
    match tokio::time::timeout(CONNECT_TIMEOUT, open_inner(url)).await {
        Ok(r) => r,
        Err(_) => Err(format!(
            "no keyframe within {} s of connecting to {}",
            CONNECT_TIMEOUT.as_secs(),
            split_credentials(url).0
        )),
    }
}

async fn open_inner(url: &url::Url) -> Result<Connection, String> {
    let (bare, creds) = split_credentials(url);
    let opts = SessionOptions::default()
        .creds(creds)
        .user_agent(format!("sitecap record {}", env!("CARGO_PKG_VERSION")));
    let mut session = Session::describe(bare.clone(), opts)
        .await
        .map_err(|e| explain(&bare, "DESCRIBE", &e))?;
    let (index, encoding) = session
        .streams()
        .iter()
        .enumerate()
        .find(|(_, s)| s.media() == "video")
        .map(|(i, s)| (i, s.encoding_name().to_ascii_lowercase()))
        .ok_or_else(|| format!("{bare} offers no video stream"))?;
    let format = match encoding.as_str() {
        "h264" => "h264",
        "h265" => "h265",
        other => {
            return Err(format!(
                "unsupported codec: {bare} sends {other} video; sitecap record keeps H.264 or H.265 only (set the camera's stream to H.264)"
            ))
        }
    };
    let setup = SetupOptions::default()
        .transport(Transport::Tcp(TcpTransportOptions::default()))
        .frame_format(FrameFormat::SIMPLE);
    session
        .setup(index, setup)
        .await
        .map_err(|e| explain(&bare, "SETUP", &e))?;
    let playing = session
        .play(PlayOptions::default())
        .await
        .map_err(|e| explain(&bare, "PLAY", &e))?;
    let demuxed = playing
        .demuxed()
        .map_err(|e| explain(&bare, "demuxing", &e))?;
    first_keyframe(Box::pin(demuxed), index, format).await
}

/// Reads up to the first keyframe (a decoder cannot start before it), which anchors the clock.
async fn first_keyframe(
    mut stream: Pin<Box<Demuxed>>,
    index: usize,
    format: &'static str,
) -> Result<Connection, String> {
    loop {
        let item = stream
            .next()
            .await
            .ok_or("the stream ended before its first keyframe")?
            .map_err(|e| format!("reading the stream: {e}"))?;
        let CodecItem::VideoFrame(frame) = item else {
            continue;
        };
        if !frame.is_random_access_point() {
            continue;
        }
        let ts = frame.timestamp();
        let clock = Clock::first_packet(ts.clock_rate().get(), ts.timestamp(), now_ns());
        let (width, height, codec) = match stream.streams()[index].parameters() {
            Some(ParametersRef::Video(v)) => {
                let (w, h) = v.pixel_dimensions();
                (w, h, v.rfc6381_codec().to_string())
            }
            _ => return Err("the stream's first keyframe came without its parameters".into()),
        };
        let first = (clock.wall_ns(ts.timestamp()), frame.into_data());
        let desc = StreamDesc {
            format,
            width,
            height,
            codec,
            clock: clock.describe(),
        };
        return Ok(Connection {
            stream,
            clock,
            desc,
            first: Some(first),
        });
    }
}

/// Runs a camera until `stop`: pumps units to the writer, and on a drop or a stall records
/// the gap and reconnects with backoff.
pub async fn run(
    cam: usize,
    name: String,
    url: url::Url,
    mut conn: Connection,
    tx: ToWriter,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        let (last, reason) = tokio::select! {
            r = pump(cam, &mut conn, &tx) => r,
            _ = stop.wait_for(|s| *s) => return,
        };
        let Some((last, reason)) = last.map(|l| (l, reason)) else {
            return; // the writer is gone
        };
        tracing::warn!("camera {name}: {reason}; reconnecting");
        if !tx.send(Input::Lost {
            cam,
            at: last,
            reason: reason.clone(),
        }) {
            return;
        }
        let (next, attempts) = tokio::select! {
            r = reconnect(&url) => r,
            _ = stop.wait_for(|s| *s) => return,
        };
        conn = next;
        let gap = Input::Gap {
            cam,
            start: last,
            end: conn.first_time(),
            reason: format!("{reason}; reconnected after {attempts} attempt(s)"),
            attempts,
        };
        if !tx.send(gap) {
            return;
        }
    }
}

/// Tries again and again, the delay doubling up to [`BACKOFF_MAX`].
async fn reconnect(url: &url::Url) -> (Connection, u32) {
    let mut delay = BACKOFF_FIRST;
    let mut attempts = 0;
    loop {
        tokio::time::sleep(delay).await;
        attempts += 1;
        match open(url).await {
            Ok(c) => return (c, attempts),
            Err(e) => tracing::debug!("reconnect attempt {attempts}: {e}"),
        }
        delay = (delay * 2).min(BACKOFF_MAX);
    }
}

/// Sends the connection's units until it breaks. Returns the last unit's time and why it
/// ended, or `None` for the time when the writer is gone.
async fn pump(cam: usize, conn: &mut Connection, tx: &ToWriter) -> (Option<u64>, String) {
    let mut last = conn.first_time();
    if !tx.send(Input::Connected {
        cam,
        desc: conn.desc.clone(),
    }) {
        return (None, String::new());
    }
    if let Some((log_time, data)) = conn.first.take() {
        if !tx.send(Input::Unit {
            cam,
            log_time,
            keyframe: true,
            data,
        }) {
            return (None, String::new());
        }
    }
    loop {
        let item = match tokio::time::timeout(STALL, conn.stream.next()).await {
            Err(_) => {
                return (
                    Some(last),
                    format!("sent nothing for {} s", STALL.as_secs()),
                )
            }
            Ok(None) => return (Some(last), "the server ended the stream".into()),
            Ok(Some(Err(e))) => return (Some(last), format!("the stream broke: {e}")),
            Ok(Some(Ok(item))) => item,
        };
        let input = match item {
            CodecItem::VideoFrame(frame) => {
                let ticks = frame.timestamp().timestamp();
                last = conn.clock.wall_ns(ticks);
                Input::Unit {
                    cam,
                    log_time: last,
                    keyframe: frame.is_random_access_point(),
                    data: frame.into_data(),
                }
            }
            CodecItem::Rtcp(rtcp) => match sender_report(&rtcp) {
                Some((ntp, ticks)) if conn.clock.sender_report(ntp, ticks) => Input::Clock {
                    cam,
                    clock: conn.clock.describe(),
                },
                _ => continue,
            },
            _ => continue,
        };
        if !tx.send(input) {
            return (None, String::new());
        }
    }
}

/// The (NTP time, extended RTP time) pair of a compound packet's sender report.
fn sender_report(rtcp: &retina::rtcp::ReceivedCompoundPacket) -> Option<(u64, i64)> {
    let ticks = rtcp.rtp_timestamp()?.timestamp();
    rtcp.pkts()
        .find_map(|p| p.as_sender_report().ok().flatten())
        .map(|sr| (sr.ntp_timestamp().0, ticks))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn credentials_leave_the_url() {
        let u = url::Url::parse("rtsp://ad%40min:p%3Ass@127.0.0.1:8554/cam").unwrap();
        let (bare, creds) = split_credentials(&u);
        assert_eq!(bare.as_str(), "rtsp://127.0.0.1:8554/cam");
        let c = creds.expect("credentials");
        assert_eq!(
            (c.username.as_str(), c.password.as_str()),
            ("ad@min", "p:ss")
        );
        let (_, none) = split_credentials(&url::Url::parse("rtsp://h/x").unwrap());
        assert!(none.is_none());
    }
}
