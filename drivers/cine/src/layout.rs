//! Byte offsets and sizes of the .cine structures, shared by the reader and the writer so the
//! two cannot disagree. All fields are little-endian and packed (no alignment padding). The
//! offsets are those of the Vision Research SDK header (see the [module docs](super)); the
//! SETUP ones were checked by summing the field sizes of the packed struct.

/// `CINEFILEHEADER`, 44 bytes at offset 0.
pub mod header {
    pub const SIZE: usize = 44;
    /// `Type`: the two bytes "CI".
    pub const TYPE: usize = 0;
    pub const HEADERSIZE: usize = 2;
    pub const COMPRESSION: usize = 4;
    pub const VERSION: usize = 6;
    pub const FIRST_MOVIE_IMAGE: usize = 8;
    pub const TOTAL_IMAGE_COUNT: usize = 12;
    pub const FIRST_IMAGE_NO: usize = 16;
    pub const IMAGE_COUNT: usize = 20;
    pub const OFF_IMAGE_HEADER: usize = 24;
    pub const OFF_SETUP: usize = 28;
    pub const OFF_IMAGE_OFFSETS: usize = 32;
    /// `TriggerTime`, a TIME64.
    pub const TRIGGER_TIME: usize = 36;
    pub const MAGIC: [u8; 2] = *b"CI";
    /// The version whose image offsets are 64 bit.
    pub const VERSION_1: u16 = 1;
}

/// `BITMAPINFOHEADER`, 40 bytes at `OffImageHeader`.
pub mod bitmap {
    pub const SIZE: usize = 40;
    pub const BI_SIZE: usize = 0;
    pub const BI_WIDTH: usize = 4;
    /// Positive: rows stored bottom-up (the DIB default); negative: top-down.
    pub const BI_HEIGHT: usize = 8;
    pub const BI_PLANES: usize = 12;
    pub const BI_BIT_COUNT: usize = 14;
    pub const BI_COMPRESSION: usize = 16;
    pub const BI_SIZE_IMAGE: usize = 20;
    /// `BI_RGB`: uncompressed.
    pub const BI_RGB: u32 = 0;
    /// `BI_PACKED`: 10-bit samples, 4 in 5 bytes, most significant bit first.
    pub const BI_PACKED: u32 = 256;
    /// `BI_PACKED_12L`: 12-bit linear samples, 2 in 3 bytes, most significant bit first.
    pub const BI_PACKED_12L: u32 = 1024;
    /// `biBitCount` of a packed image: the depth it unpacks to, as Phantom software writes it.
    pub const PACKED_BIT_COUNT: u16 = 16;
}

/// The fields of `SETUP` (at `OffSetup`) that are read or written.
pub mod setup {
    pub const FRAME_RATE_16: usize = 0;
    pub const POST_TRIGGER_16: usize = 4;
    /// u8; 0, 1, 2 = internal, external, lock to IRIG.
    pub const TRIG_FRAME: usize = 17;
    /// `DescriptionOld`, 121 bytes.
    pub const DESCRIPTION_OLD: usize = 19;
    /// `Mark`: the two bytes "ST".
    pub const MARK: usize = 140;
    /// `Length`: u16, size of this version of the SETUP.
    pub const LENGTH: usize = 142;
    pub const IM_WIDTH: usize = 737;
    pub const IM_HEIGHT: usize = 739;
    pub const FLIP_V: usize = 760;
    /// u32, frames per second.
    pub const FRAME_RATE: usize = 768;
    /// u32, frames recorded after the trigger.
    pub const POST_TRIGGER: usize = 780;
    /// u32, the software version whose SETUP layout the file holds (pims drops the fields a
    /// version did not have).
    pub const SOFTWARE_VERSION: usize = 800;
    pub const CFA: usize = 808;
    /// u32, significant bits per pixel (8 to 16; stored on 8 or 16).
    pub const REAL_BPP: usize = 896;
    pub const SHUTTER_NS: usize = 1568;
    /// i32, the sample value of black (software 691 on).
    pub const BLACK_LEVEL: usize = 5732;
    /// i32, the sample value of saturation (software 691 on).
    pub const WHITE_LEVEL: usize = 5736;
    /// The shortest SETUP that holds `FrameRate` and `PostTrigger` (software 551, 2001 on).
    pub const MIN_LENGTH: usize = 804;
    /// The SETUP up to `CineName` (software 702, 2011), what the writer produces.
    pub const WRITTEN_LENGTH: usize = 7240;
    /// The `SoftwareVersion` of that layout.
    pub const WRITTEN_SOFTWARE_VERSION: u32 = 702;
    pub const MARK_BYTES: [u8; 2] = *b"ST";
}

/// Tagged information blocks, between the SETUP and the image offsets: `BlockSize` (u32,
/// header included), `Type` (u16), `Reserved` (u16), data. Phantom files hold 1 in `Reserved`
/// where another block follows and 0 in the last; pims stops at the first 0.
pub mod tagged {
    pub const HEADER: usize = 8;
    /// Offset of `Reserved` in the block header.
    pub const RESERVED: usize = 6;
    /// One TIME64 per image in the file.
    pub const TIME_ONLY: u16 = 1002;
    /// One u32, 0.32 fixed-point seconds, per image in the file.
    pub const EXPOSURE_ONLY: u16 = 1003;
}

/// Each image: `AnnotationSize` (u32, counting itself and the `ImageSize` that ends the
/// annotation), the annotation bytes, `ImageSize` (u32), then the pixels.
pub mod annotation {
    /// `AnnotationSize` and `ImageSize` with nothing between.
    pub const MIN_SIZE: u32 = 8;
}

pub fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

pub fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

pub fn i32_at(b: &[u8], at: usize) -> i32 {
    u32_at(b, at) as i32
}

pub fn put_u16(b: &mut [u8], at: usize, v: u16) {
    b[at..at + 2].copy_from_slice(&v.to_le_bytes());
}

pub fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

pub fn put_i32(b: &mut [u8], at: usize, v: i32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}
