//! Top-view camera frames rendered from particle positions, with the lab camera's noise, so
//! that the tracking code can be checked against known positions.
//!
//! Coordinates are pixels with the centre of the top-left pixel at (0, 0), x along columns
//! and y along rows (down). A sphere is drawn as a blob centred on its position: a bright disc
//! (the lit sphere seen through the lid, ~9.5 px across in the lab) or a Gaussian spot, blurred
//! by the optics, integrated over each pixel, on a flat background. Photon (shot) noise, read
//! noise and quantisation to 8, 12 or 16 bits follow. Everything is deterministic for a seed.
//!
//! Spheres that cross the image edge are drawn as partial blobs; with `wrap` they also appear
//! at the opposite edge, as in a periodic box that is exactly the image.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Poisson, StandardNormal};
use serde::{Deserialize, Serialize};

/// A gray image, rows top-down, `bit_depth` significant bits per sample.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image16 {
    pub width: usize,
    pub height: usize,
    /// 8, 12 or 16: samples lie in `0..2^bit_depth`.
    pub bit_depth: u8,
    /// `width * height` samples, row after row from the top.
    pub pixels: Vec<u16>,
}

impl Image16 {
    pub fn pixel(&self, x: usize, y: usize) -> u16 {
        self.pixels[y * self.width + x]
    }
}

/// The brightness profile of one sphere before blur.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Profile {
    /// A uniformly bright disc (the specular highlight of a sphere under diffuse light fills
    /// most of its outline).
    Disc { diameter_px: f64 },
    /// A Gaussian spot of standard deviation `sigma_px`.
    Gaussian { sigma_px: f64 },
}

/// How frames are rendered. The defaults look like the lab's Phantom frames of the layer:
/// 1024x1024, 9.5 px spheres, 12-bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RenderConfig {
    pub width: usize,
    pub height: usize,
    /// Metres per pixel, to place positions given in metres (a 2.38 mm sphere over 9.5 px).
    pub pixel_size_m: f64,
    pub profile: Profile,
    /// Standard deviation of the optical blur, px.
    pub blur_px: f64,
    /// Background level, counts.
    pub background: f64,
    /// Peak brightness of a sphere above the background, counts.
    pub amplitude: f64,
    /// Photo-electrons per count: shot noise has variance `signal / gain` in counts². 0 turns
    /// shot noise off.
    pub gain: f64,
    /// Read noise, counts rms.
    pub read_noise: f64,
    /// 8, 12 or 16; samples saturate at `2^bit_depth - 1`.
    pub bit_depth: u8,
    /// Draw blobs crossing an edge also at the opposite edge (a periodic box that is the image).
    pub wrap: bool,
}

impl Default for RenderConfig {
    fn default() -> Self {
        RenderConfig {
            width: 1024,
            height: 1024,
            pixel_size_m: 2.38252e-3 / 9.5,
            profile: Profile::Disc { diameter_px: 9.5 },
            blur_px: 0.8,
            background: 200.0,
            amplitude: 2000.0,
            gain: 4.0,
            read_noise: 3.0,
            bit_depth: 12,
            wrap: false,
        }
    }
}

/// Why a render configuration is refused, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("render config: invalid {field}: {message}")]
pub struct RenderConfigError {
    pub field: &'static str,
    pub message: String,
}

impl RenderConfig {
    pub fn validate(&self) -> Result<(), RenderConfigError> {
        let bad = |field, message: &str| {
            Err(RenderConfigError {
                field,
                message: message.to_string(),
            })
        };
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if self.width == 0 || self.height == 0 || self.width > 1 << 15 || self.height > 1 << 15 {
            return bad("width/height", "each must be 1 to 32768 px");
        }
        if !positive(self.pixel_size_m) {
            return bad("pixel_size_m", "must be positive");
        }
        match self.profile {
            Profile::Disc { diameter_px } if !positive(diameter_px) => {
                return bad("profile.diameter_px", "must be positive");
            }
            Profile::Gaussian { sigma_px } if !positive(sigma_px) => {
                return bad("profile.sigma_px", "must be positive");
            }
            _ => {}
        }
        if !non_negative(self.blur_px) {
            return bad("blur_px", "must be 0 or more");
        }
        if !non_negative(self.background) || !non_negative(self.amplitude) {
            return bad("background/amplitude", "must be 0 or more counts");
        }
        if !non_negative(self.gain) || !non_negative(self.read_noise) {
            return bad("gain/read_noise", "must be 0 or more");
        }
        if !matches!(self.bit_depth, 8 | 12 | 16) {
            return bad("bit_depth", "must be 8, 12 or 16");
        }
        Ok(())
    }

    /// Half-width of the square a blob is drawn in, px: past it the blob is below 1e-6 of its
    /// peak.
    fn reach(&self) -> f64 {
        let s = self.edge_sigma();
        match self.profile {
            Profile::Disc { diameter_px } => diameter_px / 2.0 + 5.0 * s,
            Profile::Gaussian { .. } => 5.3 * s,
        }
    }

    /// The width of the blob's edge: blur, pixel integration (a box of variance 1/12), and for
    /// a Gaussian its own width.
    fn edge_sigma(&self) -> f64 {
        let own = match self.profile {
            Profile::Disc { .. } => 0.0,
            Profile::Gaussian { sigma_px } => sigma_px * sigma_px,
        };
        (own + self.blur_px * self.blur_px + 1.0 / 12.0).sqrt()
    }
}

/// Renders frames with one configuration.
#[derive(Debug, Clone)]
pub struct Renderer {
    config: RenderConfig,
}

impl Renderer {
    pub fn new(config: RenderConfig) -> Result<Self, RenderConfigError> {
        config.validate()?;
        Ok(Renderer { config })
    }

    pub fn config(&self) -> &RenderConfig {
        &self.config
    }

    /// The noise-free expected counts (before quantisation) at each pixel, background included.
    pub fn expected(&self, xs_px: &[f64], ys_px: &[f64]) -> Vec<f32> {
        assert_eq!(xs_px.len(), ys_px.len(), "one y per x");
        let c = &self.config;
        let (w, h) = (c.width, c.height);
        let mut img = vec![c.background as f32; w * h];
        for (&x, &y) in xs_px.iter().zip(ys_px) {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            self.draw(&mut img, x, y);
            if c.wrap {
                let reach = c.reach();
                let (wf, hf) = (w as f64, h as f64);
                let dxs = [0.0, -wf, wf];
                let dys = [0.0, -hf, hf];
                for (i, &dx) in dxs.iter().enumerate() {
                    for (j, &dy) in dys.iter().enumerate() {
                        if i + j == 0 {
                            continue;
                        }
                        let (xi, yi) = (x + dx, y + dy);
                        if xi > -reach - 0.5
                            && xi < wf + reach
                            && yi > -reach - 0.5
                            && yi < hf + reach
                        {
                            self.draw(&mut img, xi, yi);
                        }
                    }
                }
            }
        }
        img
    }

    /// One frame: spheres at (`xs_px[i]`, `ys_px[i]`) (pixel coordinates; see the module docs),
    /// with noise drawn from `seed`.
    pub fn render(&self, xs_px: &[f64], ys_px: &[f64], seed: u64) -> Image16 {
        let expected = self.expected(xs_px, ys_px);
        self.noisy(&expected, seed)
    }

    /// One frame from positions in metres in a periodic box of `box_m` (lx, ly) whose origin
    /// is the image's top-left pixel centre; returns the frame and the positions in pixels it
    /// was drawn at (wrapped into the box), the truth to check a tracker against.
    pub fn render_m(
        &self,
        xs_m: &[f64],
        ys_m: &[f64],
        box_m: [f64; 2],
        seed: u64,
    ) -> (Image16, Vec<f64>, Vec<f64>) {
        let s = self.config.pixel_size_m;
        let xs: Vec<f64> = xs_m.iter().map(|&x| x.rem_euclid(box_m[0]) / s).collect();
        let ys: Vec<f64> = ys_m.iter().map(|&y| y.rem_euclid(box_m[1]) / s).collect();
        (self.render(&xs, &ys, seed), xs, ys)
    }

    /// Adds one blob to `img`.
    fn draw(&self, img: &mut [f32], x0: f64, y0: f64) {
        let c = &self.config;
        let reach = c.reach();
        let (w, h) = (c.width as i64, c.height as i64);
        let xa = ((x0 - reach).ceil() as i64).max(0);
        let xb = ((x0 + reach).floor() as i64).min(w - 1);
        let ya = ((y0 - reach).ceil() as i64).max(0);
        let yb = ((y0 + reach).floor() as i64).min(h - 1);
        if xa > xb || ya > yb {
            return;
        }
        let s = c.edge_sigma();
        let amp = c.amplitude;
        let rim = match c.profile {
            Profile::Disc { diameter_px } => {
                (diameter_px * diameter_px / 4.0 - s * s).max(0.0).sqrt()
            }
            Profile::Gaussian { .. } => 0.0,
        };
        for py in ya..=yb {
            let dy = py as f64 - y0;
            let row = &mut img[(py * w) as usize..((py + 1) * w) as usize];
            for px in xa..=xb {
                let dx = px as f64 - x0;
                let r2 = dx * dx + dy * dy;
                let v = match c.profile {
                    Profile::Disc { .. } => {
                        // A disc convolved with a Gaussian, to first order in the edge width
                        // over the radius: an erfc step at the rim, whose radius keeps the
                        // disc's area.
                        0.5 * erfc((r2.sqrt() - rim) / (std::f64::consts::SQRT_2 * s))
                    }
                    Profile::Gaussian { .. } => (-r2 / (2.0 * s * s)).exp(),
                };
                row[px as usize] += (amp * v) as f32;
            }
        }
    }

    /// Shot noise, read noise and quantisation of `expected` counts.
    pub fn noisy(&self, expected: &[f32], seed: u64) -> Image16 {
        let c = &self.config;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let max = ((1u32 << c.bit_depth) - 1) as f64;
        let pixels = expected
            .iter()
            .map(|&e| {
                let e = f64::from(e).max(0.0);
                let mut v = e;
                if c.gain > 0.0 {
                    let photons = e * c.gain;
                    v = if photons < 50.0 {
                        // Exact Poisson where it differs from its normal approximation.
                        if photons > 0.0 {
                            Poisson::new(photons)
                                .map(|p| p.sample(&mut rng))
                                .unwrap_or(0.0)
                                / c.gain
                        } else {
                            0.0
                        }
                    } else {
                        let z: f64 = rng.sample(StandardNormal);
                        e + z * (photons.sqrt() / c.gain)
                    };
                }
                if c.read_noise > 0.0 {
                    let z: f64 = rng.sample(StandardNormal);
                    v += z * c.read_noise;
                }
                v.round().clamp(0.0, max) as u16
            })
            .collect();
        Image16 {
            width: c.width,
            height: c.height,
            bit_depth: c.bit_depth,
            pixels,
        }
    }
}

/// The complementary error function, to 1.2e-7 (Numerical Recipes' `erfcc`, a Chebyshev fit).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Where random non-overlapping discs go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Region {
    /// The whole `width x height` rectangle, centres at least `margin` px inside.
    Rectangle {
        width: f64,
        height: f64,
        margin: f64,
    },
    /// A circular plate of `radius` px centred at (`cx`, `cy`), the discs wholly inside.
    Plate { cx: f64, cy: f64, radius: f64 },
}

/// `count` disc centres (x, y in px) no closer than `min_separation`, placed by random
/// sequential addition in `region`: cheap, and at the lab's area fraction (0.41, well below
/// the RSA jamming limit 0.547) it fills without stalling. Returns fewer than `count` when
/// `100 * count` attempts do not place them all.
pub fn random_discs(
    region: Region,
    count: usize,
    min_separation: f64,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (x0, y0, x1, y1) = match region {
        Region::Rectangle {
            width,
            height,
            margin,
        } => (margin, margin, width - margin, height - margin),
        Region::Plate { cx, cy, radius } => (cx - radius, cy - radius, cx + radius, cy + radius),
    };
    let cell = min_separation.max(1e-9);
    let nx = (((x1 - x0) / cell).ceil() as usize).max(1);
    let ny = (((y1 - y0) / cell).ceil() as usize).max(1);
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
    let (mut xs, mut ys) = (Vec::with_capacity(count), Vec::with_capacity(count));
    let s2 = min_separation * min_separation;
    let mut attempts = 0usize;
    while xs.len() < count && attempts < 100 * count {
        attempts += 1;
        let x = x0 + rng.random::<f64>() * (x1 - x0);
        let y = y0 + rng.random::<f64>() * (y1 - y0);
        if let Region::Plate { cx, cy, radius } = region {
            let rmax = radius - min_separation / 2.0;
            if (x - cx).powi(2) + (y - cy).powi(2) > rmax * rmax {
                continue;
            }
        }
        let gx = (((x - x0) / cell) as usize).min(nx - 1);
        let gy = (((y - y0) / cell) as usize).min(ny - 1);
        let mut free = true;
        'scan: for cy_ in gy.saturating_sub(1)..=(gy + 1).min(ny - 1) {
            for cx_ in gx.saturating_sub(1)..=(gx + 1).min(nx - 1) {
                for &k in &grid[cy_ * nx + cx_] {
                    let (dx, dy) = (xs[k as usize] - x, ys[k as usize] - y);
                    if dx * dx + dy * dy < s2 {
                        free = false;
                        break 'scan;
                    }
                }
            }
        }
        if free {
            grid[gy * nx + gx].push(xs.len() as u32);
            xs.push(x);
            ys.push(y);
        }
    }
    (xs, ys)
}

/// Each disc in turn displaced by N(0, `sigma`) px per axis, the draw repeated (up to 50
/// times, else the disc stays) while it would come closer than `min_separation` to another:
/// a frame-to-frame move of hard spheres, whose drawn discs never merge.
pub fn jitter_discs(
    xs: &[f64],
    ys: &[f64],
    sigma: f64,
    min_separation: f64,
    seed: u64,
) -> (Vec<f64>, Vec<f64>) {
    assert_eq!(xs.len(), ys.len(), "one y per x");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut x1, mut y1) = (xs.to_vec(), ys.to_vec());
    if xs.is_empty() {
        return (x1, y1);
    }
    let cell = min_separation + 10.0 * sigma;
    let fin = |v: &[f64], f: fn(f64, f64) -> f64, z| v.iter().copied().fold(z, f);
    let (x0, y0) = (fin(xs, f64::min, f64::MAX), fin(ys, f64::min, f64::MAX));
    let nx = ((fin(xs, f64::max, f64::MIN) - x0) / cell) as usize + 1;
    let ny = ((fin(ys, f64::max, f64::MIN) - y0) / cell) as usize + 1;
    let key = |x: f64, y: f64| (((x - x0) / cell) as usize, ((y - y0) / cell) as usize);
    let mut grid: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
    for i in 0..xs.len() {
        let (cx, cy) = key(xs[i], ys[i]);
        grid[cy * nx + cx].push(i as u32);
    }
    let s2 = min_separation * min_separation;
    let mut near = Vec::new();
    for i in 0..xs.len() {
        let (cx, cy) = key(xs[i], ys[i]);
        near.clear();
        for gy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
                near.extend(
                    grid[gy * nx + gx]
                        .iter()
                        .map(|&j| j as usize)
                        .filter(|&j| j != i),
                );
            }
        }
        for _ in 0..50 {
            let x = xs[i] + sigma * rng.sample::<f64, _>(StandardNormal);
            let y = ys[i] + sigma * rng.sample::<f64, _>(StandardNormal);
            if near
                .iter()
                .all(|&j| (x1[j] - x).powi(2) + (y1[j] - y).powi(2) >= s2)
            {
                (x1[i], y1[i]) = (x, y);
                break;
            }
        }
    }
    (x1, y1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> RenderConfig {
        RenderConfig {
            width: 64,
            height: 48,
            gain: 0.0,
            read_noise: 0.0,
            ..RenderConfig::default()
        }
    }

    #[test]
    fn erfc_matches_known_values() {
        assert!((erfc(0.0) - 1.0).abs() < 1e-7);
        assert!((erfc(1.0) - 0.157_299_207_050_285).abs() < 2e-7);
        assert!((erfc(-1.0) - 1.842_700_792_949_715).abs() < 2e-7);
        assert!(erfc(6.0) < 1e-15);
    }

    #[test]
    fn a_disc_integrates_to_its_area_and_centres_on_its_position() {
        let r = Renderer::new(quiet()).unwrap();
        let (x0, y0) = (30.3, 20.7);
        let e = r.expected(&[x0], &[y0]);
        let (mut m, mut mx, mut my) = (0.0, 0.0, 0.0);
        for (i, &v) in e.iter().enumerate() {
            let s = f64::from(v) - 200.0;
            m += s;
            mx += s * (i % 64) as f64;
            my += s * (i / 64) as f64;
        }
        let area = std::f64::consts::PI * 4.75 * 4.75;
        assert!(
            (m / 2000.0 - area).abs() / area < 0.01,
            "area {}",
            m / 2000.0
        );
        assert!((mx / m - x0).abs() < 1e-3 && (my / m - y0).abs() < 1e-3);
    }

    #[test]
    fn wrap_draws_the_rest_of_an_edge_blob_opposite() {
        let cfg = RenderConfig {
            wrap: true,
            ..quiet()
        };
        let r = Renderer::new(cfg).unwrap();
        let e = r.expected(&[1.0], &[24.0]);
        let row = &e[24 * 64..25 * 64];
        assert!(
            row[63] > 1000.0 && row[0] > 2000.0,
            "{} {}",
            row[63],
            row[0]
        );
        let unwrapped = Renderer::new(quiet()).unwrap().expected(&[1.0], &[24.0]);
        assert!((unwrapped[24 * 64 + 63] - 200.0).abs() < 1e-3);
    }

    #[test]
    fn noise_has_the_configured_variance_and_saturates() {
        let cfg = RenderConfig {
            width: 200,
            height: 200,
            background: 1000.0,
            ..RenderConfig::default()
        };
        let r = Renderer::new(cfg).unwrap();
        let img = r.render(&[], &[], 7);
        assert_eq!(img, r.render(&[], &[], 7), "deterministic for a seed");
        let n = img.pixels.len() as f64;
        let mean = img.pixels.iter().map(|&p| f64::from(p)).sum::<f64>() / n;
        let var = img
            .pixels
            .iter()
            .map(|&p| (f64::from(p) - mean).powi(2))
            .sum::<f64>()
            / n;
        let expect = 1000.0 / 4.0 + 9.0 + 1.0 / 12.0;
        assert!((mean - 1000.0).abs() < 0.3, "mean {mean}");
        assert!(
            (var - expect).abs() / expect < 0.03,
            "var {var} vs {expect}"
        );
        let hot = Renderer::new(RenderConfig {
            bit_depth: 8,
            ..quiet()
        })
        .unwrap()
        .render(&[30.0], &[20.0], 1);
        assert_eq!(hot.pixel(30, 20), 255);
        assert_eq!(hot.pixel(0, 0), 200);
    }

    #[test]
    fn random_discs_keep_their_distance_and_fill_the_plate() {
        let region = Region::Plate {
            cx: 256.0,
            cy: 256.0,
            radius: 256.0,
        };
        let (xs, ys) = random_discs(region, 1178, 9.5, 3);
        assert_eq!(xs.len(), 1178);
        for i in 0..xs.len() {
            assert!((xs[i] - 256.0).hypot(ys[i] - 256.0) <= 256.0 - 4.75 + 1e-9);
            for j in 0..i {
                assert!((xs[i] - xs[j]).hypot(ys[i] - ys[j]) >= 9.5);
            }
        }
    }

    #[test]
    fn jittered_discs_move_by_sigma_and_never_overlap() {
        let region = Region::Rectangle {
            width: 200.0,
            height: 200.0,
            margin: 5.0,
        };
        let (xs, ys) = random_discs(region, 250, 9.5, 4);
        let (x1, y1) = jitter_discs(&xs, &ys, 0.6, 9.5, 9);
        let mut s2 = 0.0;
        for i in 0..xs.len() {
            s2 += (x1[i] - xs[i]).powi(2) + (y1[i] - ys[i]).powi(2);
            for j in 0..i {
                assert!((x1[i] - x1[j]).hypot(y1[i] - y1[j]) >= 9.5);
            }
        }
        let rms = (s2 / (2.0 * xs.len() as f64)).sqrt();
        assert!((rms - 0.6).abs() < 0.08, "rms per axis {rms}");
    }

    #[test]
    fn config_refuses_bad_fields_by_name() {
        let e = Renderer::new(RenderConfig {
            bit_depth: 10,
            ..RenderConfig::default()
        })
        .unwrap_err();
        assert_eq!(e.field, "bit_depth");
        let e: Result<RenderConfig, _> = toml::from_str("widht = 3");
        assert!(e.is_err());
        let c: RenderConfig =
            toml::from_str("profile = { kind = \"gaussian\", sigma_px = 2.0 }").unwrap();
        assert_eq!(c.profile, Profile::Gaussian { sigma_px: 2.0 });
    }
}
