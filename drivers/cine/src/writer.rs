//! Writing .cine files in the layout the reader reads (and the Phantom software writes):
//! header, bitmap header, a full SETUP, the time-only and exposure-only blocks, the image
//! offsets, then the images. Public rather than test-only because the simulated rig will
//! render its frames through it, so that the tracking pipeline reads simulated and lab clips
//! the same way.
//!
//! The frame count is fixed up front ([`CineSpec::frame_count`]): the blocks sized by it come
//! before the images, and are filled in by [`CineWriter::finish`]. A writer dropped before
//! `finish` leaves a file with zero offsets and time stamps, which the reader refuses.
//!
//! Frames stream: each goes to the output as it is written and is not kept, so a clip of any
//! length takes one frame's bytes of memory plus 16 bytes per frame (its offset and time
//! stamp, written by `finish`).

use super::config::{PhantomConfig, PhantomConfigError};
use super::layout::{bitmap, header, put_i32, put_u16, put_u32, setup, tagged};
use super::packing;
use super::{CineTime, Image, RowOrder};
use kovacs_rig::Hertz;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::Path;

/// What the file will hold.
#[derive(Debug, Clone, PartialEq)]
pub struct CineSpec {
    pub width: u32,
    pub height: u32,
    /// Bits per stored sample: 8 or 16, or 10 or 12 when `packed`.
    pub bits: u8,
    /// Store the samples packed (`BI_PACKED` for 10 bits, `BI_PACKED_12L` for 12), as the
    /// Phantom software saves a 12-bit sensor's clips to save space. Set by
    /// [`CineSpec::pack`].
    pub packed: bool,
    /// Significant bits (`RealBPP`), at most `bits`: 12 for a 12-bit sensor stored on 16.
    pub real_bits: u32,
    /// `BlackLevel`: the sample value of no light. Readers that apply the levels (pycine,
    /// CineFiles.jl, this crate's [`crate::CineFile::read_frame_by_levels`]) map it to 0.
    pub black_level: i32,
    /// `WhiteLevel`: the sample value of saturation, mapped to `2^real_bits - 1`; `None`
    /// writes `2^real_bits - 1` itself, so the samples are shown as they are (a 0 here would
    /// show every pixel saturated). A Phantom's own 12-bit clips hold 64 and 4064.
    pub white_level: Option<i32>,
    /// Rows as stored: bottom-up (a positive `biHeight`) or top-down (negative) for 8 and 16
    /// bits; packed images are always top-down under a positive `biHeight`, as Phantom
    /// software writes them.
    pub row_order: RowOrder,
    /// Stored rounded to whole frames per second, as the camera does.
    pub frame_rate: Hertz,
    /// Image number of the first frame: minus the pre-trigger frames.
    pub first_image_no: i32,
    pub frame_count: u32,
    /// The camera's post-trigger setting (`SETUP.PostTrigger`).
    pub post_trigger: u32,
    /// Absolute time of the trigger.
    pub trigger_time: CineTime,
    /// Exposure of every frame, nanoseconds.
    pub exposure_ns: u32,
}

impl CineSpec {
    /// `frame_count` frames from the trigger on, bottom-up like the camera's, at 1000 fps,
    /// 500 us exposure, trigger at the epoch of TIME64.
    pub fn new(width: u32, height: u32, bits: u8, frame_count: u32) -> CineSpec {
        CineSpec {
            width,
            height,
            bits,
            packed: false,
            real_bits: u32::from(bits),
            black_level: 0,
            white_level: None,
            row_order: RowOrder::BottomUp,
            frame_rate: Hertz::new(1000.0).expect("1000 Hz is a frequency"),
            first_image_no: 0,
            frame_count,
            post_trigger: frame_count,
            trigger_time: CineTime::default(),
            exposure_ns: 500_000,
        }
    }

    /// The clip `camera` records, at the given size and depth.
    pub fn recording(
        camera: &PhantomConfig,
        width: u32,
        height: u32,
        bits: u8,
    ) -> Result<CineSpec, PhantomConfigError> {
        camera.validate()?;
        let pre = camera.pre_trigger_frames;
        let post = camera.post_trigger_frames;
        Ok(CineSpec {
            frame_rate: camera.fps,
            first_image_no: -(pre as i32),
            frame_count: pre + post,
            post_trigger: post,
            ..CineSpec::new(width, height, bits, pre + post)
        })
    }

    /// The same clip with its 10- or 12-bit samples packed, top row first.
    pub fn pack(self) -> CineSpec {
        CineSpec {
            packed: true,
            row_order: RowOrder::TopDown,
            ..self
        }
    }

    /// The `WhiteLevel` written: [`CineSpec::white_level`] or the full scale of `real_bits`.
    pub fn white_level_written(&self) -> i32 {
        self.white_level
            .unwrap_or_else(|| ((1u64 << self.real_bits.min(31)) - 1) as i32)
    }

    /// The nominal time stamp of frame `i`: the trigger time plus its image number over the
    /// frame rate.
    pub fn nominal_time(&self, i: u32) -> CineTime {
        let n = i64::from(self.first_image_no) + i64::from(i);
        self.trigger_time
            .offset(n as f64 / self.frame_rate.value())
            .unwrap_or_default()
    }

    fn samples(&self) -> u64 {
        u64::from(self.width) * u64::from(self.height)
    }

    fn frame_bytes(&self) -> u64 {
        packing::packed_len(self.samples(), self.bits)
    }

    fn bi_compression(&self) -> u32 {
        match (self.packed, self.bits) {
            (true, 10) => bitmap::BI_PACKED,
            (true, _) => bitmap::BI_PACKED_12L,
            (false, _) => bitmap::BI_RGB,
        }
    }
}

/// Why a file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cine write failed: {0}")]
    Io(#[from] io::Error),
    #[error("cannot write this clip: {0}")]
    Spec(String),
    #[error("frame {index}: {message}")]
    Frame { index: u32, message: String },
    #[error("{written} frames written, {expected} announced")]
    Count { expected: u32, written: u32 },
}

/// Writes one .cine file, frame by frame.
#[derive(Debug)]
pub struct CineWriter<W: Write + Seek> {
    out: W,
    spec: CineSpec,
    times_at: u64,
    offsets_at: u64,
    pos: u64,
    offsets: Vec<u64>,
    times: Vec<CineTime>,
}

impl CineWriter<BufWriter<File>> {
    pub fn create(path: impl AsRef<Path>, spec: CineSpec) -> Result<Self, WriteError> {
        CineWriter::new(BufWriter::new(File::create(path)?), spec)
    }
}

impl<W: Write + Seek> CineWriter<W> {
    /// Writes everything before the first image.
    pub fn new(mut out: W, spec: CineSpec) -> Result<Self, WriteError> {
        validate(&spec)?;
        let n = spec.frame_count as usize;
        let off_image_header = header::SIZE;
        let off_setup = off_image_header + bitmap::SIZE;
        let times_at = off_setup + setup::WRITTEN_LENGTH;
        let exposures_at = times_at + tagged::HEADER + 8 * n;
        let offsets_at = exposures_at + tagged::HEADER + 4 * n;
        let images_at = offsets_at + 8 * n;
        let off_image_offsets = u32::try_from(offsets_at)
            .map_err(|_| WriteError::Spec(format!("{n} frames: the header offsets overflow")))?;

        let mut b = vec![0u8; images_at];
        write_header(&mut b, &spec, off_setup, off_image_offsets);
        write_bitmap(&mut b[off_image_header..off_setup], &spec);
        write_setup(&mut b[off_setup..times_at], &spec);
        block_header(&mut b[times_at..], tagged::TIME_ONLY, 8 * n, true);
        block_header(&mut b[exposures_at..], tagged::EXPOSURE_ONLY, 4 * n, false);
        let exposure = ((f64::from(spec.exposure_ns) * 1e-9 * 4_294_967_296.0).round() as u64)
            .min(u64::from(u32::MAX)) as u32;
        for i in 0..n {
            put_u32(&mut b, exposures_at + tagged::HEADER + 4 * i, exposure);
        }
        out.seek(SeekFrom::Start(0))?;
        out.write_all(&b)?;
        Ok(CineWriter {
            out,
            spec,
            times_at: (times_at + tagged::HEADER) as u64,
            offsets_at: offsets_at as u64,
            pos: images_at as u64,
            offsets: Vec::with_capacity(n),
            times: Vec::with_capacity(n),
        })
    }

    /// Appends a frame (rows top-down, as [`Image`] holds them) stamped `time`.
    pub fn write_frame(&mut self, image: &Image, time: CineTime) -> Result<(), WriteError> {
        self.write_frame_annotated(image, time, &[])
    }

    /// Appends a frame with annotation bytes before its pixels (the reader skips them).
    pub fn write_frame_annotated(
        &mut self,
        image: &Image,
        time: CineTime,
        annotation: &[u8],
    ) -> Result<(), WriteError> {
        let index = self.offsets.len() as u32;
        let fail = |message: String| Err(WriteError::Frame { index, message });
        if index >= self.spec.frame_count {
            return fail(format!(
                "only {} frames were announced",
                self.spec.frame_count
            ));
        }
        let s = &self.spec;
        if (image.width, image.height, image.bits) != (s.width, s.height, s.bits) {
            return fail(format!(
                "{}x{} at {} bits, the clip is {}x{} at {} bits",
                image.width, image.height, image.bits, s.width, s.height, s.bits
            ));
        }
        if image.pixels.len() as u64 != u64::from(s.width) * u64::from(s.height) {
            return fail(format!(
                "{} samples for {}x{}",
                image.pixels.len(),
                s.width,
                s.height
            ));
        }
        let max = ((1u32 << s.bits) - 1) as u16;
        if let Some(p) = image.pixels.iter().find(|&&p| p > max) {
            return fail(format!("sample {p} does not fit in {} bits", s.bits));
        }
        let ann_size = u32::try_from(annotation.len() + 8)
            .map_err(|_| WriteError::Spec("annotation too long".into()))?;
        let mut bytes = Vec::with_capacity(ann_size as usize + s.frame_bytes() as usize);
        bytes.extend_from_slice(&ann_size.to_le_bytes());
        bytes.extend_from_slice(annotation);
        bytes.extend_from_slice(&(s.frame_bytes() as u32).to_le_bytes());
        let rows: Box<dyn Iterator<Item = &[u16]>> = match s.row_order {
            RowOrder::TopDown => Box::new(image.pixels.chunks_exact(s.width as usize)),
            RowOrder::BottomUp => Box::new(image.pixels.chunks_exact(s.width as usize).rev()),
        };
        let samples = rows.flatten().copied();
        match s.bits {
            8 => bytes.extend(samples.map(|p| p as u8)),
            16 => bytes.extend(samples.flat_map(u16::to_le_bytes)),
            bits => packing::pack(samples, bits, &mut bytes),
        }
        self.out.seek(SeekFrom::Start(self.pos))?;
        self.out.write_all(&bytes)?;
        self.offsets.push(self.pos);
        self.times.push(time);
        self.pos += bytes.len() as u64;
        Ok(())
    }

    pub fn frames_written(&self) -> u32 {
        self.offsets.len() as u32
    }

    /// Fills in the time stamps and image offsets; fails unless every announced frame was
    /// written.
    pub fn finish(mut self) -> Result<W, WriteError> {
        let written = self.frames_written();
        if written != self.spec.frame_count {
            return Err(WriteError::Count {
                expected: self.spec.frame_count,
                written,
            });
        }
        let mut times = Vec::with_capacity(self.times.len() * 8);
        for t in &self.times {
            times.extend_from_slice(&t.fractions.to_le_bytes());
            times.extend_from_slice(&t.seconds.to_le_bytes());
        }
        self.out.seek(SeekFrom::Start(self.times_at))?;
        self.out.write_all(&times)?;
        let offsets: Vec<u8> = self.offsets.iter().flat_map(|o| o.to_le_bytes()).collect();
        self.out.seek(SeekFrom::Start(self.offsets_at))?;
        self.out.write_all(&offsets)?;
        self.out.flush()?;
        Ok(self.out)
    }
}

fn validate(s: &CineSpec) -> Result<(), WriteError> {
    let fail = |m: String| Err(WriteError::Spec(m));
    match (s.packed, s.bits) {
        (false, 8 | 16) | (true, 10 | 12) => {}
        (false, 10 | 12) => {
            return fail(format!(
                "{}-bit samples are written packed (CineSpec::pack), or on 16 bits",
                s.bits
            ));
        }
        (false, b) => return fail(format!("{b} bits per sample (8 or 16 are written)")),
        (true, b) => return fail(format!("{b}-bit samples packed (10 or 12 are packed)")),
    }
    if s.packed {
        if s.row_order != RowOrder::TopDown {
            return fail(
                "packed images are stored top row first (Phantom software, pims and pycine \
                 know no other order)"
                    .into(),
            );
        }
        let group = packing::group(s.bits);
        if !s.samples().is_multiple_of(u64::from(group)) {
            return fail(format!(
                "{}x{}: packed {}-bit images hold whole groups of {group} samples (the \
                 packing runs across rows without padding, and no reader reads a partial \
                 group)",
                s.width, s.height, s.bits
            ));
        }
    }
    if s.real_bits == 0 || s.real_bits > u32::from(s.bits) {
        return fail(format!(
            "RealBPP {} with {}-bit samples",
            s.real_bits, s.bits
        ));
    }
    if s.width == 0 || s.height == 0 || s.width > i32::MAX as u32 || s.height > i32::MAX as u32 {
        return fail(format!("{}x{} is not an image size", s.width, s.height));
    }
    if s.frame_bytes() > u64::from(u32::MAX) {
        return fail("a frame larger than 4 GiB".into());
    }
    if s.frame_count == 0 {
        return fail("no frames".into());
    }
    if s.white_level_written() <= s.black_level {
        return fail(format!(
            "WhiteLevel {} not above BlackLevel {}",
            s.white_level_written(),
            s.black_level
        ));
    }
    let fps = s.frame_rate.value().round();
    if !(1.0..=f64::from(u32::MAX)).contains(&fps) {
        return fail(format!("{} fps is not a whole frame rate", s.frame_rate));
    }
    Ok(())
}

fn write_header(b: &mut [u8], s: &CineSpec, off_setup: usize, off_image_offsets: u32) {
    b[header::TYPE..header::TYPE + 2].copy_from_slice(&header::MAGIC);
    put_u16(b, header::HEADERSIZE, header::SIZE as u16);
    put_u16(b, header::COMPRESSION, 0);
    put_u16(b, header::VERSION, header::VERSION_1);
    put_i32(b, header::FIRST_MOVIE_IMAGE, s.first_image_no);
    put_u32(b, header::TOTAL_IMAGE_COUNT, s.frame_count);
    put_i32(b, header::FIRST_IMAGE_NO, s.first_image_no);
    put_u32(b, header::IMAGE_COUNT, s.frame_count);
    put_u32(b, header::OFF_IMAGE_HEADER, header::SIZE as u32);
    put_u32(b, header::OFF_SETUP, off_setup as u32);
    put_u32(b, header::OFF_IMAGE_OFFSETS, off_image_offsets);
    put_u32(b, header::TRIGGER_TIME, s.trigger_time.fractions);
    put_u32(b, header::TRIGGER_TIME + 4, s.trigger_time.seconds);
}

fn write_bitmap(b: &mut [u8], s: &CineSpec) {
    let height = s.height as i32;
    put_u32(b, bitmap::BI_SIZE, bitmap::SIZE as u32);
    put_i32(b, bitmap::BI_WIDTH, s.width as i32);
    put_i32(
        b,
        bitmap::BI_HEIGHT,
        match s.row_order {
            RowOrder::TopDown if !s.packed => -height,
            _ => height,
        },
    );
    put_u16(b, bitmap::BI_PLANES, 1);
    let bit_count = if s.packed {
        bitmap::PACKED_BIT_COUNT
    } else {
        u16::from(s.bits)
    };
    put_u16(b, bitmap::BI_BIT_COUNT, bit_count);
    put_u32(b, bitmap::BI_COMPRESSION, s.bi_compression());
    put_u32(b, bitmap::BI_SIZE_IMAGE, s.frame_bytes() as u32);
}

fn write_setup(b: &mut [u8], s: &CineSpec) {
    let fps = s.frame_rate.value().round() as u32;
    put_u16(b, setup::FRAME_RATE_16, fps.min(u32::from(u16::MAX)) as u16);
    put_u16(
        b,
        setup::POST_TRIGGER_16,
        s.post_trigger.min(u32::from(u16::MAX)) as u16,
    );
    let note = b"kovacs-rig CineWriter";
    b[setup::DESCRIPTION_OLD..setup::DESCRIPTION_OLD + note.len()].copy_from_slice(note);
    b[setup::MARK..setup::MARK + 2].copy_from_slice(&setup::MARK_BYTES);
    put_u16(b, setup::LENGTH, setup::WRITTEN_LENGTH as u16);
    put_u16(b, setup::IM_WIDTH, s.width.min(u32::from(u16::MAX)) as u16);
    put_u16(
        b,
        setup::IM_HEIGHT,
        s.height.min(u32::from(u16::MAX)) as u16,
    );
    put_u32(b, setup::FRAME_RATE, fps);
    put_u32(b, setup::POST_TRIGGER, s.post_trigger);
    put_u32(b, setup::SOFTWARE_VERSION, setup::WRITTEN_SOFTWARE_VERSION);
    put_u32(b, setup::CFA, 0);
    put_u32(b, setup::REAL_BPP, s.real_bits);
    put_u32(b, setup::SHUTTER_NS, s.exposure_ns);
    put_i32(b, setup::BLACK_LEVEL, s.black_level);
    put_i32(b, setup::WHITE_LEVEL, s.white_level_written());
}

/// `more`: another block follows (1 in `Reserved`, as Phantom files have it).
fn block_header(b: &mut [u8], kind: u16, data_len: usize, more: bool) {
    put_u32(b, 0, (tagged::HEADER + data_len) as u32);
    put_u16(b, 4, kind);
    put_u16(b, tagged::RESERVED, u16::from(more));
}
