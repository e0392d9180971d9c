//! The writer's clips read by readers this project did not write: pycine and pims
//! (scripts/requirements-test.txt), through scripts/check_cine_readers.py. One small clip per
//! stored depth (8 and 16 bits, packed 10 and 12 bits), rows that end inside a packing group,
//! the full-scale value in every frame, and both the default levels and a Phantom's own (black
//! 64, white 4064 on 12 bits; 4 and 254 on 8). Beside each clip go the samples written and
//! the samples `read_frame_by_levels` gives, which the script compares with every pixel each
//! reader returns, and the header values it compares with each reader's.

use kovacs_cine::{CineFile, CineSpec, CineTime, CineWriter, Image};
use kovacs_rig::Hertz;
use std::path::{Path, PathBuf};
use std::process::Command;

fn python() -> Option<String> {
    match std::env::var("KOVACS_PYTHON") {
        Ok(p) => Some(p),
        Err(_) if std::env::var_os("CI").is_some() => {
            panic!("KOVACS_PYTHON is not set: run the tests through scripts/test")
        }
        Err(_) => {
            eprintln!("skipped pycine and pims: KOVACS_PYTHON not set (scripts/test sets it)");
            None
        }
    }
}

/// Samples below `2^bits` that differ in every pixel and frame, with 0, the full scale and
/// (for 12 bits on 16) values past the white level in every frame.
fn pattern(spec: &CineSpec, k: u32) -> Image {
    let top = 1u32 << spec.real_bits;
    let (w, h) = (spec.width, spec.height);
    let mut pixels: Vec<u16> = (0..h)
        .flat_map(|y| (0..w).map(move |x| ((x * 97 + y * 1031 + k * 389) % top) as u16))
        .collect();
    let n = pixels.len();
    pixels[k as usize % n] = (top - 1) as u16;
    pixels[(k as usize + 1) % n] = 0;
    pixels[(k as usize + 2) % n] = 64.min(top - 1) as u16;
    Image {
        width: w,
        height: h,
        bits: spec.bits,
        pixels,
    }
}

fn u16_dump(path: &Path, images: &[Image]) {
    let bytes: Vec<u8> = images
        .iter()
        .flat_map(|i| i.pixels.iter().flat_map(|p| p.to_le_bytes()))
        .collect();
    std::fs::write(path, bytes).unwrap();
}

/// Writes `name.cine`, its dumps and `name.json`; returns the JSON's path.
fn write_clip(dir: &Path, name: &str, spec: &CineSpec) -> PathBuf {
    let cine = dir.join(format!("{name}.cine"));
    // Jittered stamps, so that they can only come from the time-only block.
    let stamp = |k: u32| {
        spec.nominal_time(k)
            .offset(f64::from(k * k) * 3e-7)
            .unwrap()
    };
    let mut w = CineWriter::create(&cine, spec.clone()).unwrap();
    let written: Vec<Image> = (0..spec.frame_count).map(|k| pattern(spec, k)).collect();
    for (k, img) in (0..).zip(&written) {
        w.write_frame(img, stamp(k)).unwrap();
    }
    w.finish().unwrap();

    let mut c = CineFile::open(&cine).unwrap();
    let mut levels = Vec::new();
    for (k, img) in written.iter().enumerate() {
        assert_eq!(&c.read_frame(k).unwrap(), img, "{name} frame {k}");
        if let Ok(l) = c.read_frame_by_levels(k) {
            levels.push(l);
        }
    }
    let packed10 = spec.packed && spec.bits == 10;
    assert_eq!(
        levels.is_empty(),
        packed10,
        "{name}: levels mapped but for P10"
    );
    u16_dump(&dir.join(format!("{name}.stored.u16")), &written);
    if !packed10 {
        u16_dump(&dir.join(format!("{name}.levels.u16")), &levels);
    }
    let h = c.header();
    let times: Vec<String> = c
        .timestamps()
        .unwrap()
        .iter()
        .map(|t| format!("[{}, {}]", t.seconds, t.fractions))
        .collect();
    let json = format!(
        r#"{{
  "cine": "{name}.cine",
  "stored": "{name}.stored.u16",
  "levels": {levels},
  "width": {w},
  "height": {h_},
  "frames": {frames},
  "frame_rate": {fps},
  "trigger_seconds": {ts},
  "trigger_fractions": {tf},
  "times": [{times}],
  "black_level": {black},
  "white_level": {white},
  "real_bpp": {real},
  "sample_bits": {bits},
  "packed": {packed}
}}
"#,
        levels = if packed10 {
            "null".to_string()
        } else {
            format!("\"{name}.levels.u16\"")
        },
        w = h.width,
        h_ = h.height,
        frames = c.frame_count(),
        fps = h.setup.frame_rate,
        ts = h.trigger_time.seconds,
        tf = h.trigger_time.fractions,
        times = times.join(", "),
        black = h.setup.black_level.unwrap(),
        white = h.setup.white_level.unwrap(),
        real = h.setup.real_bpp.unwrap(),
        bits = h.sample_bits(),
        packed = h.is_packed(),
    );
    let path = dir.join(format!("{name}.json"));
    std::fs::write(&path, json).unwrap();
    path
}

fn clips() -> Vec<(&'static str, CineSpec)> {
    let base = |w, h, bits, fps: f64| CineSpec {
        frame_rate: Hertz::new(fps).unwrap(),
        first_image_no: -1,
        post_trigger: 3,
        trigger_time: CineTime::from_secs_f64(1_700_000_000.25).unwrap(),
        exposure_ns: 200_000,
        ..CineSpec::new(w, h, bits, 4)
    };
    vec![
        (
            "gray8",
            CineSpec {
                black_level: 4,
                white_level: Some(254),
                ..base(5, 3, 8, 1000.0)
            },
        ),
        ("gray16", base(7, 4, 16, 2000.0)),
        (
            "gray16_real12",
            CineSpec {
                real_bits: 12,
                black_level: 64,
                white_level: Some(4064),
                ..base(7, 4, 16, 2500.0)
            },
        ),
        ("p10", base(6, 2, 10, 4000.0).pack()),
        ("p12", base(5, 2, 12, 5000.0).pack()),
        (
            "p12_levels",
            CineSpec {
                black_level: 64,
                white_level: Some(4064),
                ..base(3, 4, 12, 10000.0).pack()
            },
        ),
    ]
}

#[test]
fn pycine_and_pims_read_every_depth_the_writer_writes() {
    let Some(python) = python() else { return };
    let dir = std::env::temp_dir().join(format!("kovacs-cine-third-party-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let jsons: Vec<PathBuf> = clips()
        .iter()
        .map(|(name, spec)| write_clip(&dir, name, spec))
        .collect();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/check_cine_readers.py");
    let out = Command::new(&python)
        .arg(&script)
        .args(&jsons)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    println!("{stdout}");
    assert!(
        out.status.success(),
        "check_cine_readers.py failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    // Every clip was checked by both readers.
    assert_eq!(
        stdout.matches(" checks, 0 failed").count(),
        jsons.len(),
        "{stdout}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
