//! Where frames come from: PNG or TIFF image sequences, a Phantom `.cine` file, or frames
//! already in memory (the renderer's).

use super::image::{Image, ImageError};
use kovacs_cine::{CineError, CineFile};
use std::path::{Path, PathBuf};

/// Why a frame cannot be had, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("cannot read image {path}: {source}")]
    Decode {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("cannot open {path}: {source}")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {found} image; 8- or 16-bit gray images are read")]
    Color { path: PathBuf, found: String },
    #[error("{path}: {source}")]
    Cine { path: PathBuf, source: CineError },
    #[error("{path}: {source}")]
    Image { path: PathBuf, source: ImageError },
    #[error("cannot write image {path}: {source}")]
    Encode {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("no frames given")]
    Empty,
    #[error("a .cine file is read alone: {0} comes with other frames")]
    CineWithOthers(PathBuf),
    #[error("no frame {index}: the source holds {count}")]
    NoSuchFrame { index: usize, count: usize },
}

/// A sequence of frames, read one at a time.
#[derive(Debug)]
pub enum FrameSource {
    /// PNG or TIFF files, one frame each, in the order given.
    Files(Vec<PathBuf>),
    /// The frames of one .cine file.
    Cine {
        path: PathBuf,
        file: Box<CineFile>,
    },
    Memory(Vec<Image>),
}

impl FrameSource {
    /// One `.cine` file, or image files (PNG, TIFF: by content, whatever the extension).
    pub fn open(paths: &[PathBuf]) -> Result<Self, FrameError> {
        let is_cine = |p: &Path| {
            p.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("cine"))
        };
        match paths {
            [] => Err(FrameError::Empty),
            [p] if is_cine(p) => Ok(FrameSource::Cine {
                path: p.clone(),
                file: Box::new(CineFile::open(p).map_err(|source| FrameError::Cine {
                    path: p.clone(),
                    source,
                })?),
            }),
            _ => {
                if let Some(p) = paths.iter().find(|p| is_cine(p)) {
                    return Err(FrameError::CineWithOthers(p.clone()));
                }
                if let Some(p) = paths.iter().find(|p| !p.is_file()) {
                    return Err(FrameError::Open {
                        path: p.clone(),
                        source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
                    });
                }
                Ok(FrameSource::Files(paths.to_vec()))
            }
        }
    }

    pub fn len(&self) -> usize {
        match self {
            FrameSource::Files(p) => p.len(),
            FrameSource::Cine { file, .. } => file.frame_count(),
            FrameSource::Memory(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frame `i`.
    pub fn frame(&mut self, i: usize) -> Result<Image, FrameError> {
        let count = self.len();
        if i >= count {
            return Err(FrameError::NoSuchFrame { index: i, count });
        }
        match self {
            FrameSource::Files(p) => read_image(&p[i]),
            FrameSource::Cine { path, file } => {
                let img = file.read_frame(i).map_err(|source| FrameError::Cine {
                    path: path.clone(),
                    source,
                })?;
                Image::try_from(img).map_err(|source| FrameError::Image {
                    path: path.clone(),
                    source,
                })
            }
            FrameSource::Memory(v) => Ok(v[i].clone()),
        }
    }
}

/// A gray PNG or TIFF, 8 or 16 bits per sample.
pub fn read_image(path: &Path) -> Result<Image, FrameError> {
    let decode = |source| FrameError::Decode {
        path: path.to_path_buf(),
        source,
    };
    let reader = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|source| FrameError::Open {
            path: path.to_path_buf(),
            source,
        })?;
    let img = reader.decode().map_err(decode)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (bits, pixels) = match img {
        image::DynamicImage::ImageLuma8(b) => {
            (8, b.into_raw().into_iter().map(u16::from).collect())
        }
        image::DynamicImage::ImageLuma16(b) => (16, b.into_raw()),
        other => {
            return Err(FrameError::Color {
                path: path.to_path_buf(),
                found: format!("{:?}", other.color()),
            });
        }
    };
    Image::new(w, h, bits, pixels).map_err(|source| FrameError::Image {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `img` as a gray PNG or TIFF (by the extension): 8-bit images as 8 bits, deeper
/// ones as 16.
pub fn write_image(path: &Path, img: &Image) -> Result<(), FrameError> {
    let (w, h) = (img.width() as u32, img.height() as u32);
    let encode = |source| FrameError::Encode {
        path: path.to_path_buf(),
        source,
    };
    if img.bit_depth() <= 8 {
        let px: Vec<u8> = img.pixels().iter().map(|&p| p as u8).collect();
        image::GrayImage::from_raw(w, h, px)
            .expect("sizes checked by Image")
            .save(path)
            .map_err(encode)
    } else {
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(w, h, img.pixels().to_vec())
            .expect("sizes checked by Image")
            .save(path)
            .map_err(encode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kovacs_cine::{CineSpec, CineWriter};

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("kovacs-frames-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn png_and_tiff_round_trip_at_8_and_16_bits() {
        let img16 = Image::new(5, 3, 16, (0..15).map(|i| i * 4000).collect()).unwrap();
        let img8 = Image::new(5, 3, 8, (0..15).map(|i| i * 17).collect()).unwrap();
        for (name, img) in [
            ("a.png", &img16),
            ("b.tif", &img16),
            ("c.png", &img8),
            ("d.tiff", &img8),
        ] {
            let p = tmp(name);
            write_image(&p, img).unwrap();
            assert_eq!(&read_image(&p).unwrap(), img, "{name}");
        }
        let mut src = FrameSource::open(&[tmp("a.png"), tmp("c.png")]).unwrap();
        assert_eq!(src.len(), 2);
        assert_eq!(src.frame(1).unwrap(), img8);
        assert!(matches!(
            src.frame(2),
            Err(FrameError::NoSuchFrame { index: 2, count: 2 })
        ));
    }

    #[test]
    fn bad_files_are_named() {
        let missing = tmp("missing.png");
        let e = FrameSource::open(std::slice::from_ref(&missing)).unwrap_err();
        assert!(e.to_string().contains("missing.png"), "{e}");
        let junk = tmp("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        let e = read_image(&junk).unwrap_err();
        assert!(e.to_string().contains("junk.png"), "{e}");
        let rgb = tmp("rgb.png");
        image::RgbImage::new(2, 2).save(&rgb).unwrap();
        let e = read_image(&rgb).unwrap_err();
        assert!(matches!(e, FrameError::Color { .. }), "{e}");
    }

    #[test]
    fn cine_frames_come_top_down_at_their_depth() {
        let p = tmp("clip.cine");
        let spec = CineSpec::new(4, 3, 16, 2);
        let mut w = CineWriter::create(&p, spec.clone()).unwrap();
        for k in 0..2u16 {
            let img = kovacs_cine::Image {
                width: 4,
                height: 3,
                bits: 16,
                pixels: (0..12).map(|i| i * 100 + k).collect(),
            };
            w.write_frame(&img, spec.nominal_time(u32::from(k)))
                .unwrap();
        }
        w.finish().unwrap();
        let mut src = FrameSource::open(std::slice::from_ref(&p)).unwrap();
        assert_eq!(src.len(), 2);
        let f = src.frame(1).unwrap();
        assert_eq!((f.width(), f.height(), f.bit_depth()), (4, 3, 16));
        assert_eq!(f.pixel(1, 0), 101);
        assert_eq!(f.pixel(0, 2), 801);
    }
}
