//! Fig. 4b: Tz/Tz_s against T/T_s for every Gamma_0, cooling (blue, Gamma_0 > Gamma_s) and
//! heating (red), the transient faint and the rest solid, the universal curve in black and
//! the stationary state (1, 1) as a cross.

use super::kovacs::interpolate;
use super::style::{blue, fraction, log_range, red};
use super::{Figure, OrDraw, PlotError, font::FAMILY};
use kovacs_run::protocol::manifold::ManifoldResults;
use plotters::coord::Shift;
use plotters::prelude::*;

#[derive(Debug, Clone)]
pub struct ManifoldCurve {
    pub gamma_0: f64,
    pub t: Vec<f64>,
    /// T/T_s and Tz/Tz_s at `t`.
    pub x: Vec<f64>,
    pub z: Vec<f64>,
}

#[derive(Debug, Clone)]
pub struct ManifoldFigure {
    pub title: String,
    pub gamma_s: f64,
    pub skip: f64,
    pub spread_after: f64,
    pub spread_all: f64,
    pub noise: f64,
    pub universal: Vec<(f64, f64)>,
    pub curves: Vec<ManifoldCurve>,
}

impl ManifoldFigure {
    /// The figure of a manifold run's results.
    pub fn of(r: &ManifoldResults) -> Result<ManifoldFigure, PlotError> {
        let t_s = r.steady_s.temperature;
        let tz_s = r
            .steady_s
            .tz
            .ok_or_else(|| PlotError::Missing("steady_s.tz".into()))?;
        let m = &r.manifold;
        let mut curves = Vec::new();
        for c in &r.curves {
            let missing = |what: &str| {
                PlotError::Missing(format!("the {what} curve of Gamma_0 = {}", c.gamma_0))
            };
            let temp = c.curves.get("T").ok_or_else(|| missing("T"))?;
            let tz = c.curves.get("Tz").ok_or_else(|| missing("Tz"))?;
            let (mut tt, mut x, mut z) = (Vec::new(), Vec::new(), Vec::new());
            for (ti, ti_mean) in temp.t.iter().zip(&temp.mean) {
                if *ti < 0.0 {
                    continue;
                }
                if let Some(zv) = interpolate(&tz.t, &tz.mean, *ti) {
                    tt.push(*ti);
                    x.push(ti_mean / t_s);
                    z.push(zv / tz_s);
                }
            }
            curves.push(ManifoldCurve {
                gamma_0: c.gamma_0,
                t: tt,
                x,
                z,
            });
        }
        curves.sort_by(|a, b| a.gamma_0.total_cmp(&b.gamma_0));
        Ok(ManifoldFigure {
            title: format!(
                "Tz against T relaxing to Γ_s = {}: {}, {} realizations per curve",
                r.gamma_s, r.scene, r.realizations
            ),
            gamma_s: r.gamma_s,
            skip: r.criteria.skip,
            spread_after: m.spread_after,
            spread_all: m.spread_all,
            noise: m.noise,
            universal: m.x.iter().copied().zip(m.z.iter().copied()).collect(),
            curves,
        })
    }
}

impl Figure for ManifoldFigure {
    fn stem(&self) -> &'static str {
        "manifold"
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        root.fill(&WHITE).or_draw()?;
        let (x0, x1) = log_range(self.curves.iter().flat_map(|c| c.x.iter().copied()), 1.15);
        let (z0, z1) = log_range(self.curves.iter().flat_map(|c| c.z.iter().copied()), 1.1);
        let mut chart = ChartBuilder::on(root)
            .caption(&self.title, (FAMILY, 20))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d((x0..x1).log_scale(), (z0..z1).log_scale())
            .or_draw()?;
        chart
            .configure_mesh()
            .x_desc("T/T_s")
            .y_desc("Tz/Tz_s")
            .label_style((FAMILY, 15))
            .axis_desc_style((FAMILY, 17))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .or_draw()?;
        let cooling: Vec<&ManifoldCurve> = self
            .curves
            .iter()
            .filter(|c| c.gamma_0 > self.gamma_s)
            .collect();
        let heating: Vec<&ManifoldCurve> = self
            .curves
            .iter()
            .filter(|c| c.gamma_0 < self.gamma_s)
            .collect();
        for (set, colour) in [(&cooling, blue as fn(f64) -> RGBColor), (&heating, red)] {
            let n = set.len();
            for (i, c) in set.iter().enumerate() {
                // Heating curves: darker for lower Gamma_0 (further from Gamma_s).
                let f = if std::ptr::eq(set, &heating) {
                    1.0 - fraction(i, n)
                } else {
                    fraction(i, n)
                };
                let color = colour(0.25 + 0.75 * f);
                let split = c.t.partition_point(|&t| t < self.skip);
                let pts: Vec<(f64, f64)> = c.x.iter().copied().zip(c.z.iter().copied()).collect();
                chart
                    .draw_series(LineSeries::new(
                        pts[..(split + 1).min(pts.len())].to_vec(),
                        color.mix(0.35).stroke_width(1),
                    ))
                    .or_draw()?;
                chart
                    .draw_series(LineSeries::new(
                        pts[split.min(pts.len())..].to_vec(),
                        color.stroke_width(2),
                    ))
                    .or_draw()?
                    .label(format!("Γ_0 = {:.1}", c.gamma_0))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                    });
            }
        }
        chart
            .draw_series(LineSeries::new(
                self.universal.clone(),
                BLACK.stroke_width(1),
            ))
            .or_draw()?
            .label(format!(
                "universal curve; spread after {:.0} ms: {:.3} (transient included {:.3}, noise {:.3})",
                self.skip * 1e3,
                self.spread_after,
                self.spread_all,
                self.noise
            ))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], BLACK.stroke_width(1)));
        chart
            .draw_series([Cross::new((1.0, 1.0), 9, BLACK.stroke_width(3))])
            .or_draw()?
            .label("stationary state at Γ_s")
            .legend(|(x, y)| Cross::new((x + 12, y), 6, BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .label_font((FAMILY, 13))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .draw()
            .or_draw()?;
        Ok(())
    }
}
