//! Located (and linked) features as CSV: `frame,x,y[,particle]`, positions in pixels with
//! the centre of the top-left pixel at (0, 0) and x along columns, as trackpy writes them.

use super::locate::Feature;
use std::io::{self, Write};

/// Writes rows frame by frame; the header first.
#[derive(Debug)]
pub struct CsvWriter<W: Write> {
    out: W,
    particle: bool,
}

impl<W: Write> CsvWriter<W> {
    /// With a `particle` column when `particle` is true.
    pub fn new(mut out: W, particle: bool) -> io::Result<Self> {
        writeln!(out, "frame,x,y{}", if particle { ",particle" } else { "" })?;
        Ok(CsvWriter { out, particle })
    }

    /// The features of frame `frame`, with their trajectory ids when the writer has the
    /// column (`ids` then holds one per feature).
    pub fn write_frame(
        &mut self,
        frame: usize,
        features: &[Feature],
        ids: Option<&[u64]>,
    ) -> io::Result<()> {
        for (k, f) in features.iter().enumerate() {
            match (self.particle, ids) {
                (true, Some(ids)) => {
                    writeln!(self.out, "{frame},{:.4},{:.4},{}", f.x, f.y, ids[k])?
                }
                _ => writeln!(self.out, "{frame},{:.4},{:.4}", f.x, f.y)?,
            }
        }
        Ok(())
    }

    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_the_header_and_rows() {
        let f = Feature {
            x: 1.23456,
            y: 7.0,
            mass: 1.0,
            size: 1.0,
            ecc: 0.0,
            signal: 1.0,
        };
        let mut w = CsvWriter::new(Vec::new(), true).unwrap();
        w.write_frame(3, &[f, f], Some(&[5, 6])).unwrap();
        let s = String::from_utf8(w.finish().unwrap()).unwrap();
        assert_eq!(
            s,
            "frame,x,y,particle\n3,1.2346,7.0000,5\n3,1.2346,7.0000,6\n"
        );
    }
}
