//! Reading and writing map fields over a [`SharedLink`]: the one place that knows which
//! function code serves which table, so that the device drivers speak in fields and values.

use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::modbus::link::{SharedLink, call_idempotent};
use crate::modbus::map::{Field, Space};
use crate::retry::Backoff;
use std::borrow::Cow;
use tokio::time::Instant;
use tokio_modbus::{Request, Response};

/// The most registers one read may ask for (Modbus application protocol, function 3/4).
pub(crate) const MAX_READ: u16 = 125;

/// Field-level access to one device.
pub(crate) struct FieldIo {
    pub(crate) link: SharedLink,
    pub(crate) backoff: Backoff,
    pub(crate) instrument: Instrument,
}

impl FieldIo {
    fn protocol(&self, message: String) -> DriverError {
        DriverError::new(self.instrument, ErrorKind::Protocol, message)
    }

    /// Reads `len` words (or coils, as 0/1) from `address` in `space`, retrying transient
    /// failures: reading never changes the device.
    pub(crate) async fn read(
        &self,
        space: Space,
        address: u16,
        len: u16,
        what: &str,
    ) -> Result<Vec<u16>> {
        let request = match space {
            Space::Holding => Request::ReadHoldingRegisters(address, len),
            Space::Input => Request::ReadInputRegisters(address, len),
            Space::Coils => Request::ReadCoils(address, len),
        };
        let what = format!("read {what}");
        let (response, _) = call_idempotent(&self.link, &self.backoff, request, &what).await?;
        let words = match response {
            Response::ReadHoldingRegisters(w) | Response::ReadInputRegisters(w) => w,
            Response::ReadCoils(c) => c.into_iter().map(u16::from).collect(),
            other => return Err(self.protocol(format!("{what}: unexpected reply {other:?}"))),
        };
        if words.len() < usize::from(len) {
            return Err(self.protocol(format!(
                "{what}: {} values in the reply, {len} asked for",
                words.len()
            )));
        }
        Ok(words[..usize::from(len)].to_vec())
    }

    /// Reads several fields, in one request per space when they lie within one read's reach.
    pub(crate) async fn read_fields(&self, fields: &[Field]) -> Result<Vec<Vec<u16>>> {
        let mut out = vec![Vec::new(); fields.len()];
        for space in [Space::Holding, Space::Input, Space::Coils] {
            let idx: Vec<usize> = (0..fields.len())
                .filter(|&i| fields[i].space == space)
                .collect();
            if idx.is_empty() {
                continue;
            }
            let lo = idx.iter().map(|&i| fields[i].address).min().unwrap_or(0);
            let hi = idx
                .iter()
                .map(|&i| u32::from(fields[i].address) + u32::from(fields[i].len))
                .max()
                .unwrap_or(0);
            let span = hi - u32::from(lo);
            // Coils are read one field at a time: a gap between them is rarely mapped.
            if space != Space::Coils && span <= u32::from(MAX_READ) {
                let names: Vec<&str> = idx.iter().map(|&i| fields[i].name).collect();
                let words = self.read(space, lo, span as u16, &names.join(", ")).await?;
                for &i in &idx {
                    let start = usize::from(fields[i].address - lo);
                    out[i] = words[start..start + usize::from(fields[i].len)].to_vec();
                }
            } else {
                for &i in &idx {
                    let f = fields[i];
                    out[i] = self.read(f.space, f.address, f.len, &f.describe()).await?;
                }
            }
        }
        Ok(out)
    }

    /// Writes `words` from `field.address` (or a coil, from `words[0] != 0`). Retried only
    /// when `idempotent`: an absolute value written twice is written once.
    pub(crate) async fn write(
        &self,
        field: Field,
        words: &[u16],
        idempotent: bool,
    ) -> Result<Instant> {
        let request = match (field.space, words) {
            (Space::Coils, [w, ..]) => Request::WriteSingleCoil(field.address, *w != 0),
            (_, [w]) => Request::WriteSingleRegister(field.address, *w),
            (_, ws) => Request::WriteMultipleRegisters(field.address, Cow::Owned(ws.to_vec())),
        };
        let what = format!("write {}", field.describe());
        let backoff = if idempotent {
            self.backoff
        } else {
            Backoff::NONE
        };
        let (_, sent) = call_idempotent(&self.link, &backoff, request, &what).await?;
        Ok(sent)
    }
}
