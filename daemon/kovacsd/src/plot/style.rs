//! Colours and axis ranges shared by the figures.

use plotters::style::RGBColor;

/// A blue from light (`f = 0`) to dark (`f = 1`): darker for higher Gamma, as in the paper.
pub fn blue(f: f64) -> RGBColor {
    ramp(f, (158, 202, 225), (8, 48, 107))
}

/// A red from light to dark, for heating curves.
pub fn red(f: f64) -> RGBColor {
    ramp(f, (252, 146, 114), (103, 0, 13))
}

fn ramp(f: f64, a: (u8, u8, u8), b: (u8, u8, u8)) -> RGBColor {
    let f = f.clamp(0.0, 1.0);
    let mix = |x: u8, y: u8| (f64::from(x) + f * (f64::from(y) - f64::from(x))).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The position of `i` among `n` as a fraction in [0, 1].
pub fn fraction(i: usize, n: usize) -> f64 {
    if n <= 1 {
        1.0
    } else {
        i as f64 / (n - 1) as f64
    }
}

/// (min, max) of the finite values, padded by `pad` of the range on each side.
pub fn range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let span = if hi > lo { hi - lo } else { lo.abs().max(1.0) };
    (lo - pad * span, hi + pad * span)
}

/// (min, max) of the positive values, widened by the factor `pad` on each side (log axes).
pub fn log_range(values: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.1, 10.0);
    }
    (lo / pad, hi * pad)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramps_end_at_their_colours() {
        assert_eq!(blue(0.0), RGBColor(158, 202, 225));
        assert_eq!(blue(1.0), RGBColor(8, 48, 107));
        assert_eq!(fraction(0, 1), 1.0);
        assert_eq!(range([1.0, 3.0].into_iter(), 0.5), (0.0, 4.0));
        assert_eq!(
            log_range([1.0, f64::NAN, -2.0, 4.0].into_iter(), 2.0),
            (0.5, 8.0)
        );
    }
}
