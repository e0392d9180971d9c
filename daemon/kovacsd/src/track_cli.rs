//! `kovacsd track`: locate (and link) spheres in PNG/TIFF frames or a .cine file and write
//! them as CSV.

use kovacs_tracking::csv::CsvWriter;
use kovacs_tracking::frames::{FrameError, FrameSource};
use kovacs_tracking::link::{LinkParams, Linker};
use kovacs_tracking::locate::{LocateError, LocateParams, Locator};
use std::path::PathBuf;

/// Locate spheres in frames (PNG/TIFF files, or one .cine file) and write
/// `frame,x,y[,particle]` in pixels (top-left pixel centre at (0, 0), x along columns).
#[derive(Debug, Clone, clap::Args)]
pub struct TrackArgs {
    /// The frames: PNG or TIFF files in order, or one .cine file.
    #[arg(required = true)]
    pub frames: Vec<PathBuf>,
    /// Feature diameter in px: odd, a little over a sphere's apparent size (11 for 9.5 px).
    #[arg(long)]
    pub diameter: i64,
    /// Least distance between features, px (diameter / 2 by default).
    #[arg(long)]
    pub separation: Option<f64>,
    /// Least integrated brightness above the background, counts.
    #[arg(long)]
    pub minmass: Option<f64>,
    /// Link features frame to frame and add a `particle` column.
    #[arg(long)]
    pub link: bool,
    /// Largest displacement between frames, px (with --link).
    #[arg(long)]
    pub search_range: Option<f64>,
    /// Threads per frame.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// The CSV file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// Why `track` failed, naming the flag or the file.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error("{flag}: {message}")]
    Flag { flag: &'static str, message: String },
    #[error(transparent)]
    Frames(#[from] FrameError),
    #[error("frame {frame}: {source}")]
    Locate { frame: usize, source: LocateError },
    #[error("cannot write {path}: {source}")]
    Out {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// What was tracked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackSummary {
    pub frames: usize,
    pub features: usize,
}

fn flag(flag: &'static str, message: String) -> TrackError {
    TrackError::Flag { flag, message }
}

/// Runs `kovacsd track`.
pub fn track(args: &TrackArgs) -> Result<TrackSummary, TrackError> {
    let d = args.diameter;
    if d < 3 || d % 2 == 0 {
        return Err(flag(
            "--diameter",
            format!("{d}: must be an odd number of pixels, at least 3"),
        ));
    }
    if let Some(s) = args.separation
        && !(s.is_finite() && s >= 0.0)
    {
        return Err(flag("--separation", format!("{s}: must be 0 or more")));
    }
    if let Some(m) = args.minmass
        && !m.is_finite()
    {
        return Err(flag("--minmass", format!("{m}: must be a number")));
    }
    if args.threads == 0 {
        return Err(flag("--threads", "must be at least 1".into()));
    }
    let mut linker = match (args.link, args.search_range) {
        (true, None) => return Err(flag("--link", "needs --search-range".into())),
        (false, Some(_)) => return Err(flag("--search-range", "needs --link".into())),
        (true, Some(r)) => Some(
            Linker::new(LinkParams {
                search_range: r,
                ..LinkParams::default()
            })
            .map_err(|e| flag("--search-range", e.message))?,
        ),
        (false, None) => None,
    };
    let mut locator = Locator::new(LocateParams {
        diameter: d as usize,
        separation: args.separation,
        minmass: args.minmass.unwrap_or(0.0),
        threads: args.threads,
        ..LocateParams::default()
    })
    .map_err(|e| match e {
        LocateError::Param { param, message } => flag(param, message),
        other => flag("--threads", other.to_string()),
    })?;
    let mut source = FrameSource::open(&args.frames)?;
    let out_err = |source| TrackError::Out {
        path: args.out.clone(),
        source,
    };
    let file = std::fs::File::create(&args.out).map_err(out_err)?;
    let mut csv =
        CsvWriter::new(std::io::BufWriter::new(file), linker.is_some()).map_err(out_err)?;
    let mut total = 0;
    let mut counter = crate::progress_cli::Counter::new("track: frames", source.len() as u64);
    for i in 0..source.len() {
        let img = source.frame(i)?;
        let features = locator
            .locate(&img)
            .map_err(|source| TrackError::Locate { frame: i, source })?;
        let ids = linker.as_mut().map(|l| {
            let pos: Vec<[f64; 2]> = features.iter().map(|f| [f.x, f.y]).collect();
            l.link(&pos).ids
        });
        csv.write_frame(i, &features, ids.as_deref())
            .map_err(out_err)?;
        total += features.len();
        tracing::debug!(frame = i, features = features.len(), "located");
        counter.set(i as u64 + 1);
    }
    drop(counter);
    csv.finish().map_err(out_err)?;
    tracing::info!(frames = source.len(), features = total, out = %args.out.display(), "tracked");
    Ok(TrackSummary {
        frames: source.len(),
        features: total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use kovacs_sim::render::{RenderConfig, Renderer};
    use kovacs_tracking::Image;
    use kovacs_tracking::frames::write_image;

    fn args(frames: Vec<PathBuf>, out: PathBuf) -> TrackArgs {
        TrackArgs {
            frames,
            diameter: 11,
            separation: None,
            minmass: None,
            link: true,
            search_range: Some(4.0),
            threads: 1,
            out,
        }
    }

    #[test]
    fn tracks_png_frames_into_csv_and_names_bad_input() {
        let dir = std::env::temp_dir().join(format!("kovacs-track-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let r = Renderer::new(RenderConfig {
            width: 64,
            height: 64,
            ..RenderConfig::default()
        })
        .unwrap();
        let mut frames = Vec::new();
        for t in 0..2 {
            let p = dir.join(format!("f{t}.png"));
            let img = r.render(&[20.0 + t as f64, 40.0], &[30.0, 35.5], t);
            let img = Image::new(img.width, img.height, img.bit_depth, img.pixels).unwrap();
            write_image(&p, &img).unwrap();
            frames.push(p);
        }
        let out = dir.join("out.csv");
        let s = track(&args(frames.clone(), out.clone())).unwrap();
        assert_eq!(
            s,
            TrackSummary {
                frames: 2,
                features: 4
            }
        );
        let csv = std::fs::read_to_string(&out).unwrap();
        let rows: Vec<Vec<f64>> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
            .collect();
        assert!(csv.starts_with("frame,x,y,particle\n"));
        let first = rows.iter().find(|r| r[0] == 0.0 && r[1] < 30.0).unwrap();
        let moved = rows.iter().find(|r| r[0] == 1.0 && r[1] < 30.0).unwrap();
        assert!(
            (first[1] - 20.0).abs() < 0.1 && (moved[1] - 21.0).abs() < 0.1,
            "{csv}"
        );
        assert_eq!(first[3], moved[3], "the same particle id");

        let mut a = args(frames.clone(), out.clone());
        a.diameter = 10;
        assert!(track(&a).unwrap_err().to_string().contains("--diameter"));
        let mut a = args(frames.clone(), out.clone());
        a.search_range = None;
        assert!(track(&a).unwrap_err().to_string().contains("--link"));
        let a = args(vec![dir.join("nope.png")], out.clone());
        assert!(track(&a).unwrap_err().to_string().contains("nope.png"));
        let a = args(frames, dir.join("no-such-dir").join("out.csv"));
        assert!(track(&a).unwrap_err().to_string().contains("out.csv"));
    }
}
