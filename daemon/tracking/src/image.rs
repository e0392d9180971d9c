//! The gray image the tracker reads: owned samples, rows top-down, with their bit depth.

use kovacs_cine as cine;

/// A gray image: `width * height` samples, row after row from the top, each below
/// `2^bit_depth`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    width: usize,
    height: usize,
    bit_depth: u8,
    pixels: Vec<u16>,
}

/// Why samples do not make an image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    #[error("{len} samples for a {width}x{height} image")]
    Size {
        width: usize,
        height: usize,
        len: usize,
    },
    #[error("bit depth {0}: 1 to 16 bits per sample are read")]
    BitDepth(u8),
    #[error("sample {value} at ({x}, {y}) exceeds {bit_depth} bits")]
    Sample {
        value: u16,
        x: usize,
        y: usize,
        bit_depth: u8,
    },
    #[error("empty image ({width}x{height})")]
    Empty { width: usize, height: usize },
}

impl Image {
    /// Checks sizes and that every sample fits `bit_depth`.
    pub fn new(
        width: usize,
        height: usize,
        bit_depth: u8,
        pixels: Vec<u16>,
    ) -> Result<Self, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty { width, height });
        }
        if pixels.len() != width * height {
            return Err(ImageError::Size {
                width,
                height,
                len: pixels.len(),
            });
        }
        if !(1..=16).contains(&bit_depth) {
            return Err(ImageError::BitDepth(bit_depth));
        }
        if bit_depth < 16 {
            let max = (1u32 << bit_depth) - 1;
            if let Some(i) = pixels.iter().position(|&p| u32::from(p) > max) {
                return Err(ImageError::Sample {
                    value: pixels[i],
                    x: i % width,
                    y: i / width,
                    bit_depth,
                });
            }
        }
        Ok(Image {
            width,
            height,
            bit_depth,
            pixels,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn bit_depth(&self) -> u8 {
        self.bit_depth
    }

    pub fn pixels(&self) -> &[u16] {
        &self.pixels
    }

    /// Row `y` (0 at the top).
    pub fn row(&self, y: usize) -> &[u16] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }

    pub fn pixel(&self, x: usize, y: usize) -> u16 {
        self.pixels[y * self.width + x]
    }

    pub fn into_pixels(self) -> Vec<u16> {
        self.pixels
    }
}

/// The renderer's frames, for the unit tests; callers outside convert with [`Image::new`].
#[cfg(test)]
impl From<kovacs_sim::render::Image16> for Image {
    fn from(i: kovacs_sim::render::Image16) -> Self {
        Image {
            width: i.width,
            height: i.height,
            bit_depth: i.bit_depth,
            pixels: i.pixels,
        }
    }
}

impl TryFrom<cine::Image> for Image {
    type Error = ImageError;

    /// A .cine frame, at its stored depth (8 or 16 bits; a 12-bit sensor stores 16).
    fn try_from(i: cine::Image) -> Result<Self, ImageError> {
        Image::new(i.width as usize, i.height as usize, i.bits, i.pixels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuses_wrong_sizes_and_samples_past_the_bit_depth() {
        assert!(matches!(
            Image::new(2, 2, 8, vec![0; 3]),
            Err(ImageError::Size { len: 3, .. })
        ));
        assert!(matches!(
            Image::new(2, 1, 8, vec![0, 256]),
            Err(ImageError::Sample { x: 1, y: 0, .. })
        ));
        assert!(matches!(
            Image::new(1, 1, 17, vec![0]),
            Err(ImageError::BitDepth(17))
        ));
        let img = Image::new(2, 2, 12, vec![1, 2, 3, 4095]).unwrap();
        assert_eq!(img.row(1), &[3, 4095]);
        assert_eq!(img.pixel(0, 1), 3);
    }
}
