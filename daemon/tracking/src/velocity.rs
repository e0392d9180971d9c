//! Velocities from linked displacements, and the per-frame moments the protocol's analysis
//! takes: T = (m/2) <vx² + vy²> and K = <v⁴>/<v²>².
//!
//! Velocities are displacements over one frame interval. A position error of rms σ per
//! axis adds 2σ² per axis to the variance of a displacement, so T measured this way is
//! biased up by (m/2) · 4σ²/Δt², i.e. by 2 σ_pos²/Δt² relative to <v²> with σ_pos² = 2σ²
//! the 2D mean squared position error.

use super::link::Links;
use kovacs_rig::Moments;

/// Pixels to metres, frames to seconds, and the sphere's mass.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Metres per pixel.
    pub pixel_size_m: f64,
    /// Seconds between frames (1 ms at 1000 fps).
    pub frame_interval_s: f64,
    /// Mass of one sphere, kg.
    pub mass_kg: f64,
}

impl Calibration {
    /// The lab: 2.38252 mm spheres over 9.5 px, 1000 fps, 0.0555 g.
    pub fn lab() -> Self {
        Calibration {
            pixel_size_m: 2.38252e-3 / 9.5,
            frame_interval_s: 1e-3,
            mass_kg: 0.0555e-3,
        }
    }
}

/// Displacements in pixels of the linked features, from frame `a` to frame `b`.
pub fn displacements(a: &[[f64; 2]], b: &[[f64; 2]], links: &Links) -> Vec<[f64; 2]> {
    links
        .pairs
        .iter()
        .map(|&(i, j)| [b[j][0] - a[i][0], b[j][1] - a[i][1]])
        .collect()
}

/// T and K of one frame from its displacements in pixels over one frame interval; `None`
/// with no displacement or none non-zero. `tz` is `None`: a top view does not see it.
pub fn frame_moments(displacements_px: &[[f64; 2]], cal: &Calibration) -> Option<Moments> {
    if displacements_px.is_empty() {
        return None;
    }
    let k = cal.pixel_size_m / cal.frame_interval_s;
    let (mut s2, mut s4) = (0.0, 0.0);
    for d in displacements_px {
        let v2 = (d[0] * d[0] + d[1] * d[1]) * k * k;
        s2 += v2;
        s4 += v2 * v2;
    }
    let n = displacements_px.len() as f64;
    let (m2, m4) = (s2 / n, s4 / n);
    (m2 > 0.0).then(|| Moments {
        temperature: 0.5 * cal.mass_kg * m2,
        tz: None,
        kurtosis: Some(m4 / (m2 * m2)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn temperature_and_kurtosis_of_known_displacements() {
        // Half the spheres move 1 px, half 3 px: <d²> = 5, <d⁴> = 41.
        let d: Vec<[f64; 2]> = (0..10)
            .map(|i| if i % 2 == 0 { [1.0, 0.0] } else { [0.0, -3.0] })
            .collect();
        let cal = Calibration {
            pixel_size_m: 1e-4,
            frame_interval_s: 1e-3,
            mass_kg: 2e-5,
        };
        let m = frame_moments(&d, &cal).unwrap();
        let v2 = 5.0 * (0.1f64).powi(2);
        assert!((m.temperature - 0.5 * 2e-5 * v2).abs() < 1e-18);
        assert!((m.kurtosis.unwrap() - 41.0 / 25.0).abs() < 1e-12);
        assert_eq!(m.tz, None);
        assert!(frame_moments(&[], &cal).is_none());
    }
}
