//! The one font of every figure: DejaVu Sans (`daemon/kovacsd/assets/DejaVuSans.ttf`, license in
//! `daemon/kovacsd/assets/DejaVuSans-LICENSE.txt`), registered with plotters' ab_glyph text
//! renderer under the family name the figures ask for.

use plotters::style::FontStyle;
use std::sync::Once;

/// The family name the figures use.
pub const FAMILY: &str = "sans-serif";

static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// Registers the font once per process.
pub fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for style in [FontStyle::Normal, FontStyle::Bold, FontStyle::Italic] {
            if plotters::style::register_font(FAMILY, style, DEJAVU_SANS).is_err() {
                tracing::error!("the embedded DejaVu Sans font does not parse");
            }
        }
    });
}
