//! The frame link: a camera whose frames arrive over TCP, one JSON object per line.
//!
//! The Phantom's own control protocol is closed, and the lab's frames become temperatures
//! only through tracking; what the rest of the rig needs from "a camera" is start, stop and
//! the stamped frames of the clip. The frame link carries exactly that, so that a camera
//! served by `kovacsd emulate` (the simulated rig's, whose frames carry moments) is driven
//! through the network like every other instrument.
//!
//! | request (one line)              | reply (one line)                         |
//! | ------------------------------- | ---------------------------------------- |
//! | `{"cmd":"start","fps":1000.0}`  | `{"ok":true}`                            |
//! | `{"cmd":"stop"}`                | `{"ok":true,"clip":{"fps":..,"frames":[..]}}` |
//! | anything the server refuses     | `{"ok":false,"error":"..."}`             |

use crate::camera::{Camera, Clip};
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::units::Hertz;
use serde::{Deserialize, Serialize};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case")]
enum Request {
    Start { fps: f64 },
    Stop,
}

#[derive(Debug, Serialize, Deserialize)]
struct Reply {
    ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    error: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    clip: Option<Clip>,
}

/// Where the frame link is and how long a reply may take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameLinkConfig {
    /// host:port of the frame server.
    pub address: String,
    /// Seconds to wait for a reply (a long clip takes a while to send).
    #[serde(default = "default_timeout")]
    pub timeout: f64,
}

fn default_timeout() -> f64 {
    30.0
}

/// The client: a [`Camera`] on the other end of a frame link.
#[derive(Debug)]
pub struct FrameLinkCamera {
    config: FrameLinkConfig,
    link: Option<BufReader<TcpStream>>,
}

fn err(kind: ErrorKind, message: impl Into<String>) -> DriverError {
    DriverError::new(Instrument::Camera, kind, message)
}

impl FrameLinkCamera {
    pub fn new(config: FrameLinkConfig) -> Self {
        FrameLinkCamera { config, link: None }
    }

    async fn request(&mut self, req: &Request) -> Result<Reply> {
        let timeout = Duration::from_secs_f64(self.config.timeout);
        if self.link.is_none() {
            let stream = tokio::time::timeout(timeout, TcpStream::connect(&self.config.address))
                .await
                .map_err(|_| {
                    err(
                        ErrorKind::Timeout,
                        format!("connecting to {}", self.config.address),
                    )
                })?
                .map_err(|e| {
                    err(
                        ErrorKind::Disconnected,
                        format!("cannot connect to {}: {e}", self.config.address),
                    )
                })?;
            self.link = Some(BufReader::new(stream));
        }
        let link = self.link.as_mut().expect("connected above");
        let mut line = serde_json::to_string(req).expect("requests serialize");
        line.push('\n');
        let exchange = async {
            link.get_mut().write_all(line.as_bytes()).await?;
            let mut reply = Vec::new();
            let n = link.read_until(b'\n', &mut reply).await?;
            Ok::<_, std::io::Error>((n, reply))
        };
        let result = tokio::time::timeout(timeout, exchange).await;
        let (n, reply) = match result {
            Err(_) => {
                self.link = None;
                return Err(err(ErrorKind::Timeout, "no reply from the frame link"));
            }
            Ok(Err(e)) => {
                self.link = None;
                return Err(err(ErrorKind::Disconnected, format!("frame link: {e}")));
            }
            Ok(Ok(x)) => x,
        };
        if n == 0 {
            self.link = None;
            return Err(err(ErrorKind::Disconnected, "the frame link closed"));
        }
        let reply: Reply = serde_json::from_slice(&reply).map_err(|e| {
            self.link = None;
            err(
                ErrorKind::Protocol,
                format!(
                    "unreadable frame-link reply {:?}: {e}",
                    String::from_utf8_lossy(&reply[..reply.len().min(80)])
                ),
            )
        })?;
        if !reply.ok {
            return Err(err(
                ErrorKind::Rejected,
                reply.error.unwrap_or_else(|| "refused".into()),
            ));
        }
        Ok(reply)
    }
}

impl Camera for FrameLinkCamera {
    async fn start(&mut self, fps: Hertz) -> Result<()> {
        self.request(&Request::Start { fps: fps.value() }).await?;
        Ok(())
    }

    async fn stop(&mut self) -> Result<Clip> {
        self.request(&Request::Stop)
            .await?
            .clip
            .ok_or_else(|| err(ErrorKind::Protocol, "a stop reply without a clip"))
    }
}

/// Serves `camera` on `listener`, one connection at a time, until the listener fails.
pub async fn serve<C: Camera>(listener: TcpListener, mut camera: C) -> std::io::Result<()> {
    loop {
        let (stream, _) = listener.accept().await?;
        let mut link = BufReader::new(stream);
        let mut line = String::new();
        loop {
            line.clear();
            match link.read_line(&mut line).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
            let reply = match serde_json::from_str::<Request>(&line) {
                Err(e) => Reply {
                    ok: false,
                    error: Some(format!("bad request: {e}")),
                    clip: None,
                },
                Ok(Request::Start { fps }) => match Hertz::new(fps) {
                    Err(e) => Reply {
                        ok: false,
                        error: Some(e.to_string()),
                        clip: None,
                    },
                    Ok(fps) => match camera.start(fps).await {
                        Ok(()) => Reply {
                            ok: true,
                            error: None,
                            clip: None,
                        },
                        Err(e) => Reply {
                            ok: false,
                            error: Some(e.to_string()),
                            clip: None,
                        },
                    },
                },
                Ok(Request::Stop) => match camera.stop().await {
                    Ok(clip) => Reply {
                        ok: true,
                        error: None,
                        clip: Some(clip),
                    },
                    Err(e) => Reply {
                        ok: false,
                        error: Some(e.to_string()),
                        clip: None,
                    },
                },
            };
            let mut out = serde_json::to_string(&reply).expect("replies serialize");
            out.push('\n');
            if link.get_mut().write_all(out.as_bytes()).await.is_err() {
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Frame, FrameData, Moments};

    /// A camera that yields a known clip.
    struct Fixed {
        started: Option<f64>,
    }

    impl Camera for Fixed {
        async fn start(&mut self, fps: Hertz) -> Result<()> {
            self.started = Some(fps.value());
            Ok(())
        }
        async fn stop(&mut self) -> Result<Clip> {
            let fps = self
                .started
                .take()
                .ok_or_else(|| err(ErrorKind::State, "stop without a recording"))?;
            Ok(Clip {
                fps,
                frames: (0..3)
                    .map(|i| Frame {
                        index: i,
                        t: i as f64 / fps,
                        data: FrameData::Moments(Moments {
                            temperature: 1e-7 * (i + 1) as f64,
                            tz: Some(2e-7),
                            kurtosis: None,
                        }),
                    })
                    .collect(),
                source: None,
            })
        }
    }

    #[tokio::test]
    async fn frames_cross_the_link_unchanged_and_refusals_are_typed() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap().to_string();
        let server = tokio::spawn(serve(listener, Fixed { started: None }));
        let mut cam = FrameLinkCamera::new(FrameLinkConfig {
            address,
            timeout: 5.0,
        });
        let e = cam.stop().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected, "{e}");
        assert!(e.message.contains("stop without a recording"), "{e}");
        cam.start(Hertz::new(1000.0).unwrap()).await.unwrap();
        let clip = cam.stop().await.unwrap();
        assert_eq!(clip.fps, 1000.0);
        assert_eq!(clip.frames.len(), 3);
        assert_eq!(clip.frames[2].moments().unwrap().temperature, 3e-7);
        assert_eq!(clip.frames[1].t, 1e-3);
        server.abort();
    }

    #[tokio::test]
    async fn a_missing_server_is_disconnected_and_garbage_is_a_protocol_error() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap().to_string();
        drop(listener);
        let mut cam = FrameLinkCamera::new(FrameLinkConfig {
            address: address.clone(),
            timeout: 2.0,
        });
        assert_eq!(
            cam.start(Hertz::new(10.0).unwrap()).await.unwrap_err().kind,
            ErrorKind::Disconnected
        );
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap().to_string();
        tokio::spawn(async move {
            let (mut s, _) = listener.accept().await.unwrap();
            let mut buf = [0u8; 64];
            let _ = tokio::io::AsyncReadExt::read(&mut s, &mut buf).await;
            s.write_all(b"\x00\xffnot json\n").await.unwrap();
        });
        let mut cam = FrameLinkCamera::new(FrameLinkConfig {
            address,
            timeout: 2.0,
        });
        assert_eq!(
            cam.start(Hertz::new(10.0).unwrap()).await.unwrap_err().kind,
            ErrorKind::Protocol
        );
    }
}
