//! The lab-like scene the tracking benches share: 4711 spheres of 9.5 px by random
//! sequential addition on the 1024 px circular plate, rendered with the lab's defaults.

use kovacs_sim::render::{Region, RenderConfig, Renderer, random_discs};

/// Apparent sphere diameter, px.
pub const D: f64 = 9.5;

/// The renderer and the first frame's sphere centres (px).
pub fn lab_scene() -> (Renderer, Vec<f64>, Vec<f64>) {
    let renderer = Renderer::new(RenderConfig::default()).unwrap();
    let region = Region::Plate {
        cx: 511.5,
        cy: 511.5,
        radius: 512.0,
    };
    let (xs, ys) = random_discs(region, 4711, D, 11);
    (renderer, xs, ys)
}

/// The renderer's frame as the tracker's image (the tracker depends on no simulator type).
pub fn image(i: kovacs_sim::render::Image16) -> kovacs_tracking::Image {
    kovacs_tracking::Image::new(i.width, i.height, i.bit_depth, i.pixels).unwrap()
}
