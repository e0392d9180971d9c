//! The camera trigger box: a microcontroller on a serial port that drives the TTL edge which
//! starts the Phantom's recording and shows on the scope's trigger channel, and stamps that
//! edge with its own microsecond counter.
//!
//! Layers, each testable alone: [`transport`] moves newline-framed lines over any blocking
//! byte port on its own thread (timeouts, framing, resync after garbage); [`protocol`] turns
//! lines into commands and replies; [`SerialTriggerBox`] is the device (arming, firing, the
//! box-to-rig [`clock`] map, retries) and implements [`CameraTrigger`](crate::CameraTrigger).
//! [`Emulator`] is the box in software on a pseudo-terminal, with fault injection, and
//! [`TriggerBackend`] puts any `CameraTrigger` (the simulated rig's) behind it.
//!
//! # Line protocol
//!
//! 115200 baud, 8N1, no flow control (a USB CDC box ignores the rate). ASCII lines ending in
//! `\n` (a `\r` before it is tolerated); one reply per request, in order; the box never
//! speaks unasked. `<t_us>` is the box's free-running microsecond counter, unsigned decimal
//! (64 bit: it does not wrap).
//!
//! | request   | reply                   | meaning                                                 |
//! |-----------|-------------------------|---------------------------------------------------------|
//! | `ID?`     | `OK ID <text>`          | maker, model, firmware, serial number                   |
//! | `ARM`     | `OK ARMED`              | ready to fire; idempotent                               |
//! | `FIRE`    | `OK FIRED <t_us>`       | edge driven, `t_us` latched at it; idle afterwards      |
//! | `TIME?`   | `OK TIME <t_us>`        | the counter when the request was read (clock map)       |
//! | `STATUS?` | `OK STATUS ARMED\|IDLE` | whether the next `FIRE` fires                           |
//! | any       | `ERR <code> <text>`     | refused, no effect (codes below)                        |
//!
//! | code | text              | when                                                         |
//! |------|-------------------|--------------------------------------------------------------|
//! | 1    | `UNKNOWN COMMAND` | the line is none of the above                                |
//! | 2    | `NOT ARMED`       | `FIRE` while idle: nothing fired                             |
//! | 3    | `FIRE FAULT ...`  | the output stage could not drive the edge: nothing fired     |
//! | 4    | `LINE TOO LONG`   | over 64 bytes before the newline; discarded                  |
//!
//! Replies name what they answer (`OK FIRED`, not just `OK`), so that a late reply to an
//! earlier request is recognised as such rather than taken for the current one; a late
//! `OK TIME` read in answer to a later `TIME?` is caught by the clock's consistency check
//! ([`ClockSample::is_followed_by`]).
//!
//! # Errors and retries
//!
//! All errors are [`DriverError`](crate::DriverError)s of instrument
//! [`CameraTrigger`](crate::Instrument::CameraTrigger): no reply by the deadline is
//! `Timeout`; a closed or failed port `Disconnected`; `ERR` is `Rejected`; anything else on
//! the line (not UTF-8, an unexpected line, a partial line, an endless one) is `Protocol`,
//! with the bytes quoted, escaped, after which the link discards input up to the port
//! falling quiet, so the next request works. `ID?`, `ARM`, `STATUS?` and `TIME?` are retried
//! on `Timeout`/`Disconnected` with the configured [`Backoff`](crate::retry::Backoff),
//! reopening the port after a disconnect. `FIRE` is never retried: a lost reply may hide a
//! fired edge, and a second `FIRE` would be a second trigger. A `fire()` error whose message
//! starts with "not fired" came before `FIRE` was sent; one that says "may have fired" did
//! not, and the scope's trigger channel tells whether the edge happened.
//!
//! # Clock mapping
//!
//! See [`clock`]: each `TIME?` round trip bounds the box's reading between the host's send
//! and receive instants; the intersection of a few such intervals anchors the map, with an
//! error of at most half its width (under half the shortest round trip: a millisecond or
//! less over USB), plus the counter's drift from the anchor. The map is refreshed right after every `FIRE`, so the
//! drift term stays negligible; [`SerialTriggerBox::last_fire`] gives the bound for each edge.

mod backend;
pub mod clock;
mod config;
mod device;
mod emulator;
pub mod protocol;
pub mod transport;

pub use backend::{FireBackend, InstantBackend, TriggerBackend, instant_of};
pub use clock::{Anchor, ClockMap, ClockSample};
pub use config::{ConfigError, TriggerBoxConfig};
pub use device::{FireRecord, SerialTriggerBox};
pub use emulator::{Emulator, EmulatorConfig, Fault};
pub use protocol::{BoxState, Command, Reply};
