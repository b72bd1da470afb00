//! Alerts: each verdict change's JSON POSTed to a URL on a thread of its own, so a slow or
//! absent receiver never holds up the pipeline. The pipeline only ever `try_send`s into a
//! bounded queue; a change that finds it full is counted and reported, never waited for.
//! Each alert is tried [`TRIES`] times with doubling pauses; one that still fails is
//! reported on stderr and given up. Plain `http://` over std's TcpStream (HTTP/1.1, one
//! request per connection): the receiver is on the site network.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// Tries per alert.
pub const TRIES: u32 = 4;
/// Pause after the first failed try (then 2×, 4×).
pub const FIRST_PAUSE: Duration = Duration::from_millis(200);
/// Connect, write and read timeout of one try.
const TIMEOUT: Duration = Duration::from_secs(2);

/// Where alerts go: `http://HOST:PORT/PATH`.
#[derive(Debug, Clone, PartialEq)]
pub struct AlertUrl {
    pub host: String,
    pub port: u16,
    pub path: String,
}

impl std::str::FromStr for AlertUrl {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let rest = s.strip_prefix("http://").ok_or_else(|| {
            format!("alert URL {s:?}: only http:// is supported (a receiver on the site network)")
        })?;
        let (authority, path) = rest.split_once('/').unwrap_or((rest, ""));
        let (host, port) = match authority.rsplit_once(':') {
            Some((h, p)) => (
                h,
                p.parse()
                    .map_err(|_| format!("alert URL {s:?}: port {p:?} is not a number"))?,
            ),
            None => (authority, 80),
        };
        if host.is_empty() {
            return Err(format!("alert URL {s:?} names no host"));
        }
        Ok(AlertUrl {
            host: host.to_string(),
            port,
            path: format!("/{path}"),
        })
    }
}

/// What became of the alerts.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct AlertCounts {
    pub delivered: u64,
    /// Given up after [`TRIES`] tries.
    pub failed: u64,
    /// Never queued: the queue was full.
    pub dropped: u64,
}

#[derive(Default)]
struct Counts {
    delivered: AtomicU64,
    failed: AtomicU64,
    dropped: AtomicU64,
}

/// The alert thread and its bounded queue.
pub struct Alerter {
    tx: Option<SyncSender<String>>,
    counts: Arc<Counts>,
    thread: Option<JoinHandle<()>>,
}

impl Alerter {
    /// Starts the thread; `capacity` alerts may wait.
    pub fn start(url: AlertUrl, capacity: usize) -> Alerter {
        let (tx, rx) = mpsc::sync_channel::<String>(capacity.max(1));
        let counts = Arc::new(Counts::default());
        let c = counts.clone();
        let thread = std::thread::spawn(move || {
            for body in rx {
                match deliver(&url, &body) {
                    Ok(()) => c.delivered.fetch_add(1, Ordering::Relaxed),
                    Err(why) => {
                        eprintln!("monitor: alert not delivered after {TRIES} tries: {why}");
                        c.failed.fetch_add(1, Ordering::Relaxed)
                    }
                };
            }
        });
        Alerter {
            tx: Some(tx),
            counts,
            thread: Some(thread),
        }
    }

    /// Queues one alert; never blocks.
    pub fn send(&self, body: String) {
        let Some(tx) = &self.tx else { return };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tx.try_send(body) {
            let n = self.counts.dropped.fetch_add(1, Ordering::Relaxed) + 1;
            eprintln!("monitor: alert queue full, alert dropped ({n} so far)");
        }
    }

    /// Waits for the queued alerts to be delivered or given up; what became of them.
    pub fn finish(mut self) -> AlertCounts {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        AlertCounts {
            delivered: self.counts.delivered.load(Ordering::Relaxed),
            failed: self.counts.failed.load(Ordering::Relaxed),
            dropped: self.counts.dropped.load(Ordering::Relaxed),
        }
    }
}

/// POSTs `body` until a 2xx answer or [`TRIES`] tries.
fn deliver(url: &AlertUrl, body: &str) -> Result<(), String> {
    let mut pause = FIRST_PAUSE;
    let mut last = String::new();
    for attempt in 1..=TRIES {
        match post(url, body) {
            Ok(status) if (200..300).contains(&status) => return Ok(()),
            Ok(status) => {
                last = format!(
                    "http://{}:{}{} answered {status}",
                    url.host, url.port, url.path
                )
            }
            Err(e) => last = format!("http://{}:{}{}: {e}", url.host, url.port, url.path),
        }
        if attempt < TRIES {
            std::thread::sleep(pause);
            pause *= 2;
        }
    }
    Err(last)
}

/// One POST of a JSON body; the status code.
pub fn post(url: &AlertUrl, body: &str) -> Result<u16, String> {
    let addr = (url.host.as_str(), url.port)
        .to_socket_addrs()
        .map_err(|e| e.to_string())?
        .next()
        .ok_or("the host has no address")?;
    let mut s = TcpStream::connect_timeout(&addr, TIMEOUT).map_err(|e| e.to_string())?;
    s.set_read_timeout(Some(TIMEOUT))
        .map_err(|e| e.to_string())?;
    s.set_write_timeout(Some(TIMEOUT))
        .map_err(|e| e.to_string())?;
    let head = format!(
        "POST {} HTTP/1.1\r\nHost: {}:{}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        url.path,
        url.host,
        url.port,
        body.len()
    );
    s.write_all(head.as_bytes()).map_err(|e| e.to_string())?;
    s.write_all(body.as_bytes()).map_err(|e| e.to_string())?;
    let mut answer = Vec::new();
    let mut buf = [0u8; 512];
    // The status line is all we need.
    while !answer.windows(2).any(|w| w == b"\r\n") && answer.len() < 4096 {
        let n = s.read(&mut buf).map_err(|e| e.to_string())?;
        if n == 0 {
            break;
        }
        answer.extend_from_slice(&buf[..n]);
    }
    let line = String::from_utf8_lossy(&answer);
    line.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| {
            format!(
                "not an HTTP answer: {:?}",
                line.lines().next().unwrap_or("")
            )
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    /// A server that answers 503 to the first `fail` requests and 200 after; the bodies.
    fn flaky(fail: usize, total: usize) -> (u16, std::thread::JoinHandle<Vec<String>>) {
        let l = TcpListener::bind("127.0.0.1:0").expect("bind");
        let port = l.local_addr().expect("addr").port();
        let t = std::thread::spawn(move || {
            let mut bodies = Vec::new();
            for (i, conn) in l.incoming().take(total).enumerate() {
                let mut c = conn.expect("conn");
                let mut req = Vec::new();
                let mut buf = [0u8; 1024];
                loop {
                    let n = c.read(&mut buf).expect("read");
                    req.extend_from_slice(&buf[..n]);
                    let text = String::from_utf8_lossy(&req).to_string();
                    if let Some((head, body)) = text.split_once("\r\n\r\n") {
                        let len: usize = head
                            .lines()
                            .find_map(|l| l.strip_prefix("Content-Length: "))
                            .and_then(|v| v.parse().ok())
                            .expect("length");
                        if body.len() >= len {
                            bodies.push(body.to_string());
                            break;
                        }
                    }
                    if n == 0 {
                        break;
                    }
                }
                let status = if i < fail { "503 Busy" } else { "200 OK" };
                let _ = c.write_all(
                    format!("HTTP/1.1 {status}\r\nContent-Length: 0\r\n\r\n").as_bytes(),
                );
            }
            bodies
        });
        (port, t)
    }

    #[test]
    fn an_alert_is_retried_until_the_receiver_accepts_it() {
        let (port, server) = flaky(2, 3);
        let url: AlertUrl = format!("http://127.0.0.1:{port}/alerts")
            .parse()
            .expect("url");
        let a = Alerter::start(url, 4);
        a.send("{\"level\":\"HAZARDOUS\"}".into());
        let counts = a.finish();
        assert_eq!(
            counts,
            AlertCounts {
                delivered: 1,
                failed: 0,
                dropped: 0
            }
        );
        let bodies = server.join().expect("server");
        assert_eq!(
            bodies,
            vec!["{\"level\":\"HAZARDOUS\"}"; 3],
            "three tries, same body"
        );
    }

    #[test]
    fn an_unreachable_receiver_is_given_up_without_blocking_the_sender() {
        // A port nobody listens on: bind, note it, close it.
        let port = TcpListener::bind("127.0.0.1:0")
            .expect("bind")
            .local_addr()
            .expect("a")
            .port();
        let url: AlertUrl = format!("http://127.0.0.1:{port}/").parse().expect("url");
        let a = Alerter::start(url, 1);
        let started = std::time::Instant::now();
        for i in 0..5 {
            a.send(format!("{i}"));
        }
        assert!(
            started.elapsed() < Duration::from_millis(100),
            "send never waits"
        );
        let c = a.finish();
        assert_eq!(c.delivered, 0);
        assert_eq!(c.failed + c.dropped, 5);
        assert!(c.dropped >= 3, "a queue of one drops the rest: {c:?}");
    }

    #[test]
    fn urls_are_checked() {
        let u: AlertUrl = "http://10.0.0.2:9000/hook".parse().expect("url");
        assert_eq!(
            (u.host.as_str(), u.port, u.path.as_str()),
            ("10.0.0.2", 9000, "/hook")
        );
        assert!("https://x/"
            .parse::<AlertUrl>()
            .unwrap_err()
            .contains("only http://"));
        assert_eq!("http://h".parse::<AlertUrl>().expect("url").path, "/");
    }
}
