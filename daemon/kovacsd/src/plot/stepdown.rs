//! Fig. 4a: T/T_s - 1 against t nu for every Gamma_0 as measured (left), and against
//! (t + t_Gamma) nu after the collapse's shifts (right), on a log scale; the fitted part of
//! each curve is drawn solid, the rest faint.

use super::json::{curve, f64_at, opt_f64};
use super::style::{blue, fraction, log_range};
use super::{Figure, OrDraw, PlotError, font::FAMILY};
use plotters::coord::Shift;
use plotters::prelude::*;
use serde_json::Value;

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
    pub fn from_json(v: &Value) -> Result<CollapseFigure, PlotError> {
        let frequency = f64_at(v, "frequency")?;
        let t_s = v
            .pointer("/steady_s/temperature")
            .and_then(Value::as_f64)
            .ok_or_else(|| PlotError::Missing("steady_s.temperature".into()))?;
        let collapse = v
            .get("collapse")
            .ok_or_else(|| PlotError::Missing("collapse".into()))?;
        let shifts = collapse
            .get("shifts")
            .and_then(Value::as_array)
            .ok_or_else(|| PlotError::Missing("collapse.shifts".into()))?;
        let list = v
            .get("curves")
            .and_then(Value::as_array)
            .ok_or_else(|| PlotError::Missing("curves".into()))?;
        let mut curves = Vec::new();
        for c in list {
            let gamma_0 = f64_at(c, "gamma_0")?;
            let t_gamma = shifts
                .iter()
                .find(|s| s.get("gamma_0").and_then(Value::as_f64) == Some(gamma_0))
                .and_then(|s| opt_f64(s, "t_gamma"))
                .unwrap_or(0.0);
            let named = c
                .get("curves")
                .ok_or_else(|| PlotError::Missing("curves[].curves".into()))?;
            let (t, mean, _) = curve(named, "T")?;
            curves.push(StepCurve {
                gamma_0,
                t_gamma,
                y: mean.iter().map(|m| m / t_s - 1.0).collect(),
                t,
            });
        }
        curves.sort_by(|a, b| a.gamma_0.total_cmp(&b.gamma_0));
        let criteria = v.get("criteria");
        Ok(CollapseFigure {
            title: format!(
                "Step-down to Γ_s = {}: {}, {} realizations per curve",
                opt_f64(v, "gamma_s").unwrap_or(f64::NAN),
                v.get("scene").and_then(Value::as_str).unwrap_or("?"),
                v.get("realizations").and_then(Value::as_u64).unwrap_or(0)
            ),
            frequency,
            skip: criteria.and_then(|c| opt_f64(c, "skip")).unwrap_or(0.0),
            floor: criteria.and_then(|c| opt_f64(c, "floor")).unwrap_or(0.0),
            rms_before: opt_f64(collapse, "rms_before").unwrap_or(f64::NAN),
            rms_after: opt_f64(collapse, "rms_after").unwrap_or(f64::NAN),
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
