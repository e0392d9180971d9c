//! Vision Research Phantom `.cine` files: a reader, as the frame source for particle
//! tracking, and a writer that produces the same layout (for tests, and for frames rendered
//! by the simulated rig), plus [`PhantomConfig`], the recording settings of the camera.
//!
//! # Layout
//!
//! Little-endian, packed. Where it comes from: the Vision Research SDK document "Cine File
//! Format" (cine640.pdf) and the SDK's C declarations of `CINEFILEHEADER`,
//! `BITMAPINFOHEADER`, `SETUP`, `TIME64`, `INFORMATIONBLOCK` and `ANNOTATIONBLOCK`, as
//! transcribed in open readers: pims `pims/cine.py` (D. Kleckner, T. Caswell; field list and
//! the tagged-block walk from `OffSetup + Setup.Length`), pycine `pycine/file.py` and
//! `pycine/cine.py` (ottomatic-io; the time-only block as `[fractions, seconds]` pairs and the
//! ctypes SETUP), and a C transcription `vr_cine.h` (the packed SETUP with the software
//! version each field appeared in). The SETUP offsets in [`layout::setup`] are sums of the
//! packed field sizes and agree across those sources (`BlackLevel` at 5732 and `WhiteLevel` at
//! 5736, both in pims' `SETUP_FIELDS` and pycine's ctypes SETUP).
//!
//! Packed pixels follow pims `pims/cine.py` (`_ten2sixteen`, `_twelve2sixteen`, picked by
//! `ImageSize * 8 / pixel count` being 10 or 12) and pycine `pycine/raw.py` (`unpack_10bit`,
//! `unpack_12bit`, picked by `biCompression` 256 and 1024), which agree bit for bit; and a P10
//! clip saved by Phantom software 800 with its TIFF export (the CineFiles.jl test data,
//! stillyslalom/CineFiles.jl `test/data/packed_10.*`) shows the row order and the start of
//! the pixels.
//!
//! | at                  | structure                                         | read                  |
//! |---------------------|---------------------------------------------------|-----------------------|
//! | 0                   | `CINEFILEHEADER`, 44 B                            | all fields            |
//! | `OffImageHeader`    | `BITMAPINFOHEADER`, 40 B                          | see below             |
//! | `OffSetup`          | `SETUP`, `Length` B (7240 up to software 702)     | see below             |
//! | `OffSetup + Length` | tagged blocks, up to `OffImageOffsets`            | 1002, 1003            |
//! | `OffImageOffsets`   | `ImageCount` u64 file offsets, one per image      | all                   |
//! | each offset         | `AnnotationSize` u32, annotation, `ImageSize` u32 | size fields, pixels   |
//! | ... `+ AnnotationSize` | pixels, `biWidth * abs(biHeight)` samples      | 8/16, packed 10/12    |
//!
//! From `BITMAPINFOHEADER`: `biWidth`, `biHeight` (its sign is the row order of 8- and 16-bit
//! images), `biBitCount`, `biCompression`, `biSizeImage` (the pixel bytes of one image,
//! checked; 0, "not stated", is accepted for uncompressed images). From `SETUP`: `Mark` ("ST",
//! a check that `OffSetup` is right), `Length`, `FrameRate` (`FrameRate16` where it is 0),
//! `PostTrigger`, `TrigFrame`, `ImWidth`/`ImHeight`, `bFlipV`, and where `Length` holds them
//! `CFA`, `RealBPP`, `ShutterNs`, `BlackLevel`, `WhiteLevel` (i32, software 691 on). Tagged
//! blocks are `BlockSize` u32 (header included), `Type` u16, `Reserved` u16 (1 where another
//! block follows, 0 in the last; pims stops at the first 0), data: 1002 is the time-only block
//! (one TIME64 per image of the file), 1003 the exposure-only block (one u32 of 0.32
//! fixed-point seconds per image); others are skipped.
//!
//! Pixels: 8-bit samples are bytes, 16-bit ones little-endian pairs, rows bottom-up under a
//! positive `biHeight` and top-down under a negative one. Packed images have `biBitCount` 16
//! (the depth they unpack to) and `biCompression` 256 (`BI_PACKED`, 10 bits, 4 samples in 5
//! bytes) or 1024 (`BI_PACKED_12L`, 12 bits, 2 samples in 3 bytes): the whole image is one
//! bit stream, each sample most significant bit first, rows top-down under a positive
//! `biHeight` and not padded (a row whose samples do not fill a group ends inside a byte, and
//! the next row goes on from there). `biSizeImage` is then `ceil(width * height * bits / 8)`;
//! neither pims nor pycine reads a partial last group, so the writer only packs images of
//! whole groups (`width * height` a multiple of 4, or of 2). `ImageSize` must be at least the
//! image's bytes; it may say more (the P10 clip above holds a non-zero high byte there).
//!
//! Levels: `BlackLevel` is the stored value of no light and `WhiteLevel` that of saturation
//! (the Phantom clips of the CineFiles.jl test data hold 64 and 4064 at 12 bits, 4 and 254 at
//! 8). pycine maps them onto `0..2^RealBPP - 1` with numpy's `interp` (clamped, then
//! truncated), CineFiles.jl onto 0..1, and [`CineFile::read_frame_by_levels`] as pycine does.
//! That is what tracking should read, so that a threshold means the same in every clip;
//! [`CineFile::read_frame`] keeps the samples as stored. P10 codes are not linear: pycine and
//! CineFiles.jl put them through a 1024-entry table from Vision Research (pycine `linLUT`)
//! onto 12 bits and then map 64..4064, whatever the file's levels say (64 and 1014, in the
//! codes' scale, in the CineFiles.jl P10 clips). That table is not here, so P10 frames are
//! read as codes and not mapped. The writer writes `BlackLevel` 0 and `WhiteLevel`
//! `2^RealBPP - 1` unless told otherwise ([`CineSpec`]), so that those readers show its
//! samples as they are (with both levels 0, pycine shows every pixel saturated).
//!
//! TIME64 is 32.32 fixed-point seconds since 1970, stored as `fractions` (u32, low word) then
//! `seconds` (u32); the two lowest fraction bits carry IRIG flags and are read as part of the
//! fraction (an error under 1 ns). Image numbers count from the trigger: image `i` of the file
//! is number `FirstImageNo + i`, the trigger frame is 0, negative numbers are pre-trigger.
//!
//! Read and written: gray images (`Compression` 0) uncompressed (`biCompression` 0) at 8 or 16
//! bits per pixel (`RealBPP` significant bits), either row order, and packed at 10 bits
//! (`biCompression` 256) or 12 (1024), unpacked to u16; `BlackLevel`/`WhiteLevel`; version 1
//! headers (64-bit image offsets). Not read: JPEG-compressed (1) and raw color (`Compression`
//! 2, CFA) files, the linearisation of P10 codes, 24/48-bit color, the annotation contents,
//! the analog/binary signal, range and time-code blocks, and the SETUP fields not listed (lens,
//! color processing, the 4 KB description). The pre-trigger frame count is not a SETUP field:
//! it is what the file holds before image number 0 (`-FirstImageNo`), and `PostTrigger` is the
//! camera's setting. `bFlipV` is reported but not applied: it is a viewer setting, and the row
//! order is the `biHeight` sign (or top-down, for packed images).
//!
//! The writer's clips are read by pycine (pycine-lite 0.4.0) and pims 0.7 in every depth, to
//! the pixel: `tests/third_party.rs` runs `scripts/check_cine_readers.py`.
//!
//! Frames are read one at a time with `Seek`: opening reads the headers, the offsets and the
//! time blocks (20 bytes per frame); a frame costs its own bytes only.

mod config;
pub mod layout;
mod packing;
mod reader;
mod writer;

pub use config::{PhantomConfig, PhantomConfigError};
pub use reader::{CineFile, CineHeader, CineSetup, Levels};
pub use writer::{CineSpec, CineWriter, WriteError};

use std::path::PathBuf;

/// A TIME64: 32.32 fixed-point seconds since 1970-01-01 UTC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct CineTime {
    /// Whole seconds (stored second, after `fractions`).
    pub seconds: u32,
    /// Fractions of a second in units of 2^-32 s.
    pub fractions: u32,
}

impl CineTime {
    /// From the 64-bit word as stored: fractions in the low half.
    pub fn from_word(w: u64) -> CineTime {
        CineTime {
            seconds: (w >> 32) as u32,
            fractions: w as u32,
        }
    }

    pub fn to_word(self) -> u64 {
        (u64::from(self.seconds) << 32) | u64::from(self.fractions)
    }

    /// The time `secs` seconds since 1970, when representable (0 to 2^32 s).
    pub fn from_secs_f64(secs: f64) -> Option<CineTime> {
        let w = secs * 4_294_967_296.0;
        (0.0..18_446_744_073_709_551_616.0)
            .contains(&w)
            .then(|| CineTime::from_word(w.round() as u64))
    }

    /// Seconds since 1970. An f64 holds this to ~0.2 us today; use [`CineTime::secs_since`]
    /// for frame intervals.
    pub fn as_secs_f64(self) -> f64 {
        self.to_word() as f64 / 4_294_967_296.0
    }

    /// Exact signed seconds from `earlier` to `self` (to 2^-32 s before the f64 rounding).
    pub fn secs_since(self, earlier: CineTime) -> f64 {
        (i128::from(self.to_word()) - i128::from(earlier.to_word())) as f64 / 4_294_967_296.0
    }

    /// `self` plus `secs` (which may be negative), when representable.
    pub fn offset(self, secs: f64) -> Option<CineTime> {
        let w = i128::from(self.to_word()) + (secs * 4_294_967_296.0).round() as i128;
        u64::try_from(w).ok().map(CineTime::from_word)
    }
}

/// How rows follow each other in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RowOrder {
    /// The bottom image row first: a positive `biHeight`, the DIB default and what Phantom
    /// software writes.
    BottomUp,
    /// The top row first: a negative `biHeight`.
    TopDown,
}

/// One gray image, rows top-down, as a tracker wants it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    /// Bits per sample as stored: 8 or 16, or 10 and 12 for packed images (unpacked here).
    pub bits: u8,
    /// `width * height` samples, row after row from the top.
    pub pixels: Vec<u16>,
}

impl Image {
    /// Row `y` (0 at the top).
    pub fn row(&self, y: u32) -> &[u16] {
        let w = self.width as usize;
        &self.pixels[y as usize * w..(y as usize + 1) * w]
    }

    pub fn pixel(&self, x: u32, y: u32) -> u16 {
        self.row(y)[x as usize]
    }
}

/// Why a .cine file cannot be read, naming the structure and the offsets involved.
#[derive(Debug, thiserror::Error)]
pub enum CineError {
    #[error("cannot open {path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("I/O error reading {what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
    #[error("not a .cine file: the header type is \"{found}\", not \"CI\"")]
    BadMagic { found: String },
    #[error("truncated file: {what} needs bytes {start}..{end} but the file has {len}")]
    Truncated {
        what: String,
        start: u64,
        end: u64,
        len: u64,
    },
    #[error("{what} at offset {offset} lies past the end of the file ({len} bytes)")]
    OffsetOutOfRange { what: String, offset: u64, len: u64 },
    #[error("unsupported compression: {0}")]
    UnsupportedCompression(String),
    #[error(
        "unsupported bit depth: {0} bits per pixel (8- and 16-bit gray, and packed 10- and \
         12-bit gray, are read)"
    )]
    UnsupportedBitDepth(u16),
    #[error("unsupported CINEFILEHEADER version {0} (version 1 is read)")]
    UnsupportedVersion(u16),
    #[error("invalid {field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
    #[error("no frame {index}: the file holds {count}")]
    NoSuchFrame { index: usize, count: usize },
}
