//! Newline-framed request/reply over a blocking byte port, bridged to async.
//!
//! `serialport` is blocking, and a tokio worker must never block, so the port lives on one
//! dedicated thread that owns it for its whole life; requests reach that thread over a channel
//! and replies come back on a oneshot. One thread rather than `spawn_blocking` per request:
//! the port's state (bytes read past a reply, a pending resync) belongs to one owner, and
//! requests are serialised by construction.
//!
//! Any `Read + Write` port works (a `TTYPort` of a pseudo-terminal pair in tests), on one
//! condition: its `read` must return within a short time when no byte arrives, with
//! `TimedOut` or `WouldBlock` (serialport ports do, after their configured timeout). Deadlines
//! are checked between reads, so they are kept to within that read timeout; 10 ms is a good
//! value. Should a port block anyway, the async side still gives up at the deadline plus
//! [`GUARD`], and a request that waited in the queue past its deadline is dropped unsent, so a
//! late `FIRE` is never sent.
//!
//! Framing and resynchronisation: a reply is the bytes up to a `\n` (a `\r` before it is
//! dropped, empty lines are skipped). A reply that is not UTF-8, longer than [`MAX_LINE`], or
//! cut off by the deadline is an error that quotes the bytes, escaped; those bytes have then
//! been consumed up to their newline. After any error the link is marked for resync, and the
//! next request first discards whatever is waiting in the input (a late reply, the rest of a
//! burst of noise) until the port is quiet, so that the next reply read is the reply to the
//! next request.

use super::protocol::escape;
use std::io::{self, ErrorKind, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio::sync::oneshot;

/// The longest reply accepted, newline excluded. The protocol's longest is far shorter; a
/// longer run of bytes without a newline is noise, and is not buffered without bound.
pub const MAX_LINE: usize = 256;

/// How much longer than its deadline the async side waits for the port thread, for ports whose
/// reads do not time out.
pub const GUARD: Duration = Duration::from_millis(500);

/// The longest a resync spends discarding input before it sends anyway: a box that never stops
/// talking must not stall the link.
const DRAIN_MAX: Duration = Duration::from_millis(100);

/// A port the transport can own: any blocking byte stream that may move to its thread.
pub trait Port: Read + Write + Send {}
impl<T: Read + Write + Send + ?Sized> Port for T {}

/// Why an exchange produced no reply line.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LinkError {
    /// No complete reply by the deadline. `sent` tells whether the request may have reached the
    /// box (true also when that is unknown), which decides whether a `FIRE` may have fired.
    #[error("no reply within {after:?}{}", if *.sent { "" } else { " (the request was not sent)" })]
    Timeout { after: Duration, sent: bool },
    /// The port is closed or failed during the exchange; the link is gone until reconnected.
    #[error("port closed: {0}")]
    Disconnected(String),
    /// The link was already down: the request was not sent.
    #[error("port closed earlier; the request was not sent")]
    Closed,
    /// Bytes arrived that are not a reply line; `bytes` quotes them, escaped.
    #[error("{what}: \"{bytes}\"")]
    Garbage { what: &'static str, bytes: String },
}

/// One reply line and when it was asked for and received, host monotonic clock: `sent` just
/// before the request was written, `received` just after the read that completed the reply.
/// The box handled the request somewhere in between, which is what the clock mapping uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Exchange {
    pub line: String,
    pub sent: Instant,
    pub received: Instant,
}

struct Job {
    request: Vec<u8>,
    timeout: Duration,
    deadline: Instant,
    reply: oneshot::Sender<Result<Exchange, LinkError>>,
}

/// The owner of a port thread. Dropping it ends the thread once its current request is done.
#[derive(Debug)]
pub struct LineTransport {
    handle: LinkHandle,
    _worker: JoinHandle<()>,
}

/// A cheap, cloneable way to send requests to a [`LineTransport`]'s thread.
#[derive(Debug, Clone)]
pub struct LinkHandle {
    jobs: mpsc::Sender<Job>,
    resync: Arc<AtomicBool>,
}

impl LineTransport {
    /// Moves `port` to a new thread that serves requests until the transport is dropped or the
    /// port fails.
    pub fn spawn<P: Port + 'static>(port: P) -> io::Result<LineTransport> {
        let (jobs, rx) = mpsc::channel();
        // A port just opened may hold a reply nobody read (an earlier process asked and died,
        // or gave up waiting): the first request drains it, or every later exchange would be
        // one reply behind.
        let resync = Arc::new(AtomicBool::new(true));
        let flag = resync.clone();
        let worker = std::thread::Builder::new()
            .name("trigger-box-port".into())
            .spawn(move || serve(port, rx, flag))?;
        Ok(LineTransport {
            handle: LinkHandle { jobs, resync },
            _worker: worker,
        })
    }

    pub fn handle(&self) -> LinkHandle {
        self.handle.clone()
    }
}

impl LinkHandle {
    /// Sends `request` (a newline is appended) and waits for one reply line, for at most
    /// `timeout` from now.
    pub async fn request(&self, request: &str, timeout: Duration) -> Result<Exchange, LinkError> {
        let (tx, rx) = oneshot::channel();
        let mut bytes = Vec::with_capacity(request.len() + 1);
        bytes.extend_from_slice(request.as_bytes());
        bytes.push(b'\n');
        let job = Job {
            request: bytes,
            timeout,
            deadline: Instant::now() + timeout,
            reply: tx,
        };
        self.jobs.send(job).map_err(|_| LinkError::Closed)?;
        match tokio::time::timeout(timeout + GUARD, rx).await {
            Ok(Ok(result)) => result,
            Ok(Err(_)) => Err(LinkError::Disconnected(
                "the port thread has stopped".into(),
            )),
            Err(_) => {
                self.resync();
                Err(LinkError::Timeout {
                    after: timeout,
                    sent: true,
                })
            }
        }
    }

    /// Makes the next request discard pending input first: called by the protocol layer when a
    /// line was readable but not the expected reply, so whatever follows it is suspect too.
    pub fn resync(&self) {
        self.resync.store(true, Ordering::SeqCst);
    }
}

fn serve<P: Port>(mut port: P, jobs: mpsc::Receiver<Job>, resync: Arc<AtomicBool>) {
    let mut pending = Vec::new();
    while let Ok(job) = jobs.recv() {
        let result = exchange(&mut port, &mut pending, &resync, &job);
        let closed = matches!(result, Err(LinkError::Disconnected(_)));
        if result.is_err() {
            resync.store(true, Ordering::SeqCst);
        }
        if closed {
            // Close the queue and the port before answering: a request sent after this reply
            // is then refused as `Closed` (not sent) rather than accepted and dropped, and a
            // reconnect that reopens the device does not find it still held (serialport opens
            // ports exclusively).
            drop(jobs);
            drop(port);
            let _ = job.reply.send(result);
            tracing::debug!("trigger box port closed; port thread ends");
            return;
        }
        // The requester may have given up (guard timeout); then nobody wants the reply.
        let _ = job.reply.send(result);
    }
}

fn exchange<P: Port>(
    port: &mut P,
    pending: &mut Vec<u8>,
    resync: &AtomicBool,
    job: &Job,
) -> Result<Exchange, LinkError> {
    let not_sent = LinkError::Timeout {
        after: job.timeout,
        sent: false,
    };
    if Instant::now() >= job.deadline {
        return Err(not_sent);
    }
    if resync.swap(false, Ordering::SeqCst) || !pending.is_empty() {
        drain(port, pending)?;
        if Instant::now() >= job.deadline {
            return Err(not_sent);
        }
    }
    let sent = Instant::now();
    port.write_all(&job.request)
        .and_then(|()| port.flush())
        .map_err(|e| match e.kind() {
            // A write that cannot get out (flow control stuck) may have left in part.
            ErrorKind::TimedOut | ErrorKind::WouldBlock => LinkError::Timeout {
                after: job.timeout,
                sent: true,
            },
            _ => LinkError::Disconnected(e.to_string()),
        })?;
    let (line, received) = read_line(port, pending, job.deadline, job.timeout)?;
    Ok(Exchange {
        line,
        sent,
        received,
    })
}

/// Reads up to the next non-empty line, by `deadline`.
fn read_line<P: Port>(
    port: &mut P,
    pending: &mut Vec<u8>,
    deadline: Instant,
    timeout: Duration,
) -> Result<(String, Instant), LinkError> {
    let mut chunk = [0u8; 256];
    let mut received = Instant::now();
    loop {
        while let Some(i) = pending.iter().position(|&b| b == b'\n') {
            let mut line: Vec<u8> = pending.drain(..=i).collect();
            line.pop();
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            if line.is_empty() {
                continue;
            }
            return match String::from_utf8(line) {
                Ok(text) => Ok((text, received)),
                Err(e) => Err(LinkError::Garbage {
                    what: "reply is not UTF-8",
                    bytes: escape(e.as_bytes()),
                }),
            };
        }
        if pending.len() > MAX_LINE {
            let bytes = std::mem::take(pending);
            return Err(LinkError::Garbage {
                what: "no newline within the longest reply",
                bytes: escape(&bytes),
            });
        }
        if Instant::now() >= deadline {
            if pending.is_empty() {
                return Err(LinkError::Timeout {
                    after: timeout,
                    sent: true,
                });
            }
            let bytes = std::mem::take(pending);
            return Err(LinkError::Garbage {
                what: "partial reply, no newline by the deadline",
                bytes: escape(&bytes),
            });
        }
        match port.read(&mut chunk) {
            Ok(0) => return Err(LinkError::Disconnected("end of stream".into())),
            Ok(n) => {
                received = Instant::now();
                pending.extend_from_slice(&chunk[..n]);
            }
            Err(e) if quiet(&e) || e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(LinkError::Disconnected(e.to_string())),
        }
    }
}

/// Discards pending input until a read finds the port quiet.
fn drain<P: Port>(port: &mut P, pending: &mut Vec<u8>) -> Result<(), LinkError> {
    let mut discarded = std::mem::take(pending);
    let start = Instant::now();
    let mut chunk = [0u8; 256];
    while start.elapsed() < DRAIN_MAX {
        match port.read(&mut chunk) {
            Ok(0) => return Err(LinkError::Disconnected("end of stream".into())),
            Ok(n) => discarded.extend_from_slice(&chunk[..n]),
            Err(e) if quiet(&e) => break,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(LinkError::Disconnected(e.to_string())),
        }
    }
    if !discarded.is_empty() {
        tracing::warn!(bytes = %escape(&discarded), "trigger box: discarded stale input");
    }
    Ok(())
}

/// A read error that only means "nothing arrived within the port's read timeout".
fn quiet(e: &io::Error) -> bool {
    matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serialport::{SerialPort, TTYPort};

    const T: Duration = Duration::from_millis(150);

    fn pair() -> (LineTransport, TTYPort) {
        let (mut dev, mut host) = TTYPort::pair().unwrap();
        host.set_timeout(Duration::from_millis(5)).unwrap();
        dev.set_timeout(Duration::from_millis(5)).unwrap();
        (LineTransport::spawn(host).unwrap(), dev)
    }

    /// Reads one request line on the device side, bounded.
    fn read_request(dev: &mut TTYPort) -> Vec<u8> {
        let start = Instant::now();
        let mut got = Vec::new();
        let mut b = [0u8; 64];
        while !got.ends_with(b"\n") {
            assert!(start.elapsed() < Duration::from_secs(2), "no request");
            if let Ok(n) = dev.read(&mut b) {
                got.extend_from_slice(&b[..n]);
            }
        }
        got
    }

    /// Answers the next request with `reply`, on a thread that hands the port back.
    fn answer(mut dev: TTYPort, reply: impl Into<Vec<u8>>) -> std::thread::JoinHandle<TTYPort> {
        let reply = reply.into();
        std::thread::spawn(move || {
            read_request(&mut dev);
            dev.write_all(&reply).unwrap();
            dev
        })
    }

    #[tokio::test]
    async fn a_line_comes_back_with_times_around_it() {
        let (link, dev) = pair();
        let h = link.handle();
        let dev = answer(dev, b"OK TIME 42\r\n");
        let ex = h.request("TIME?", T).await.unwrap();
        assert_eq!(ex.line, "OK TIME 42");
        assert!(ex.sent <= ex.received);
        drop(dev.join().unwrap());
    }

    /// A reply left unread in the port by an earlier user is not taken for the answer to
    /// the first request.
    #[tokio::test]
    async fn a_stale_reply_in_a_fresh_port_is_discarded() {
        let (mut dev, mut host) = TTYPort::pair().unwrap();
        host.set_timeout(Duration::from_millis(5)).unwrap();
        dev.set_timeout(Duration::from_millis(5)).unwrap();
        dev.write_all(b"OK TIME 1234\n").unwrap();
        std::thread::sleep(Duration::from_millis(20));
        let link = LineTransport::spawn(host).unwrap();
        let dev = answer(dev, b"OK ID TRIGGERBOX\n");
        let ex = link.handle().request("ID?", T).await.unwrap();
        assert_eq!(ex.line, "OK ID TRIGGERBOX");
        drop(dev.join().unwrap());
    }

    #[tokio::test]
    async fn silence_is_a_timeout_in_bounded_time() {
        let (link, _dev) = pair();
        let start = Instant::now();
        let e = link.handle().request("ID?", T).await.unwrap_err();
        assert_eq!(
            e,
            LinkError::Timeout {
                after: T,
                sent: true
            }
        );
        let took = start.elapsed();
        assert!(
            took >= T && took < T + Duration::from_millis(200),
            "{took:?}"
        );
    }

    #[tokio::test]
    async fn non_utf8_is_quoted_escaped_then_the_next_reply_is_read() {
        let (link, dev) = pair();
        let h = link.handle();
        let dev = answer(dev, b"\xff\xfeOK\n");
        let e = h.request("ID?", T).await.unwrap_err();
        assert_eq!(
            e,
            LinkError::Garbage {
                what: "reply is not UTF-8",
                bytes: r"\xff\xfeOK".into()
            }
        );
        let dev = answer(dev.join().unwrap(), b"OK ID X\n");
        assert_eq!(h.request("ID?", T).await.unwrap().line, "OK ID X");
        drop(dev.join().unwrap());
    }

    #[tokio::test]
    async fn a_partial_line_is_garbage_and_its_tail_is_discarded_before_the_next_request() {
        let (link, dev) = pair();
        let h = link.handle();
        let dev = answer(dev, b"OK TI");
        let e = h.request("TIME?", T).await.unwrap_err();
        assert!(
            matches!(&e, LinkError::Garbage { bytes, .. } if bytes == "OK TI"),
            "{e:?}"
        );
        // The rest of the cut line arrives late; the resync must drop it, not glue it on.
        let mut dev = dev.join().unwrap();
        dev.write_all(b"ME 7\n").unwrap();
        let dev = answer(dev, b"OK TIME 8\n");
        assert_eq!(h.request("TIME?", T).await.unwrap().line, "OK TIME 8");
        drop(dev.join().unwrap());
    }

    #[tokio::test]
    async fn an_endless_line_is_cut_off() {
        let (link, dev) = pair();
        let dev = answer(dev, vec![b'A'; MAX_LINE + 10]);
        let e = link.handle().request("ID?", T).await.unwrap_err();
        assert!(matches!(e, LinkError::Garbage { what, .. } if what.contains("newline")));
        drop(dev.join().unwrap());
    }

    #[tokio::test]
    async fn a_closed_port_is_disconnected_and_stays_so() {
        let (link, dev) = pair();
        drop(dev);
        let h = link.handle();
        let e = h.request("ID?", T).await.unwrap_err();
        assert!(matches!(e, LinkError::Disconnected(_)), "{e:?}");
        let e = h.request("ID?", T).await.unwrap_err();
        assert_eq!(e, LinkError::Closed);
    }
}
