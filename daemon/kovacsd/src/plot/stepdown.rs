//! Fig. 4a: T/T_s - 1 against t nu for every Gamma_0 as measured (left), and against
//! (t + t_Gamma) nu after the collapse's shifts (right), on a log scale; the fitted part of
//! each curve is drawn solid, the rest faint.

use super::style::{blue, fraction, log_range};
use super::{Figure, OrDraw, PlotError, font::FAMILY};
use kovacs_run::protocol::stepdown::StepDownResults;
use plotters::coord::Shift;
use plotters::prelude::*;

#[derive(Debug, Clone)]
pub struct StepCurve {
    pub gamma_0: f64,
    pub t_gamma: f64,
    pub t: Vec<f64>,
    /// T/T_s - 1.
    pub y: Vec<f64>,
}

#[derive(Debug, Clone)]
pub struct CollapseFigure {
    pub title: String,
    pub frequency: f64,
    pub skip: f64,
    pub floor: f64,
    pub rms_before: f64,
    pub rms_after: f64,
    pub curves: Vec<StepCurve>,
}

impl CollapseFigure {
    /// The figure of a step-down run's results.
    pub fn of(r: &StepDownResults) -> Result<CollapseFigure, PlotError> {
        let t_s = r.steady_s.temperature;
        let mut curves = Vec::new();
        for c in &r.curves {
            let t_gamma = r
                .collapse
                .shifts
                .iter()
                .find(|s| s.gamma_0 == c.gamma_0)
                .map_or(0.0, |s| s.t_gamma);
            let temp = c.curves.get("T").ok_or_else(|| {
                PlotError::Missing(format!("the T curve of Gamma_0 = {}", c.gamma_0))
            })?;
            curves.push(StepCurve {
                gamma_0: c.gamma_0,
                t_gamma,
                y: temp.mean.iter().map(|m| m / t_s - 1.0).collect(),
                t: temp.t.clone(),
            });
        }
        curves.sort_by(|a, b| a.gamma_0.total_cmp(&b.gamma_0));
        Ok(CollapseFigure {
            title: format!(
                "Step-down to Γ_s = {}: {}, {} realizations per curve",
                r.gamma_s, r.scene, r.realizations
            ),
            frequency: r.frequency,
            skip: r.criteria.skip,
            floor: r.criteria.floor,
            rms_before: r.collapse.rms_before,
            rms_after: r.collapse.rms_after,
            curves,
        })
    }
}

impl Figure for CollapseFigure {
    fn stem(&self) -> &'static str {
        "collapse"
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        root.fill(&WHITE).or_draw()?;
        let (head, body) = root.split_vertically(40);
        head.draw(&Text::new(
            self.title.clone(),
            (20, 10),
            (FAMILY, 20).into_font(),
        ))
        .or_draw()?;
        let (left, right) = body.split_horizontally(600);
        let nu = self.frequency;
        let (y0, y1) = log_range(
            self.curves
                .iter()
                .flat_map(|c| {
                    c.t.iter()
                        .zip(&c.y)
                        .filter(|(t, _)| **t >= 0.0)
                        .map(|p| *p.1)
                })
                .filter(|y| *y > 0.3 * self.floor),
            1.3,
        );
        let t_end = self
            .curves
            .iter()
            .filter_map(|c| c.t.last().map(|t| t + c.t_gamma))
            .fold(0.0, f64::max);
        let n = self.curves.len();
        for (panel, shifted) in [(&left, false), (&right, true)] {
            let caption = if shifted {
                format!(
                    "shifted by t_Γ: rms of ln(T/T_s − 1) {:.3} (before {:.3})",
                    self.rms_after, self.rms_before
                )
            } else {
                "as measured".to_string()
            };
            let mut chart = ChartBuilder::on(panel)
                .caption(caption, (FAMILY, 16))
                .margin(12)
                .x_label_area_size(48)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..t_end * nu, (y0..y1).log_scale())
                .or_draw()?;
            chart
                .configure_mesh()
                .x_desc(if shifted {
                    "(t + t_Γ) ν"
                } else {
                    "t ν (drive cycles after the quench)"
                })
                .y_desc("T/T_s − 1")
                .x_label_formatter(&|x| format!("{x:.0}"))
                .label_style((FAMILY, 14))
                .axis_desc_style((FAMILY, 16))
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .or_draw()?;
            for (i, c) in self.curves.iter().enumerate() {
                let color = blue(fraction(i, n));
                let shift = if shifted { c.t_gamma } else { 0.0 };
                let pts = |fit: bool| -> Vec<(f64, f64)> {
                    c.t.iter()
                        .zip(&c.y)
                        .filter(|(t, y)| {
                            **t >= 0.0
                                && **y > y0
                                && ((**t >= self.skip && **y > self.floor) == fit)
                        })
                        .map(|(t, y)| ((t + shift) * nu, *y))
                        .collect()
                };
                chart
                    .draw_series(
                        pts(false)
                            .into_iter()
                            .map(|p| Circle::new(p, 1, color.mix(0.35).filled())),
                    )
                    .or_draw()?;
                let series = chart
                    .draw_series(LineSeries::new(pts(true), color.stroke_width(2)))
                    .or_draw()?;
                if shifted {
                    series
                        .label(format!(
                            "Γ_0 = {:.1}: t_Γ ν = {:.1}",
                            c.gamma_0,
                            c.t_gamma * nu
                        ))
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
                        });
                }
            }
            if shifted {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::UpperRight)
                    .label_font((FAMILY, 13))
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK.mix(0.3))
                    .draw()
                    .or_draw()?;
            }
        }
        Ok(())
    }
}
