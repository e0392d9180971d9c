//! Every stored depth the Phantom VEO's software saves: 8 and 16 bits, and packed 10 bits
//! (`BI_PACKED`) and 12 bits (`BI_PACKED_12L`). Round trips at the full-scale value and at
//! widths whose rows end inside a packing group; packed bytes built by hand from what pims and
//! pycine decode them to; the size fields refused when they disagree with the pixels; the black
//! and white levels; and frames streaming out as they are written.

use kovacs_cine::layout::{bitmap, header, setup, tagged};
use kovacs_cine::{
    CineError, CineFile, CineSpec, CineTime, CineWriter, Image, Levels, RowOrder, WriteError,
};
use std::cell::RefCell;
use std::io::{Cursor, Seek, SeekFrom, Write};
use std::rc::Rc;

/// A pattern that differs in every pixel, row and frame, with 0 and the full-scale value in
/// every frame.
fn pattern(width: u32, height: u32, bits: u8, k: u32) -> Image {
    let top = 1u32 << bits;
    let mut pixels: Vec<u16> = (0..height)
        .flat_map(|y| (0..width).map(move |x| ((x * 7 + y * 131 + k * 1009) % top) as u16))
        .collect();
    let n = pixels.len();
    pixels[(k as usize + 1) % n] = (top - 1) as u16;
    pixels[(k as usize + 2) % n] = 0;
    Image {
        width,
        height,
        bits,
        pixels,
    }
}

fn spec(width: u32, height: u32, bits: u8, frames: u32) -> CineSpec {
    let s = CineSpec {
        trigger_time: CineTime::from_secs_f64(1_700_000_000.25).unwrap(),
        ..CineSpec::new(width, height, bits, frames)
    };
    if matches!(bits, 10 | 12) { s.pack() } else { s }
}

fn clip(spec: &CineSpec) -> Vec<u8> {
    let mut w = CineWriter::new(Cursor::new(Vec::new()), spec.clone()).unwrap();
    for k in 0..spec.frame_count {
        let img = pattern(spec.width, spec.height, spec.bits, k);
        w.write_frame(&img, spec.nominal_time(k)).unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn open(bytes: Vec<u8>) -> Result<CineFile<Cursor<Vec<u8>>>, CineError> {
    CineFile::from_reader(Cursor::new(bytes))
}

fn get_u16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn get_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
}

fn set_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

fn image_offset(b: &[u8], i: usize) -> usize {
    let at = get_u32(b, header::OFF_IMAGE_OFFSETS) as usize + 8 * i;
    u64::from_le_bytes(b[at..at + 8].try_into().unwrap()) as usize
}

const BI: usize = header::SIZE;
const SETUP: usize = header::SIZE + bitmap::SIZE;

/// (bits, width, height): odd widths; packed rows of 6 and 5 samples end inside a 4-sample
/// group, rows of 3 and 5 inside a 2-sample group.
const SHAPES: [(u8, u32, u32); 8] = [
    (8, 5, 3),
    (16, 7, 3),
    (10, 4, 3),
    (10, 6, 2),
    (10, 5, 4),
    (12, 2, 3),
    (12, 3, 2),
    (12, 5, 2),
];

#[test]
fn every_depth_round_trips_at_full_scale_and_odd_widths() {
    for (bits, w, h) in SHAPES {
        let spec = spec(w, h, bits, 3);
        let bytes = clip(&spec);
        let mut c = open(bytes.clone()).unwrap();
        let hd = c.header().clone();
        let packed_bytes = (u64::from(w * h) * u64::from(bits)).div_ceil(8);
        let what = format!("{bits}-bit {w}x{h}");
        assert_eq!(hd.sample_bits(), bits, "{what}");
        assert_eq!(hd.is_packed(), bits % 8 != 0, "{what}");
        assert_eq!(hd.frame_bytes(), packed_bytes, "{what}");
        assert_eq!(u64::from(hd.bi_size_image), packed_bytes, "{what}");
        let (bit_count, compression, row_order) = match bits {
            10 => (16, 256, RowOrder::TopDown),
            12 => (16, 1024, RowOrder::TopDown),
            b => (u16::from(b), 0, RowOrder::BottomUp),
        };
        assert_eq!(
            (hd.bit_count, hd.bi_compression, hd.row_order),
            (bit_count, compression, row_order),
            "{what}"
        );
        // Positive, as Phantom software writes packed clips too.
        assert_eq!(get_u32(&bytes, BI + bitmap::BI_HEIGHT) as i32, h as i32);
        // Each image is its two size fields and exactly the packed bytes.
        let step = image_offset(&bytes, 1) - image_offset(&bytes, 0);
        assert_eq!(step as u64, 8 + packed_bytes, "{what}");
        let at = image_offset(&bytes, 0);
        assert_eq!(
            u64::from(get_u32(&bytes, at + 4)),
            packed_bytes,
            "ImageSize"
        );
        for k in 0..3 {
            let img = c.read_frame(k).unwrap();
            assert_eq!(img, pattern(w, h, bits, k as u32), "{what} frame {k}");
            let max = ((1u32 << bits) - 1) as u16;
            assert!(img.pixels.contains(&max) && img.pixels.contains(&0));
        }
    }
}

#[test]
fn unpacked_depths_still_read_in_both_row_orders() {
    for bits in [8u8, 16] {
        let s = CineSpec {
            row_order: RowOrder::TopDown,
            ..spec(5, 3, bits, 2)
        };
        let mut c = open(clip(&s)).unwrap();
        assert_eq!(c.header().row_order, RowOrder::TopDown);
        assert_eq!(c.read_frame(1).unwrap(), pattern(5, 3, bits, 1));
    }
}

/// Packed bytes and the values pims 0.7 (`_ten2sixteen`, `_twelve2sixteen`) and pycine-lite
/// 0.4.0 (`unpack_10bit`, `unpack_12bit`) both decode them to, row after row from the top.
const P10_BYTES: [u8; 15] = [
    0x12, 0x34, 0x56, 0x78, 0x9A, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x80, 0x20, 0x08, 0x02, 0x01,
];
const P10_VALUES: [u16; 12] = [
    72, 837, 414, 154, 1023, 1023, 1023, 1023, 512, 512, 512, 513,
];
const P12_BYTES: [u8; 12] = [
    0x12, 0x34, 0x56, 0xFF, 0xFF, 0xFF, 0xAB, 0xCD, 0xEF, 0x00, 0x10, 0x01,
];
const P12_VALUES: [u16; 8] = [291, 1110, 4095, 4095, 2748, 3567, 1, 1];

#[test]
fn hand_packed_bytes_decode_to_what_pims_and_pycine_read() {
    // 6x2 and 4x2: the first row of the 10-bit image ends in the middle of the second group.
    for (bits, w, h, raw, values) in [
        (10u8, 6u32, 2u32, &P10_BYTES[..], &P10_VALUES[..]),
        (12, 4, 2, &P12_BYTES[..], &P12_VALUES[..]),
    ] {
        let blank = Image {
            width: w,
            height: h,
            bits,
            pixels: vec![0; (w * h) as usize],
        };
        let s = spec(w, h, bits, 1);
        let mut wr = CineWriter::new(Cursor::new(Vec::new()), s).unwrap();
        wr.write_frame(&blank, CineTime::default()).unwrap();
        let mut bytes = wr.finish().unwrap().into_inner();
        let at = image_offset(&bytes, 0) + 8;
        assert!(bytes[at..at + raw.len()].iter().all(|&b| b == 0));
        bytes[at..at + raw.len()].copy_from_slice(raw);
        let img = open(bytes).unwrap().read_frame(0).unwrap();
        assert_eq!(img.pixels, values, "{bits}-bit");
        assert_eq!(img.pixel(w - 1, 0), values[w as usize - 1]);
        assert_eq!(img.pixel(0, 1), values[w as usize]);

        // And the writer packs those values into those bytes.
        let s = spec(w, h, bits, 1);
        let mut wr = CineWriter::new(Cursor::new(Vec::new()), s).unwrap();
        let img = Image {
            pixels: values.to_vec(),
            ..blank
        };
        wr.write_frame(&img, CineTime::default()).unwrap();
        let bytes = wr.finish().unwrap().into_inner();
        let at = image_offset(&bytes, 0) + 8;
        assert_eq!(&bytes[at..at + raw.len()], raw, "{bits}-bit written");
        assert_eq!(bytes.len(), at + raw.len(), "nothing after the pixels");
    }
}

fn field_of(e: CineError) -> &'static str {
    match e {
        CineError::Invalid { field, .. } => field,
        other => panic!("expected Invalid, got {other}"),
    }
}

#[test]
fn a_bi_size_image_that_is_not_the_packed_size_is_refused() {
    for (bits, w, h) in [(10u8, 4u32, 3u32), (12, 3, 2), (16, 7, 3), (8, 5, 3)] {
        let good = clip(&spec(w, h, bits, 1));
        let need = get_u32(&good, BI + bitmap::BI_SIZE_IMAGE);
        // What 16-bit samples would take, and one byte off either way.
        let unpacked = w * h * 2;
        for wrong in [need - 1, need + 1, unpacked] {
            if wrong == need {
                continue;
            }
            let mut b = good.clone();
            set_u32(&mut b, BI + bitmap::BI_SIZE_IMAGE, wrong);
            let e = open(b).unwrap_err();
            assert!(e.to_string().contains(&wrong.to_string()), "{e}");
            assert_eq!(field_of(e), "biSizeImage", "{bits}-bit, {wrong}");
        }
        // Zero is "not stated" for uncompressed images only.
        let mut b = good.clone();
        set_u32(&mut b, BI + bitmap::BI_SIZE_IMAGE, 0);
        match bits {
            8 | 16 => assert!(open(b).is_ok()),
            _ => assert_eq!(field_of(open(b).unwrap_err()), "biSizeImage"),
        }
    }
}

#[test]
fn a_short_image_size_is_refused_and_a_long_one_read() {
    let good = clip(&spec(4, 3, 10, 1));
    let at = image_offset(&good, 0) + 4;
    let mut b = good.clone();
    set_u32(&mut b, at, 14);
    let e = open(b).unwrap().read_frame(0).unwrap_err();
    assert!(e.to_string().contains("15 needed"), "{e}");
    assert_eq!(field_of(e), "ImageSize");
    // As in a P10 clip Phantom software 800 saved: the high byte is not zero.
    let mut b = good;
    set_u32(&mut b, at, 0xE400_000F);
    assert_eq!(
        open(b).unwrap().read_frame(0).unwrap(),
        pattern(4, 3, 10, 0)
    );
}

#[test]
fn packed_with_the_wrong_bit_count_or_an_unknown_compression_is_named() {
    let good = clip(&spec(4, 3, 12, 1));
    let mut b = good.clone();
    b[BI + bitmap::BI_BIT_COUNT] = 12;
    let e = open(b).unwrap_err();
    assert!(
        matches!(&e, CineError::UnsupportedCompression(m) if m.contains("biBitCount 12")),
        "{e}"
    );
    let mut b = good;
    set_u32(&mut b, BI + bitmap::BI_COMPRESSION, 512);
    let e = open(b).unwrap_err();
    assert!(
        matches!(&e, CineError::UnsupportedCompression(m) if m.contains("512")),
        "{e}"
    );
}

#[test]
fn the_writer_states_levels_version_and_block_chain_as_phantom_files_do() {
    for (bits, white) in [(8u8, 255), (10, 1023), (12, 4095), (16, 65535)] {
        let s = spec(4, 2, bits, 2);
        let b = clip(&s);
        assert_eq!(get_u32(&b, SETUP + setup::BLACK_LEVEL), 0);
        assert_eq!(get_u32(&b, SETUP + setup::WHITE_LEVEL), white);
        assert_eq!(get_u32(&b, SETUP + setup::REAL_BPP), u32::from(bits));
        assert_eq!(get_u32(&b, SETUP + setup::SOFTWARE_VERSION), 702);
        let c = open(b.clone()).unwrap();
        assert_eq!(
            (c.header().setup.black_level, c.header().setup.white_level),
            (Some(0), Some(white as i32))
        );
        // Reserved is 1 where another block follows, 0 in the last.
        let first = SETUP + setup::WRITTEN_LENGTH;
        let second = first + get_u32(&b, first) as usize;
        assert_eq!(get_u16(&b, first + 4), tagged::TIME_ONLY);
        assert_eq!(get_u16(&b, first + tagged::RESERVED), 1);
        assert_eq!(get_u16(&b, second + 4), tagged::EXPOSURE_ONLY);
        assert_eq!(get_u16(&b, second + tagged::RESERVED), 0);
    }
    // The white level follows RealBPP unless given.
    let s = CineSpec {
        real_bits: 12,
        ..spec(4, 2, 16, 1)
    };
    assert_eq!(
        get_u32(&clip(&s), SETUP + setup::WHITE_LEVEL),
        4095,
        "12 significant bits on 16"
    );
}

#[test]
fn levels_map_black_to_zero_and_white_to_the_full_scale_of_real_bpp() {
    // A Phantom's 12-bit clip: black at 64, saturation at 4064.
    let s = CineSpec {
        real_bits: 12,
        black_level: 64,
        white_level: Some(4064),
        ..spec(6, 1, 16, 1)
    };
    let img = Image {
        width: 6,
        height: 1,
        bits: 16,
        pixels: vec![0, 64, 65, 2064, 4064, 65535],
    };
    let mut w = CineWriter::new(Cursor::new(Vec::new()), s).unwrap();
    w.write_frame(&img, CineTime::default()).unwrap();
    let mut c = open(w.finish().unwrap().into_inner()).unwrap();
    let levels = c.levels().unwrap();
    assert_eq!(
        levels,
        Levels {
            black: 64,
            white: 4064,
            bits: 12
        }
    );
    assert_eq!(
        c.read_frame(0).unwrap(),
        img,
        "read_frame keeps the samples"
    );
    let mapped = c.read_frame_by_levels(0).unwrap();
    assert_eq!(mapped.bits, 12);
    // numpy.interp(x, [64, 4064], [0, 4095]).astype(uint16): 4095 / 4000 = 1.02375, so 1
    // above black is 1.02 (1), 2000 above it 2047.5 (2047).
    assert_eq!(mapped.pixels, [0, 0, 1, 2047, 4095, 4095]);

    // Defaults are the identity, in every depth but packed 10-bit.
    for (bits, w, h) in SHAPES {
        let mut c = open(clip(&spec(w, h, bits, 2))).unwrap();
        if bits == 10 {
            let e = c.read_frame_by_levels(1).unwrap_err();
            assert!(
                matches!(&e, CineError::UnsupportedCompression(m) if m.contains("linearisation")),
                "{e}"
            );
            continue;
        }
        assert_eq!(c.read_frame_by_levels(1).unwrap(), c.read_frame(1).unwrap());
    }
}

#[test]
fn the_levels_table_maps_every_stored_value_as_map_does() {
    let levels = Levels {
        black: 64,
        white: 4064,
        bits: 12,
    };
    for bits in [8u8, 12, 16] {
        let n = 1u32 << bits;
        let img = Image {
            width: 256,
            height: n / 256,
            bits,
            pixels: (0..n).map(|v| v as u16).collect(),
        };
        let mapped = levels.apply(&img);
        assert_eq!(mapped.bits, 12);
        for (v, m) in img.pixels.iter().zip(&mapped.pixels) {
            assert_eq!(*m, levels.map(*v), "{bits}-bit sample {v}");
        }
    }
}

#[test]
fn levels_that_do_not_span_a_range_are_refused() {
    let s = CineSpec {
        black_level: 100,
        white_level: Some(100),
        ..spec(4, 2, 12, 1)
    };
    let e = CineWriter::new(Cursor::new(Vec::new()), s).unwrap_err();
    assert!(
        matches!(e, WriteError::Spec(ref m) if m.contains("WhiteLevel")),
        "{e}"
    );
    let mut b = clip(&spec(4, 2, 12, 1));
    set_u32(&mut b, SETUP + setup::WHITE_LEVEL, 0);
    let mut c = open(b).unwrap();
    assert_eq!(c.header().setup.white_level, Some(0));
    assert!(c.read_frame(0).is_ok());
    assert_eq!(
        field_of(c.read_frame_by_levels(0).unwrap_err()),
        "SETUP.WhiteLevel"
    );
}

#[test]
fn the_writer_refuses_what_no_reader_can_unpack() {
    let refused = |s: CineSpec| match CineWriter::new(Cursor::new(Vec::new()), s) {
        Err(WriteError::Spec(m)) => m,
        other => panic!("expected a Spec error, got {other:?}"),
    };
    // 15 samples: not whole groups of 4; 9 samples: not whole pairs.
    assert!(refused(spec(5, 3, 10, 1)).contains("groups of 4"));
    assert!(refused(spec(3, 3, 12, 1)).contains("groups of 2"));
    assert!(refused(CineSpec::new(4, 2, 12, 1)).contains("packed"));
    assert!(refused(CineSpec::new(4, 2, 16, 1).pack()).contains("16-bit"));
    let bottom_up = CineSpec {
        row_order: RowOrder::BottomUp,
        ..spec(4, 2, 10, 1)
    };
    assert!(refused(bottom_up).contains("top row first"));

    let mut w = CineWriter::new(Cursor::new(Vec::new()), spec(4, 2, 10, 1)).unwrap();
    let mut hot = pattern(4, 2, 10, 0);
    hot.pixels[3] = 1024;
    let e = w.write_frame(&hot, CineTime::default()).unwrap_err();
    assert!(e.to_string().contains("1024"), "{e}");
    let mut as_16 = pattern(4, 2, 10, 0);
    as_16.bits = 16;
    let e = w.write_frame(&as_16, CineTime::default()).unwrap_err();
    assert!(matches!(e, WriteError::Frame { index: 0, .. }), "{e}");
}

/// An output whose bytes the test can see while the writer holds it.
#[derive(Clone, Default)]
struct Shared(Rc<RefCell<Cursor<Vec<u8>>>>);

impl Write for Shared {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Seek for Shared {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.0.borrow_mut().seek(pos)
    }
}

#[test]
fn each_frame_reaches_the_output_when_it_is_written() {
    for (bits, w, h) in [
        (8u8, 64u32, 48u32),
        (16, 64, 48),
        (10, 64, 48),
        (12, 64, 48),
    ] {
        let frames = 20;
        let s = spec(w, h, bits, frames);
        let out = Shared::default();
        let mut wr = CineWriter::new(out.clone(), s.clone()).unwrap();
        let before = out.0.borrow().get_ref().len();
        let per_frame = 8 + (u64::from(w * h) * u64::from(bits)).div_ceil(8) as usize;
        for k in 0..frames {
            // Each frame is made, written and dropped: the writer borrows it only.
            wr.write_frame(&pattern(w, h, bits, k), s.nominal_time(k))
                .unwrap();
            let len = out.0.borrow().get_ref().len();
            assert_eq!(
                len,
                before + (k as usize + 1) * per_frame,
                "{bits}-bit frame {k}"
            );
        }
        wr.finish().unwrap();
        let bytes = out.0.borrow().get_ref().clone();
        let mut c = open(bytes).unwrap();
        assert_eq!(c.frame_count(), frames as usize);
        assert_eq!(c.read_frame(19).unwrap(), pattern(w, h, bits, 19));
        assert_eq!(c.timestamps().unwrap()[7], s.nominal_time(7));
    }
}
