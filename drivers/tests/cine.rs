//! The .cine reader on files the writer produces (8 and 16 bit, both row orders, time
//! stamps), and on hand-corrupted copies of them, each refused with an error naming what is
//! wrong.

use kovacs_drivers::Hertz;
use kovacs_drivers::cine::layout::{bitmap, header, setup, tagged};
use kovacs_drivers::cine::{
    CineError, CineFile, CineSpec, CineTime, CineWriter, Image, PhantomConfig, RowOrder, WriteError,
};
use std::cell::Cell;
use std::io::{Cursor, Read, Seek, SeekFrom};
use std::rc::Rc;

/// A test pattern that differs in every pixel, row and frame, so a swapped row, a wrong stride
/// or a wrong frame shows.
fn pattern(width: u32, height: u32, bits: u8, k: u32) -> Image {
    let max = if bits == 8 { 256 } else { 65536 };
    let pixels = (0..height)
        .flat_map(|y| (0..width).map(move |x| ((x * 7 + y * 131 + k * 1009) % max) as u16))
        .collect();
    Image {
        width,
        height,
        bits,
        pixels,
    }
}

/// A clip in memory, with each frame's time stamp `time(k)`.
fn clip(spec: &CineSpec, time: impl Fn(u32) -> CineTime) -> Vec<u8> {
    let mut w = CineWriter::new(Cursor::new(Vec::new()), spec.clone()).unwrap();
    for k in 0..spec.frame_count {
        w.write_frame(&pattern(spec.width, spec.height, spec.bits, k), time(k))
            .unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn small(bits: u8, order: RowOrder) -> CineSpec {
    CineSpec {
        row_order: order,
        trigger_time: CineTime::from_secs_f64(1_700_000_000.25).unwrap(),
        ..CineSpec::new(7, 5, bits, 4)
    }
}

fn open(bytes: Vec<u8>) -> Result<CineFile<Cursor<Vec<u8>>>, CineError> {
    CineFile::from_reader(Cursor::new(bytes))
}

fn get_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

fn set_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

fn set_u16(b: &mut [u8], at: usize, v: u16) {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn an_8_bit_bottom_up_recording_reads_back_through_a_file() {
    let camera = PhantomConfig {
        pre_trigger_frames: 3,
        post_trigger_frames: 5,
        fps: Hertz::new(1000.0).unwrap(),
    };
    let spec = CineSpec {
        trigger_time: CineTime::from_secs_f64(1_700_000_000.25).unwrap(),
        ..CineSpec::recording(&camera, 7, 5, 8).unwrap()
    };
    let path = std::env::temp_dir().join(format!("kovacs-cine-test-{}.cine", std::process::id()));
    let mut w = CineWriter::create(&path, spec.clone()).unwrap();
    for k in 0..spec.frame_count {
        w.write_frame(&pattern(7, 5, 8, k), spec.nominal_time(k))
            .unwrap();
    }
    w.finish().unwrap();
    let mut cine = CineFile::open(&path).unwrap();
    std::fs::remove_file(&path).unwrap();

    assert_eq!(cine.frame_count(), 8);
    assert_eq!(cine.frame_rate().value(), 1000.0);
    assert_eq!(cine.recording(), camera);
    let h = cine.header().clone();
    assert_eq!((h.width, h.height, h.bit_count), (7, 5, 8));
    assert_eq!(h.row_order, RowOrder::BottomUp);
    assert_eq!((h.first_image_no, h.image_count), (-3, 8));
    assert_eq!(h.setup.post_trigger, 5);
    assert_eq!(h.setup.real_bpp, Some(8));
    assert_eq!(h.setup.shutter_ns, Some(500_000));
    assert_eq!(h.trigger_time, spec.trigger_time);
    assert_eq!(cine.image_number(0), -3);
    for k in 0..8 {
        let t = cine.frame_time(k).unwrap();
        assert!((t - (k as f64 - 3.0) * 1e-3).abs() < 1e-9, "frame {k}: {t}");
        assert_eq!(
            cine.read_frame(k).unwrap(),
            pattern(7, 5, 8, k as u32),
            "frame {k}"
        );
    }
    let exposures = cine.exposures().unwrap();
    assert!(exposures.iter().all(|e| (e - 500e-6).abs() < 1e-9));
    assert!(matches!(
        cine.read_frame(8),
        Err(CineError::NoSuchFrame { index: 8, count: 8 })
    ));
}

#[test]
fn a_16_bit_top_down_clip_keeps_its_irregular_time_stamps() {
    let spec = CineSpec {
        real_bits: 12,
        ..small(16, RowOrder::TopDown)
    };
    let t0 = spec.trigger_time;
    // Jittered, so that they can only come from the time-only block.
    let stamp = |k: u32| {
        t0.offset(f64::from(k) * 1e-3 + f64::from(k * k) * 3e-7)
            .unwrap()
    };
    let mut cine = open(clip(&spec, stamp)).unwrap();
    assert_eq!(cine.header().row_order, RowOrder::TopDown);
    assert_eq!(cine.header().setup.real_bpp, Some(12));
    let ts = cine.timestamps().unwrap().to_vec();
    assert_eq!(ts.len(), 4);
    for k in 0..4u32 {
        assert_eq!(ts[k as usize], stamp(k));
        let want = f64::from(k) * 1e-3 + f64::from(k * k) * 3e-7;
        let got = cine.frame_time(k as usize).unwrap();
        assert!((got - want).abs() < 1e-9, "frame {k}: {got} vs {want}");
        let img = cine.read_frame(k as usize).unwrap();
        assert_eq!(img, pattern(7, 5, 16, k));
        assert!(img.pixels.iter().any(|&p| p > 255), "16-bit values survive");
    }
}

#[test]
fn row_order_is_the_sign_of_bi_height_and_both_read_top_down() {
    for bits in [8u8, 16] {
        let up = clip(&small(bits, RowOrder::BottomUp), |_| CineTime::default());
        let down = clip(&small(bits, RowOrder::TopDown), |_| CineTime::default());
        let height = |b: &[u8]| get_u32(b, header::SIZE + bitmap::BI_HEIGHT) as i32;
        assert_eq!((height(&up), height(&down)), (5, -5));
        // The stored bytes of frame 0: bottom row first in one, top row first in the other.
        let first_row = |b: &[u8]| {
            let c = open(b.to_vec()).unwrap();
            let start = first_image_offset(b, &c) + 8;
            b[start..start + 7 * usize::from(bits / 8)].to_vec()
        };
        let img = pattern(7, 5, bits, 0);
        let row_bytes = |y: u32| -> Vec<u8> {
            img.row(y)
                .iter()
                .flat_map(|&p| {
                    if bits == 8 {
                        vec![p as u8]
                    } else {
                        p.to_le_bytes().to_vec()
                    }
                })
                .collect()
        };
        assert_eq!(first_row(&up), row_bytes(4));
        assert_eq!(first_row(&down), row_bytes(0));
        assert_eq!(open(up).unwrap().read_frame(0).unwrap(), img);
        assert_eq!(open(down).unwrap().read_frame(0).unwrap(), img);
    }
}

fn first_image_offset(b: &[u8], c: &CineFile<Cursor<Vec<u8>>>) -> usize {
    let at = c.header().off_image_offsets as usize;
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap()) as usize
}

#[test]
fn time_stamps_are_stored_as_fractions_then_seconds() {
    let half = CineTime::from_secs_f64(1_700_000_000.5).unwrap();
    assert_eq!((half.seconds, half.fractions), (1_700_000_000, 0x8000_0000));
    assert_eq!(half.offset(-0.5).unwrap().fractions, 0);
    assert_eq!(half.secs_since(half.offset(-0.25).unwrap()), 0.25);
    let spec = small(8, RowOrder::BottomUp);
    let bytes = clip(&spec, |k| half.offset(f64::from(k)).unwrap());
    let c = open(bytes.clone()).unwrap();
    let block = (c.header().off_setup + u32::from(c.header().setup.length)) as usize;
    assert_eq!(
        get_u32(&bytes, block),
        8 + 4 * 8,
        "BlockSize counts its header"
    );
    assert_eq!(
        u16::from_le_bytes([bytes[block + 4], bytes[block + 5]]),
        1002
    );
    assert_eq!(get_u32(&bytes, block + 8), 0x8000_0000, "fractions first");
    assert_eq!(get_u32(&bytes, block + 12), 1_700_000_000, "then seconds");
    assert_eq!(get_u32(&bytes, block + 8 + 8 + 4), 1_700_000_001);
}

#[test]
fn an_annotation_before_the_pixels_is_skipped() {
    let spec = CineSpec::new(3, 2, 16, 2);
    let mut w = CineWriter::new(Cursor::new(Vec::new()), spec).unwrap();
    w.write_frame_annotated(
        &pattern(3, 2, 16, 0),
        CineTime::default(),
        b"hello, annotation",
    )
    .unwrap();
    w.write_frame(&pattern(3, 2, 16, 1), CineTime::default())
        .unwrap();
    let mut c = open(w.finish().unwrap().into_inner()).unwrap();
    assert_eq!(c.read_frame(0).unwrap(), pattern(3, 2, 16, 0));
    assert_eq!(c.read_frame(1).unwrap(), pattern(3, 2, 16, 1));
}

/// Counts the bytes a reader hands out.
struct Counting<R> {
    inner: R,
    read: Rc<Cell<u64>>,
}

impl<R: Read> Read for Counting<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.read.set(self.read.get() + n as u64);
        Ok(n)
    }
}

impl<R: Seek> Seek for Counting<R> {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.inner.seek(pos)
    }
}

#[test]
fn opening_reads_the_headers_and_a_frame_reads_only_its_own_bytes() {
    let spec = CineSpec::new(64, 48, 16, 30);
    let bytes = clip(&spec, |_| CineTime::default());
    let total = bytes.len() as u64;
    let frame = 64 * 48 * 2;
    let read = Rc::new(Cell::new(0));
    let mut c = CineFile::from_reader(Counting {
        inner: Cursor::new(bytes),
        read: read.clone(),
    })
    .unwrap();
    let at_open = read.replace(0);
    // The headers (~8.1 KB: the SETUP's start, then all of it) and 20 bytes per frame of
    // offsets and time blocks; none of the ~190 KB of pixels.
    assert!(
        at_open <= 8_146 + 30 * 20,
        "open read {at_open} of {total} bytes"
    );
    c.read_frame(0).unwrap();
    assert_eq!(
        read.replace(0),
        frame + 8,
        "annotation size, image size, pixels"
    );
    c.read_frame(17).unwrap();
    assert_eq!(read.get(), frame + 8);
}

/// A valid two-frame 8-bit file to corrupt.
fn victim() -> Vec<u8> {
    clip(&CineSpec::new(4, 3, 8, 2), |_| CineTime::default())
}

fn refused(bytes: Vec<u8>) -> CineError {
    open(bytes).expect_err("a corrupt file must be refused")
}

#[test]
fn a_truncated_or_empty_file_names_the_header() {
    let e = refused(victim()[..20].to_vec());
    let header_cut = |e: &CineError| matches!(e, CineError::Truncated { what, end: 44, len: 20, .. } if what == "CINEFILEHEADER");
    assert!(header_cut(&e), "{e}");
    assert!(matches!(refused(Vec::new()), CineError::Truncated { .. }));
    let mut b = victim();
    b.truncate(header::SIZE + bitmap::SIZE + 100);
    let e = refused(b);
    assert!(
        matches!(&e, CineError::Truncated { what, .. } if what == "SETUP"),
        "{e}"
    );
}

#[test]
fn a_bad_magic_is_quoted() {
    let mut b = victim();
    b[..2].copy_from_slice(b"\x89P");
    let e = refused(b);
    assert!(
        matches!(&e, CineError::BadMagic { found } if found == r"\x89P"),
        "{e}"
    );
    assert!(e.to_string().contains("not a .cine file"));
}

#[test]
fn offsets_past_the_end_are_refused_naming_the_structure() {
    let len = victim().len() as u32;
    let mut b = victim();
    set_u32(&mut b, header::OFF_IMAGE_OFFSETS, len + 1000);
    let e = refused(b);
    let past = u64::from(len) + 1000;
    assert!(
        matches!(&e, CineError::OffsetOutOfRange { what, offset, .. }
            if what == "the image offsets" && *offset == past),
        "{e}"
    );
    let mut b = victim();
    set_u32(&mut b, header::OFF_IMAGE_HEADER, len);
    let e = refused(b);
    assert!(
        matches!(&e, CineError::OffsetOutOfRange { what, .. } if what == "BITMAPINFOHEADER"),
        "{e}"
    );
}

#[test]
fn an_image_offset_past_the_end_fails_that_frame_only() {
    let mut b = victim();
    let len = b.len() as u64;
    let at = get_u32(&b, header::OFF_IMAGE_OFFSETS) as usize + 8;
    b[at..at + 8].copy_from_slice(&(len + 64).to_le_bytes());
    let mut c = open(b).unwrap();
    assert!(c.read_frame(0).is_ok());
    let e = c.read_frame(1).unwrap_err();
    assert!(
        matches!(&e, CineError::OffsetOutOfRange { what, .. } if what.starts_with("image 1")),
        "{e}"
    );
}

#[test]
fn cut_off_pixels_are_truncated_naming_the_image() {
    let mut b = victim();
    b.truncate(b.len() - 5);
    let mut c = open(b).unwrap();
    assert!(c.read_frame(0).is_ok());
    let e = c.read_frame(1).unwrap_err();
    assert!(
        matches!(&e, CineError::Truncated { what, .. } if what == "image 1 pixels"),
        "{e}"
    );
}

#[test]
fn unsupported_depths_compressions_and_versions_are_named() {
    let mut b = victim();
    set_u16(&mut b, header::SIZE + bitmap::BI_BIT_COUNT, 12);
    assert!(matches!(refused(b), CineError::UnsupportedBitDepth(12)));
    let mut b = victim();
    set_u16(&mut b, header::SIZE + bitmap::BI_BIT_COUNT, 24);
    assert!(matches!(refused(b), CineError::UnsupportedBitDepth(24)));
    let mut b = victim();
    set_u16(&mut b, header::COMPRESSION, 1);
    let e = refused(b);
    assert!(
        matches!(&e, CineError::UnsupportedCompression(m) if m.contains("JPEG")),
        "{e}"
    );
    let mut b = victim();
    set_u16(&mut b, header::COMPRESSION, 2);
    assert!(matches!(refused(b), CineError::UnsupportedCompression(_)));
    let mut b = victim();
    set_u32(&mut b, header::SIZE + bitmap::BI_COMPRESSION, 256);
    let e = refused(b);
    assert!(
        matches!(&e, CineError::UnsupportedCompression(m) if m.contains("256")),
        "{e}"
    );
    let mut b = victim();
    set_u16(&mut b, header::VERSION, 0);
    assert!(matches!(refused(b), CineError::UnsupportedVersion(0)));
}

#[test]
fn inconsistent_structures_are_invalid_naming_the_field() {
    let field_of = |e: CineError| match e {
        CineError::Invalid { field, .. } => field,
        other => panic!("expected Invalid, got {other}"),
    };
    let off_setup = header::SIZE + bitmap::SIZE;
    let mut b = victim();
    b[off_setup + setup::MARK] = b'X';
    assert_eq!(field_of(refused(b)), "SETUP.Mark");
    let mut b = victim();
    set_u32(&mut b, off_setup + setup::FRAME_RATE, 0);
    set_u16(&mut b, off_setup + setup::FRAME_RATE_16, 0);
    assert_eq!(field_of(refused(b)), "SETUP.FrameRate");
    let mut b = victim();
    set_u32(&mut b, header::SIZE + bitmap::BI_WIDTH, 0);
    assert_eq!(field_of(refused(b)), "biWidth");
    let mut b = victim();
    set_u32(&mut b, off_setup + setup::WRITTEN_LENGTH, 3);
    assert_eq!(field_of(refused(b)), "tagged block BlockSize");
    let mut b = victim();
    set_u32(&mut b, off_setup + setup::WRITTEN_LENGTH, 1_000_000);
    assert_eq!(field_of(refused(b)), "tagged block BlockSize");

    let mut b = victim();
    let c = open(b.clone()).unwrap();
    let image = first_image_offset(&b, &c);
    set_u32(&mut b, image, 4);
    let e = open(b).unwrap().read_frame(0).unwrap_err();
    assert_eq!(field_of(e), "AnnotationSize");
}

#[test]
fn without_a_time_block_frame_times_come_from_image_numbers() {
    let spec = CineSpec {
        first_image_no: -2,
        frame_rate: Hertz::new(500.0).unwrap(),
        ..CineSpec::new(2, 2, 8, 4)
    };
    let mut b = clip(&spec, |_| CineTime::default());
    let block = header::SIZE + bitmap::SIZE + setup::WRITTEN_LENGTH;
    assert_eq!(
        u16::from_le_bytes([b[block + 4], b[block + 5]]),
        tagged::TIME_ONLY
    );
    set_u16(&mut b, block + 4, 9999);
    let c = open(b).unwrap();
    assert!(c.timestamps().is_none());
    assert_eq!(c.frame_time(0), Some(-0.004));
    assert_eq!(c.frame_time(3), Some(0.002));
    assert_eq!(c.frame_time(4), None);
}

#[test]
fn the_writer_refuses_what_it_cannot_write() {
    let spec = CineSpec::new(4, 3, 8, 2);
    let mut w = CineWriter::new(Cursor::new(Vec::new()), spec.clone()).unwrap();
    let e = w
        .write_frame(&pattern(3, 3, 8, 0), CineTime::default())
        .unwrap_err();
    assert!(matches!(e, WriteError::Frame { index: 0, .. }), "{e}");
    let mut hot = pattern(4, 3, 8, 0);
    hot.bits = 8;
    hot.pixels[5] = 300;
    let e = w.write_frame(&hot, CineTime::default()).unwrap_err();
    assert!(e.to_string().contains("300"), "{e}");
    w.write_frame(&pattern(4, 3, 8, 0), CineTime::default())
        .unwrap();
    let e = w.finish().unwrap_err();
    assert!(
        matches!(
            e,
            WriteError::Count {
                expected: 2,
                written: 1
            }
        ),
        "{e}"
    );
    let e = CineWriter::new(Cursor::new(Vec::new()), CineSpec::new(4, 3, 12, 2)).unwrap_err();
    assert!(matches!(e, WriteError::Spec(_)), "{e}");
}
