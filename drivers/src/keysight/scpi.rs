//! The SCPI protocol layer: commands, queries, the IEEE 488.2 common commands, and the error
//! queue.
//!
//! SCPI commands have no reply, so an instrument refuses one only by queueing an error. Each
//! configuration sequence is therefore followed by draining `:SYSTem:ERRor?` until it says
//! `+0,"No error"`: what was queued is reported as a refusal that quotes the instrument, and
//! the queue is empty again for the next sequence.

use super::error::{QueueEntry, ScpiError};
use super::transport::Transport;
use std::time::Duration;

/// More entries than any instrument queues (the 2000 X-Series holds 30): a scope that keeps
/// answering errors past this is not draining, and we stop asking.
const MAX_DRAIN: usize = 64;

/// What `*IDN?` says: `KEYSIGHT TECHNOLOGIES,DSO-X 2024A,MY12345678,02.65.2021030800`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    pub manufacturer: String,
    pub model: String,
    pub serial: String,
    pub firmware: String,
}

impl Identity {
    /// Parses the four comma-separated fields of an `*IDN?` reply.
    pub fn parse(reply: &str) -> Option<Self> {
        let mut fields = reply.trim().splitn(4, ',').map(|f| f.trim().to_owned());
        let id = Identity {
            manufacturer: fields.next()?,
            model: fields.next()?,
            serial: fields.next()?,
            firmware: fields.next()?,
        };
        (!id.manufacturer.is_empty() && !id.model.is_empty()).then_some(id)
    }
}

/// A SCPI session over one [`Transport`].
#[derive(Debug)]
pub struct Scpi {
    transport: Transport,
}

impl Scpi {
    pub fn new(transport: Transport) -> Self {
        Scpi { transport }
    }

    pub fn transport(&self) -> &Transport {
        &self.transport
    }

    /// Drops the connection and opens a new one: the recovery after a timeout or a
    /// desynchronised reply.
    pub async fn reconnect(&mut self) -> Result<(), ScpiError> {
        self.transport.connect().await
    }

    /// Sends a command (no reply). Whether the instrument accepted it shows only in the error
    /// queue: see [`Scpi::configure`].
    pub async fn write(&mut self, command: &str) -> Result<(), ScpiError> {
        self.transport.send(command).await
    }

    /// Sends a query and returns its reply line.
    pub async fn query(&mut self, query: &str) -> Result<String, ScpiError> {
        let timeout = self.transport.timeout();
        self.query_within(query, timeout).await
    }

    /// A query whose reply may take longer than the usual timeout (`*OPC?` after
    /// `:DIGitize` answers when the acquisition is done).
    pub async fn query_within(
        &mut self,
        query: &str,
        timeout: Duration,
    ) -> Result<String, ScpiError> {
        self.transport.query_line(query, timeout).await
    }

    /// A query answered by a definite-length block (`:WAVeform:DATA?`).
    pub async fn query_block(&mut self, query: &str) -> Result<Vec<u8>, ScpiError> {
        let timeout = self.transport.timeout();
        self.transport.query_block(query, timeout).await
    }

    /// A query answered by an integer (`+8`), such as a status register.
    pub async fn query_int(&mut self, query: &str) -> Result<i64, ScpiError> {
        let reply = self.query(query).await?;
        parse_int(&reply)
            .ok_or_else(|| ScpiError::malformed(query, format!("{reply:?} is not an integer")))
    }

    /// `*IDN?`.
    pub async fn identify(&mut self) -> Result<Identity, ScpiError> {
        let reply = self.query("*IDN?").await?;
        Identity::parse(&reply)
            .ok_or_else(|| ScpiError::malformed("*IDN?", format!("{reply:?} is not an identity")))
    }

    /// `*RST`, waited for with `*OPC?`: every setting back to its factory default.
    pub async fn reset(&mut self) -> Result<(), ScpiError> {
        self.write("*RST").await?;
        let timeout = self.transport.timeout();
        self.operation_complete(timeout).await
    }

    /// `*CLS`: empties the error queue and clears the event registers.
    pub async fn clear_status(&mut self) -> Result<(), ScpiError> {
        self.write("*CLS").await
    }

    /// `*OPC?`: returns once every command sent before has completed, waiting at most
    /// `timeout`.
    pub async fn operation_complete(&mut self, timeout: Duration) -> Result<(), ScpiError> {
        let reply = self.query_within("*OPC?", timeout).await?;
        match parse_int(&reply) {
            Some(1) => Ok(()),
            _ => Err(ScpiError::malformed(
                "*OPC?",
                format!("{reply:?} instead of 1"),
            )),
        }
    }

    /// Reads `:SYSTem:ERRor?` until it reports no error and returns what was queued, oldest
    /// first.
    pub async fn drain_errors(&mut self) -> Result<Vec<QueueEntry>, ScpiError> {
        const Q: &str = ":SYSTem:ERRor?";
        let mut errors = Vec::new();
        for _ in 0..MAX_DRAIN {
            let reply = self.query(Q).await?;
            let entry = QueueEntry::parse(&reply).ok_or_else(|| {
                ScpiError::malformed(Q, format!("{reply:?} is not an error queue entry"))
            })?;
            if entry.is_no_error() {
                return Ok(errors);
            }
            errors.push(entry);
        }
        tracing::warn!(
            entries = errors.len(),
            "the scope's error queue did not empty"
        );
        Ok(errors)
    }

    /// Drains the error queue; anything in it refuses `context`.
    pub async fn check_errors(&mut self, context: &str) -> Result<(), ScpiError> {
        let errors = self.drain_errors().await?;
        if errors.is_empty() {
            Ok(())
        } else {
            Err(ScpiError::Rejected {
                context: context.to_owned(),
                errors,
            })
        }
    }

    /// Sends a configuration sequence, then drains the error queue: the sequence is accepted
    /// only when the queue was empty. Safe to repeat: settings are idempotent.
    pub async fn configure<S: AsRef<str>>(
        &mut self,
        context: &str,
        commands: &[S],
    ) -> Result<(), ScpiError> {
        for c in commands {
            self.write(c.as_ref()).await?;
        }
        self.check_errors(context).await
    }
}

/// An integer as instruments write them: `+8`, `8`, or `+8.00000E+00`.
pub fn parse_int(reply: &str) -> Option<i64> {
    let s = reply.trim();
    s.parse::<i64>().ok().or_else(|| {
        let x = s.parse::<f64>().ok()?;
        (x.fract() == 0.0 && x.abs() < 9.0e15).then_some(x as i64)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identities_and_integers_parse() {
        let id = Identity::parse("KEYSIGHT TECHNOLOGIES,DSO-X 2024A,MY12345678,02.65.2021030800\n")
            .unwrap();
        assert_eq!(id.model, "DSO-X 2024A");
        assert_eq!(id.firmware, "02.65.2021030800");
        assert!(Identity::parse("just one field").is_none());
        assert_eq!(parse_int("+8"), Some(8));
        assert_eq!(parse_int(" 0\r"), Some(0));
        assert_eq!(parse_int("+3.20000E+01"), Some(32));
        assert_eq!(parse_int("1.5"), None);
        assert_eq!(parse_int("RUN"), None);
    }
}
