//! Reading .cine files frame by frame. Layout and scope: see the [module docs](super).

use super::config::PhantomConfig;
use super::layout::{annotation, bitmap, header, i32_at, setup, tagged, u16_at, u32_at};
use super::packing;
use super::{CineError, CineTime, Image, RowOrder};
use kovacs_rig::Hertz;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

/// The SETUP fields read. Those added after software version 551 are `None` in files whose
/// SETUP is too short to hold them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CineSetup {
    /// `Length`: bytes of this SETUP version; the tagged blocks follow it.
    pub length: u16,
    /// `FrameRate`, frames per second (`FrameRate16` in files that left it 0).
    pub frame_rate: u32,
    /// `PostTrigger`: the camera's post-trigger frame setting.
    pub post_trigger: u32,
    /// `TrigFrame`: 0, 1, 2 = internal, external, lock-to-IRIG sync.
    pub trig_frame: u8,
    /// `ImWidth`, `ImHeight`: the sensor window (the bitmap header's size is authoritative).
    pub im_width: u16,
    pub im_height: u16,
    /// `bFlipV`: a viewer flag, reported, not applied.
    pub flip_v: bool,
    /// `CFA`: 0 for a gray sensor.
    pub cfa: Option<u32>,
    /// `RealBPP`: significant bits per sample.
    pub real_bpp: Option<u32>,
    /// `ShutterNs`: exposure, nanoseconds.
    pub shutter_ns: Option<u32>,
    /// `BlackLevel`: the stored sample value of no light (64 on a Phantom's 12-bit raw clips).
    pub black_level: Option<i32>,
    /// `WhiteLevel`: the stored sample value of saturation (4064 on the same clips).
    pub white_level: Option<i32>,
}

/// The headers of a .cine file, decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CineHeader {
    pub compression: u16,
    pub version: u16,
    /// First image number recorded in camera and how many were (the file may hold fewer).
    pub first_movie_image: i32,
    pub total_image_count: u32,
    /// Number of the file's first image (0 = the trigger frame) and how many the file holds.
    pub first_image_no: i32,
    pub image_count: u32,
    pub off_image_header: u32,
    pub off_setup: u32,
    pub off_image_offsets: u32,
    pub trigger_time: CineTime,
    /// `biWidth`, `|biHeight|`, and the order the rows are stored in: the sign of `biHeight`
    /// for 8- and 16-bit images; top row first for packed ones whatever the sign (Phantom
    /// software stores them so under a positive `biHeight`, and pims and pycine read them so).
    pub width: u32,
    pub height: u32,
    pub row_order: RowOrder,
    /// `biBitCount`: 8 or 16; 16 for packed images too (the depth they unpack to).
    pub bit_count: u16,
    pub bi_compression: u32,
    pub bi_size_image: u32,
    pub setup: CineSetup,
}

impl CineHeader {
    /// Frames in the file before the trigger frame.
    pub fn pre_trigger_frames(&self) -> u32 {
        let before = -i64::from(self.first_image_no);
        before.clamp(0, i64::from(self.image_count)) as u32
    }

    /// Frames in the file from the trigger frame on.
    pub fn post_trigger_frames(&self) -> u32 {
        self.image_count - self.pre_trigger_frames()
    }

    /// Bits per sample as stored: 8 or 16, or 10 and 12 for `BI_PACKED` and `BI_PACKED_12L`.
    pub fn sample_bits(&self) -> u8 {
        sample_bits(self.bit_count, self.bi_compression)
    }

    /// Whether the samples are packed (10 or 12 bits, no padding between rows).
    pub fn is_packed(&self) -> bool {
        self.bi_compression != bitmap::BI_RGB
    }

    /// Bytes of pixel data per image: `biSizeImage` in a well-formed file.
    pub fn frame_bytes(&self) -> u64 {
        packing::packed_len(
            u64::from(self.width) * u64::from(self.height),
            self.sample_bits(),
        )
    }
}

/// An open .cine file. Holds the headers, image offsets and time stamps; frames are read on
/// demand with `Seek`.
#[derive(Debug)]
pub struct CineFile<R = BufReader<File>> {
    src: R,
    len: u64,
    header: CineHeader,
    offsets: Vec<u64>,
    timestamps: Option<Vec<CineTime>>,
    exposures: Option<Vec<f64>>,
}

impl CineFile<BufReader<File>> {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, CineError> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|source| CineError::Open {
            path: path.to_path_buf(),
            source,
        })?;
        CineFile::from_reader(BufReader::new(file))
    }
}

impl<R: Read + Seek> CineFile<R> {
    /// Reads and checks the headers of the .cine file in `src`.
    pub fn from_reader(mut src: R) -> Result<Self, CineError> {
        let len = src.seek(SeekFrom::End(0)).map_err(io("the file length"))?;
        let mut at = At { src: &mut src, len };
        let header = read_header(&mut at)?;
        let offsets = at
            .read(
                header.off_image_offsets.into(),
                header.image_count as usize * 8,
                "the image offsets",
            )?
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        let (timestamps, exposures) = read_tagged_blocks(&mut at, &header)?;
        Ok(CineFile {
            src,
            len,
            header,
            offsets,
            timestamps,
            exposures,
        })
    }

    pub fn header(&self) -> &CineHeader {
        &self.header
    }

    /// Images in the file.
    pub fn frame_count(&self) -> usize {
        self.offsets.len()
    }

    /// The recording's frame rate (`SETUP.FrameRate`).
    pub fn frame_rate(&self) -> Hertz {
        Hertz::new(f64::from(self.header.setup.frame_rate)).expect("checked non-zero at open")
    }

    /// Absolute time of each image (tagged block 1002), when the file has them.
    pub fn timestamps(&self) -> Option<&[CineTime]> {
        self.timestamps.as_deref()
    }

    /// Exposure of each image in seconds (tagged block 1003), when the file has them.
    pub fn exposures(&self) -> Option<&[f64]> {
        self.exposures.as_deref()
    }

    /// The image number of frame `i` of the file: 0 is the trigger frame.
    pub fn image_number(&self, i: usize) -> i64 {
        i64::from(self.header.first_image_no) + i as i64
    }

    /// Seconds from the trigger to frame `i`: from its time stamp when the file has them,
    /// else from its image number and the frame rate.
    pub fn frame_time(&self, i: usize) -> Option<f64> {
        if i >= self.frame_count() {
            return None;
        }
        Some(match &self.timestamps {
            Some(ts) => ts[i].secs_since(self.header.trigger_time),
            None => self.image_number(i) as f64 / f64::from(self.header.setup.frame_rate),
        })
    }

    /// The recording as camera settings: what the file holds around the trigger.
    pub fn recording(&self) -> PhantomConfig {
        PhantomConfig {
            pre_trigger_frames: self.header.pre_trigger_frames(),
            post_trigger_frames: self.header.post_trigger_frames(),
            fps: self.frame_rate(),
        }
    }

    /// Frame `i`, rows top-down whatever the stored order. Reads that frame's bytes only.
    pub fn read_frame(&mut self, i: usize) -> Result<Image, CineError> {
        let count = self.frame_count();
        let &start = self
            .offsets
            .get(i)
            .ok_or(CineError::NoSuchFrame { index: i, count })?;
        let h = &self.header;
        let mut at = At {
            src: &mut self.src,
            len: self.len,
        };
        let what = |part: &str| format!("image {i} {part}");
        let ann = u32_at(&at.read(start, 4, &what("annotation size"))?, 0);
        if ann < annotation::MIN_SIZE {
            return Err(CineError::Invalid {
                field: "AnnotationSize",
                message: format!("image {i} at offset {start}: {ann}, less than 8"),
            });
        }
        let size_at = start + u64::from(ann) - 4;
        let image_size = u32_at(&at.read(size_at, 4, &what("size"))?, 0);
        let need = h.frame_bytes();
        // Only a short size is refused: a P10 clip saved by Phantom software 800 (the
        // CineFiles.jl test data) holds its 20480 bytes per image under an ImageSize whose
        // high byte is not zero, and the next image starts right after those bytes.
        if u64::from(image_size) < need {
            return Err(CineError::Invalid {
                field: "ImageSize",
                message: format!(
                    "image {i}: {image_size} bytes, {need} needed for {}x{} at {} bits",
                    h.width,
                    h.height,
                    h.sample_bits()
                ),
            });
        }
        let raw = at.read(start + u64::from(ann), need as usize, &what("pixels"))?;
        Ok(decode(h, &raw))
    }

    /// How this file's samples map to the sensor's scale, from `BlackLevel`, `WhiteLevel` and
    /// `RealBPP`. A SETUP too old to hold the levels leaves black at 0 and white at the full
    /// scale. Packed 10-bit files are refused: their codes are not linear in light (pycine and
    /// CineFiles.jl put them through a 1024-entry linearisation table from Vision Research
    /// before applying fixed levels 64 and 4064), and that table is not part of this crate.
    pub fn levels(&self) -> Result<Levels, CineError> {
        let h = &self.header;
        if h.bi_compression == bitmap::BI_PACKED {
            return Err(CineError::UnsupportedCompression(
                "levels of packed 10-bit images (biCompression 256): their codes need the \
                 camera's linearisation table; read_frame returns the codes"
                    .into(),
            ));
        }
        let bits = match h.setup.real_bpp {
            Some(b @ 1..=16) => b as u8,
            _ => h.sample_bits(),
        };
        let black = h.setup.black_level.unwrap_or(0);
        let white = h.setup.white_level.unwrap_or((1 << bits) - 1);
        if white <= black {
            return Err(CineError::Invalid {
                field: "SETUP.WhiteLevel",
                message: format!("{white}, not above BlackLevel {black}"),
            });
        }
        Ok(Levels { black, white, bits })
    }

    /// Frame `i` as tracking should see it: black at 0 and saturation at the full scale of
    /// `RealBPP` bits, whatever offset and range the camera stored, so that thresholds and
    /// intensities mean the same in every clip. [`CineFile::read_frame`] keeps the samples as
    /// stored.
    pub fn read_frame_by_levels(&mut self, i: usize) -> Result<Image, CineError> {
        let levels = self.levels()?;
        let mut image = self.read_frame(i)?;
        levels.apply_in_place(&mut image);
        Ok(image)
    }

    /// The underlying reader back.
    pub fn into_inner(self) -> R {
        self.src
    }
}

/// Samples from stored bytes, rows turned top-down.
fn decode(h: &CineHeader, raw: &[u8]) -> Image {
    let n = h.width as usize * h.height as usize;
    let pixels: Vec<u16> = match h.sample_bits() {
        8 => raw.iter().map(|&b| u16::from(b)).collect(),
        16 => raw
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect(),
        bits => packing::unpack(raw, bits, n),
    };
    let pixels = match h.row_order {
        RowOrder::TopDown => pixels,
        RowOrder::BottomUp => pixels
            .chunks_exact(h.width as usize)
            .rev()
            .flatten()
            .copied()
            .collect(),
    };
    Image {
        width: h.width,
        height: h.height,
        bits: h.sample_bits(),
        pixels,
    }
}

/// Bits per stored sample for a `biBitCount` and `biCompression` already checked.
fn sample_bits(bit_count: u16, bi_compression: u32) -> u8 {
    match bi_compression {
        bitmap::BI_PACKED => 10,
        bitmap::BI_PACKED_12L => 12,
        _ => bit_count as u8,
    }
}

/// How stored samples map to the sensor's scale: `black` to 0, `white` to `2^bits - 1`,
/// clamped. The arithmetic is that of numpy's `interp` as pycine applies it (an f64 slope,
/// then truncation), so the values equal what pycine shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Levels {
    /// `BlackLevel`: the stored value that maps to 0.
    pub black: i32,
    /// `WhiteLevel`: the stored value that maps to the full scale.
    pub white: i32,
    /// The full scale's bits: `RealBPP`.
    pub bits: u8,
}

impl Levels {
    /// The full-scale value, `2^bits - 1`.
    pub fn full_scale(&self) -> u16 {
        ((1u32 << self.bits) - 1) as u16
    }

    pub fn map(&self, sample: u16) -> u16 {
        let (x, black, white) = (
            i64::from(sample),
            i64::from(self.black),
            i64::from(self.white),
        );
        let full = self.full_scale();
        if x <= black {
            0
        } else if x >= white {
            full
        } else {
            let slope = f64::from(full) / (white - black) as f64;
            (slope * (x - black) as f64) as u16
        }
    }

    /// `image` with every sample mapped, at the full scale's depth.
    pub fn apply(&self, image: &Image) -> Image {
        let mut out = image.clone();
        self.apply_in_place(&mut out);
        out
    }

    /// Every sample of `image` mapped where it lies, through a table of every stored value
    /// (at most 2^16 entries, 4096 for 12 bits): [`Levels::map`] per sample is a division and
    /// two conversions, a table look-up is one load.
    pub fn apply_in_place(&self, image: &mut Image) {
        let stored = 1usize << image.bits.min(16);
        let table: Vec<u16> = (0..stored).map(|v| self.map(v as u16)).collect();
        let top = stored - 1;
        for p in &mut image.pixels {
            *p = table[usize::from(*p).min(top)];
        }
        image.bits = self.bits;
    }
}

/// Bounds-checked reads at absolute offsets.
struct At<'a, R> {
    src: &'a mut R,
    len: u64,
}

impl<R: Read + Seek> At<'_, R> {
    fn read(&mut self, offset: u64, n: usize, what: &str) -> Result<Vec<u8>, CineError> {
        // Offset 0 of an empty file is a truncated file, not a bad offset.
        if n > 0 && offset > 0 && offset >= self.len {
            return Err(CineError::OffsetOutOfRange {
                what: what.to_string(),
                offset,
                len: self.len,
            });
        }
        let end = offset.saturating_add(n as u64);
        if end > self.len {
            return Err(CineError::Truncated {
                what: what.to_string(),
                start: offset,
                end,
                len: self.len,
            });
        }
        let mut buf = vec![0u8; n];
        self.src
            .seek(SeekFrom::Start(offset))
            .and_then(|_| self.src.read_exact(&mut buf))
            .map_err(io(what))?;
        Ok(buf)
    }
}

fn io(what: &str) -> impl FnOnce(std::io::Error) -> CineError + '_ {
    move |source| CineError::Io {
        what: what.to_string(),
        source,
    }
}

fn read_header<R: Read + Seek>(at: &mut At<'_, R>) -> Result<CineHeader, CineError> {
    if at.len >= 2 {
        let magic = at.read(0, 2, "the file type")?;
        if magic != header::MAGIC {
            return Err(CineError::BadMagic {
                found: magic.escape_ascii().to_string(),
            });
        }
    }
    let b = at.read(0, header::SIZE, "CINEFILEHEADER")?;
    let version = u16_at(&b, header::VERSION);
    if version != header::VERSION_1 {
        return Err(CineError::UnsupportedVersion(version));
    }
    let headersize = u16_at(&b, header::HEADERSIZE);
    if usize::from(headersize) < header::SIZE {
        return Err(CineError::Invalid {
            field: "Headersize",
            message: format!("{headersize}, less than the 44 bytes of CINEFILEHEADER"),
        });
    }
    let compression = u16_at(&b, header::COMPRESSION);
    match compression {
        0 => {}
        1 => {
            return Err(CineError::UnsupportedCompression(
                "JPEG (Compression 1)".into(),
            ));
        }
        2 => {
            return Err(CineError::UnsupportedCompression(
                "raw color sensor data (Compression 2)".into(),
            ));
        }
        n => {
            return Err(CineError::UnsupportedCompression(format!(
                "Compression {n}"
            )));
        }
    }
    let off_image_header = u32_at(&b, header::OFF_IMAGE_HEADER);
    let off_setup = u32_at(&b, header::OFF_SETUP);
    let bi = at.read(off_image_header.into(), bitmap::SIZE, "BITMAPINFOHEADER")?;
    let bi_width = i32_at(&bi, bitmap::BI_WIDTH);
    let bi_height = i32_at(&bi, bitmap::BI_HEIGHT);
    let bit_count = u16_at(&bi, bitmap::BI_BIT_COUNT);
    let bi_compression = u32_at(&bi, bitmap::BI_COMPRESSION);
    if bi_width <= 0 {
        return Err(CineError::Invalid {
            field: "biWidth",
            message: format!("{bi_width}, not a positive width"),
        });
    }
    if bi_height == 0 || bi_height == i32::MIN {
        return Err(CineError::Invalid {
            field: "biHeight",
            message: format!("{bi_height}, not an image height"),
        });
    }
    match bi_compression {
        bitmap::BI_RGB if !matches!(bit_count, 8 | 16) => {
            return Err(CineError::UnsupportedBitDepth(bit_count));
        }
        bitmap::BI_RGB => {}
        bitmap::BI_PACKED | bitmap::BI_PACKED_12L if bit_count != bitmap::PACKED_BIT_COUNT => {
            return Err(CineError::UnsupportedCompression(format!(
                "biCompression {bi_compression} (packed) with biBitCount {bit_count}: \
                 Phantom software writes packed images with biBitCount 16"
            )));
        }
        bitmap::BI_PACKED | bitmap::BI_PACKED_12L => {}
        n => {
            return Err(CineError::UnsupportedCompression(format!(
                "biCompression {n} (256 and 1024, packed 10 and 12 bits, are read)"
            )));
        }
    }
    let width = bi_width as u32;
    let height = bi_height.unsigned_abs();
    let bi_size_image = u32_at(&bi, bitmap::BI_SIZE_IMAGE);
    let bits = sample_bits(bit_count, bi_compression);
    let need = packing::packed_len(u64::from(width) * u64::from(height), bits);
    // Zero is the DIB's "not given" for uncompressed images; a packed size must be stated.
    let unstated = bi_size_image == 0 && bi_compression == bitmap::BI_RGB;
    if u64::from(bi_size_image) != need && !unstated {
        return Err(CineError::Invalid {
            field: "biSizeImage",
            message: format!(
                "{bi_size_image} bytes, but {width}x{height} samples of {bits} bits take {need}"
            ),
        });
    }
    Ok(CineHeader {
        compression,
        version,
        first_movie_image: i32_at(&b, header::FIRST_MOVIE_IMAGE),
        total_image_count: u32_at(&b, header::TOTAL_IMAGE_COUNT),
        first_image_no: i32_at(&b, header::FIRST_IMAGE_NO),
        image_count: u32_at(&b, header::IMAGE_COUNT),
        off_image_header,
        off_setup,
        off_image_offsets: u32_at(&b, header::OFF_IMAGE_OFFSETS),
        trigger_time: CineTime {
            fractions: u32_at(&b, header::TRIGGER_TIME),
            seconds: u32_at(&b, header::TRIGGER_TIME + 4),
        },
        width,
        height,
        row_order: if bi_height > 0 && bi_compression == bitmap::BI_RGB {
            RowOrder::BottomUp
        } else {
            RowOrder::TopDown
        },
        bit_count,
        bi_compression,
        bi_size_image,
        setup: read_setup(at, off_setup.into())?,
    })
}

fn read_setup<R: Read + Seek>(at: &mut At<'_, R>, off: u64) -> Result<CineSetup, CineError> {
    let head = at.read(off, setup::MIN_LENGTH, "SETUP")?;
    if head[setup::MARK..setup::MARK + 2] != setup::MARK_BYTES {
        return Err(CineError::Invalid {
            field: "SETUP.Mark",
            message: format!(
                "\"{}\", not \"ST\" (is OffSetup right?)",
                head[setup::MARK..setup::MARK + 2].escape_ascii()
            ),
        });
    }
    let length = u16_at(&head, setup::LENGTH);
    if usize::from(length) < setup::MIN_LENGTH {
        return Err(CineError::Invalid {
            field: "SETUP.Length",
            message: format!(
                "{length}, shorter than the {} bytes read",
                setup::MIN_LENGTH
            ),
        });
    }
    let s = at.read(off, length.into(), "SETUP")?;
    let field = |at: usize| (at + 4 <= s.len()).then(|| u32_at(&s, at));
    let signed = |at: usize| field(at).map(|v| v as i32);
    let frame_rate = match u32_at(&s, setup::FRAME_RATE) {
        0 => u32::from(u16_at(&s, setup::FRAME_RATE_16)),
        r => r,
    };
    if frame_rate == 0 {
        return Err(CineError::Invalid {
            field: "SETUP.FrameRate",
            message: "0 frames per second".into(),
        });
    }
    Ok(CineSetup {
        length,
        frame_rate,
        post_trigger: match u32_at(&s, setup::POST_TRIGGER) {
            0 => u32::from(u16_at(&s, setup::POST_TRIGGER_16)),
            p => p,
        },
        trig_frame: s[setup::TRIG_FRAME],
        im_width: u16_at(&s, setup::IM_WIDTH),
        im_height: u16_at(&s, setup::IM_HEIGHT),
        flip_v: u32_at(&s, setup::FLIP_V) != 0,
        cfa: field(setup::CFA),
        real_bpp: field(setup::REAL_BPP),
        shutter_ns: field(setup::SHUTTER_NS),
        black_level: signed(setup::BLACK_LEVEL),
        white_level: signed(setup::WHITE_LEVEL),
    })
}

type TimeBlocks = (Option<Vec<CineTime>>, Option<Vec<f64>>);

/// Walks the tagged blocks between the SETUP and the image offsets, keeping 1002 and 1003.
fn read_tagged_blocks<R: Read + Seek>(
    at: &mut At<'_, R>,
    h: &CineHeader,
) -> Result<TimeBlocks, CineError> {
    let (mut times, mut exposures) = (None, None);
    let end = u64::from(h.off_image_offsets);
    let mut pos = u64::from(h.off_setup) + u64::from(h.setup.length);
    let n = h.image_count as usize;
    while pos + tagged::HEADER as u64 <= end {
        let b = at.read(pos, tagged::HEADER, "a tagged block header")?;
        let size = u64::from(u32_at(&b, 0));
        let kind = u16_at(&b, 4);
        if size < tagged::HEADER as u64 || pos + size > end {
            return Err(CineError::Invalid {
                field: "tagged block BlockSize",
                message: format!(
                    "block {kind} at offset {pos}: size {size} does not fit between 8 and the \
                     image offsets at {end}"
                ),
            });
        }
        let data_len = (size - tagged::HEADER as u64) as usize;
        let expect = |per: usize, name: &str| {
            if data_len == n * per {
                Ok(())
            } else {
                Err(CineError::Invalid {
                    field: "tagged block BlockSize",
                    message: format!(
                        "{name} block {kind}: {data_len} bytes of data for {n} images"
                    ),
                })
            }
        };
        match kind {
            tagged::TIME_ONLY => {
                expect(8, "time-only")?;
                let d = at.read(pos + tagged::HEADER as u64, data_len, "the time-only block")?;
                times = Some(
                    d.chunks_exact(8)
                        .map(|c| CineTime {
                            fractions: u32_at(c, 0),
                            seconds: u32_at(c, 4),
                        })
                        .collect(),
                );
            }
            tagged::EXPOSURE_ONLY => {
                expect(4, "exposure-only")?;
                let d = at.read(pos + tagged::HEADER as u64, data_len, "the exposure block")?;
                exposures = Some(
                    d.chunks_exact(4)
                        .map(|c| f64::from(u32_at(c, 0)) / 4_294_967_296.0)
                        .collect(),
                );
            }
            _ => {}
        }
        pos += size;
    }
    Ok((times, exposures))
}
