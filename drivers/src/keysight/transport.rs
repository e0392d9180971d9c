//! SCPI over a raw TCP socket (port 5025 on InfiniiVision scopes): newline-terminated
//! messages, one exchange at a time, every exchange bounded by a timeout.
//!
//! The connection opens on demand and is dropped whenever an exchange did not end cleanly (a
//! timeout, a malformed reply, a cancelled call): a reply that arrives late, or the rest of a
//! block, would otherwise be read as the answer to the next query. Reconnecting is cheap; a
//! desynchronised stream is not.

use super::error::ScpiError;
use std::io;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

/// Longest reply line accepted: a text reply from the scope is at most a few hundred bytes, so
/// anything longer is a stream that lost its framing.
const MAX_LINE: u64 = 1 << 20;

/// Largest block accepted, so that a corrupt length field cannot allocate gigabytes. The
/// scope's largest record (8 Mpts of WORD data) is 16 MB.
const MAX_BLOCK: usize = 1 << 28;

/// What a request expects back.
enum Expect {
    Nothing,
    Line,
    Block,
}

enum Reply {
    Nothing,
    Line(String),
    Block(Vec<u8>),
}

/// A newline-framed TCP link to one instrument.
#[derive(Debug)]
pub struct Transport {
    address: String,
    timeout: Duration,
    stream: Option<BufReader<TcpStream>>,
    /// False while an exchange is in flight. Still false at the start of the next one means
    /// the previous one was cancelled half way, and the stream cannot be trusted.
    clean: bool,
}

impl Transport {
    /// A link to `address` (`host:port`) that connects on first use; `timeout` bounds the
    /// connection attempt and each exchange.
    pub fn new(address: impl Into<String>, timeout: Duration) -> Self {
        Transport {
            address: address.into(),
            timeout,
            stream: None,
            clean: true,
        }
    }

    pub fn address(&self) -> &str {
        &self.address
    }

    /// The default bound on one exchange.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    pub fn is_connected(&self) -> bool {
        self.stream.is_some() && self.clean
    }

    /// Drops the connection; the next exchange opens a fresh one.
    pub fn disconnect(&mut self) {
        self.stream = None;
        self.clean = true;
    }

    /// Opens a fresh connection now, dropping any current one.
    pub async fn connect(&mut self) -> Result<(), ScpiError> {
        self.disconnect();
        let failed = |reason: String| ScpiError::Connect {
            address: self.address.clone(),
            reason,
        };
        let stream =
            match tokio::time::timeout(self.timeout, TcpStream::connect(&self.address)).await {
                Ok(Ok(s)) => s,
                Ok(Err(e)) => return Err(failed(e.to_string())),
                Err(_) => return Err(failed(format!("no answer within {:?}", self.timeout))),
            };
        // Commands are short and each one waits for the previous: Nagle would only add delay.
        stream
            .set_nodelay(true)
            .map_err(|e| failed(e.to_string()))?;
        tracing::debug!(address = %self.address, "scope connected");
        self.stream = Some(BufReader::new(stream));
        Ok(())
    }

    /// Sends one command that has no reply.
    pub async fn send(&mut self, command: &str) -> Result<(), ScpiError> {
        self.exchange(command, Expect::Nothing, self.timeout)
            .await
            .map(|_| ())
    }

    /// Sends a query and reads its one-line reply (without the line terminator), waiting at
    /// most `timeout`.
    pub async fn query_line(
        &mut self,
        query: &str,
        timeout: Duration,
    ) -> Result<String, ScpiError> {
        match self.exchange(query, Expect::Line, timeout).await? {
            Reply::Line(s) => Ok(s),
            _ => Err(ScpiError::malformed(query, "internal: expected a line")),
        }
    }

    /// Sends a query and reads its IEEE 488.2 definite-length block reply: `#`, one digit n,
    /// n digits of length, that many bytes, and the line terminator.
    pub async fn query_block(
        &mut self,
        query: &str,
        timeout: Duration,
    ) -> Result<Vec<u8>, ScpiError> {
        match self.exchange(query, Expect::Block, timeout).await? {
            Reply::Block(b) => Ok(b),
            _ => Err(ScpiError::malformed(query, "internal: expected a block")),
        }
    }

    async fn exchange(
        &mut self,
        request: &str,
        expect: Expect,
        timeout: Duration,
    ) -> Result<Reply, ScpiError> {
        if !self.clean {
            tracing::debug!(address = %self.address, "dropping a connection left mid-exchange");
            self.disconnect();
        }
        if self.stream.is_none() {
            self.connect().await?;
        }
        let Some(stream) = self.stream.as_mut() else {
            return Err(ScpiError::Dropped {
                request: request.to_owned(),
                reason: "not connected".into(),
            });
        };
        self.clean = false;
        let outcome = tokio::time::timeout(timeout, exchange_on(stream, request, expect)).await;
        self.clean = true;
        match outcome {
            Ok(Ok(reply)) => Ok(reply),
            Ok(Err(e)) => {
                self.stream = None;
                Err(e)
            }
            Err(_) => {
                self.stream = None;
                Err(ScpiError::Timeout {
                    request: request.to_owned(),
                    timeout,
                })
            }
        }
    }
}

async fn exchange_on(
    stream: &mut BufReader<TcpStream>,
    request: &str,
    expect: Expect,
) -> Result<Reply, ScpiError> {
    let dropped = |e: io::Error| ScpiError::Dropped {
        request: request.to_owned(),
        reason: e.to_string(),
    };
    let mut message = Vec::with_capacity(request.len() + 1);
    message.extend_from_slice(request.as_bytes());
    message.push(b'\n');
    let socket = stream.get_mut();
    socket.write_all(&message).await.map_err(dropped)?;
    socket.flush().await.map_err(dropped)?;
    match expect {
        Expect::Nothing => Ok(Reply::Nothing),
        Expect::Line => read_line(stream, request).await.map(Reply::Line),
        Expect::Block => read_block(stream, request).await.map(Reply::Block),
    }
}

async fn read_line(stream: &mut BufReader<TcpStream>, request: &str) -> Result<String, ScpiError> {
    let mut buf = Vec::new();
    let n = (&mut *stream)
        .take(MAX_LINE)
        .read_until(b'\n', &mut buf)
        .await
        .map_err(|e| ScpiError::Dropped {
            request: request.to_owned(),
            reason: e.to_string(),
        })?;
    if buf.last() != Some(&b'\n') {
        return Err(if n as u64 >= MAX_LINE {
            ScpiError::malformed(
                request,
                format!("a reply line longer than {MAX_LINE} bytes"),
            )
        } else {
            ScpiError::Dropped {
                request: request.to_owned(),
                reason: format!("closed by the scope after {n} bytes of the reply"),
            }
        });
    }
    buf.pop();
    if buf.last() == Some(&b'\r') {
        buf.pop();
    }
    String::from_utf8(buf).map_err(|_| ScpiError::malformed(request, "a reply that is not text"))
}

async fn read_block(
    stream: &mut BufReader<TcpStream>,
    request: &str,
) -> Result<Vec<u8>, ScpiError> {
    let eof = |what: &'static str| {
        move |e: io::Error| ScpiError::Dropped {
            request: request.to_owned(),
            reason: format!("{e} while reading {what}"),
        }
    };
    let hash = stream.read_u8().await.map_err(eof("the block header"))?;
    if hash != b'#' {
        return Err(ScpiError::malformed(
            request,
            format!(
                "expected a block starting with '#', got {:?}",
                char::from(hash)
            ),
        ));
    }
    let n = stream.read_u8().await.map_err(eof("the block header"))?;
    let digits = match n {
        b'1'..=b'9' => usize::from(n - b'0'),
        b'0' => {
            return Err(ScpiError::malformed(
                request,
                "an indefinite-length block (#0), which the scope never sends",
            ));
        }
        other => {
            return Err(ScpiError::malformed(
                request,
                format!("a block header with length digit {:?}", char::from(other)),
            ));
        }
    };
    let mut field = vec![0u8; digits];
    stream
        .read_exact(&mut field)
        .await
        .map_err(eof("the block length"))?;
    if !field.iter().all(u8::is_ascii_digit) {
        return Err(ScpiError::malformed(
            request,
            format!(
                "a block length field {:?} that is not {digits} digits",
                String::from_utf8_lossy(&field)
            ),
        ));
    }
    // All ASCII digits, at most nine: always a valid usize.
    let len: usize = std::str::from_utf8(&field)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(usize::MAX);
    if len > MAX_BLOCK {
        return Err(ScpiError::malformed(
            request,
            format!("a block of {len} bytes, more than the {MAX_BLOCK} accepted"),
        ));
    }
    let mut data = vec![0u8; len];
    stream
        .read_exact(&mut data)
        .await
        .map_err(eof("the block data"))?;
    let mut end = stream
        .read_u8()
        .await
        .map_err(eof("the block terminator"))?;
    if end == b'\r' {
        end = stream
            .read_u8()
            .await
            .map_err(eof("the block terminator"))?;
    }
    if end != b'\n' {
        return Err(ScpiError::malformed(
            request,
            format!(
                "a {len}-byte block followed by {:?} instead of a newline: the length is wrong",
                char::from(end)
            ),
        ));
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::ErrorKind;
    use tokio::net::TcpListener;

    /// A one-shot server that answers the first line it reads with `reply`, then keeps the
    /// connection open until the client goes.
    async fn serve_once(reply: &'static [u8]) -> String {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        tokio::spawn(async move {
            let (s, _) = listener.accept().await.unwrap();
            let mut s = BufReader::new(s);
            let mut line = Vec::new();
            s.read_until(b'\n', &mut line).await.unwrap();
            s.get_mut().write_all(reply).await.unwrap();
            let mut rest = Vec::new();
            let _ = s.read_to_end(&mut rest).await;
        });
        addr
    }

    async fn block_of(reply: &'static [u8]) -> Result<Vec<u8>, ScpiError> {
        let addr = serve_once(reply).await;
        let mut t = Transport::new(addr, Duration::from_millis(500));
        t.query_block(":WAV:DATA?", Duration::from_millis(500))
            .await
    }

    #[tokio::test]
    async fn blocks_are_read_by_their_length_even_with_newlines_inside() {
        assert_eq!(block_of(b"#15a\nb\0c\n").await.unwrap(), b"a\nb\0c");
        assert_eq!(block_of(b"#800000002\x01\x02\r\n").await.unwrap(), [1, 2]);
        assert_eq!(block_of(b"#10\n").await.unwrap(), b"");
    }

    #[tokio::test]
    async fn broken_block_framing_is_a_protocol_error() {
        for bad in [
            &b"1,2,3\n"[..],
            b"#A00000002xx\n",
            b"#0xx\n",
            b"#2x1abc\n",
            b"#13abcd\n",
        ] {
            let e = block_of(bad).await.unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Protocol, "{bad:?}: {e}");
        }
    }

    #[tokio::test]
    async fn a_silent_peer_times_out_and_a_refused_one_is_disconnected() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let mut t = Transport::new(addr, Duration::from_millis(100));
        let e = t
            .query_line("*IDN?", Duration::from_millis(100))
            .await
            .unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Timeout, "{e}");
        assert!(
            !t.is_connected(),
            "a timed-out exchange must drop the stream"
        );
        drop(listener);
        let e = t
            .query_line("*IDN?", Duration::from_millis(100))
            .await
            .unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Disconnected, "{e}");
    }
}
