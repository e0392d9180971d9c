use kovacs_daemon::tracking::{Image, LocateParams, Locator};
use kovacs_sim::render::{Region, RenderConfig, Renderer, random_discs};
use std::time::Instant;
fn main() {
    let r = Renderer::new(RenderConfig::default()).unwrap();
    let (xs, ys) = random_discs(Region::Plate { cx: 511.5, cy: 511.5, radius: 512.0 }, 4711, 9.5, 11);
    let img: Image = r.render(&xs, &ys, 0).into();
    for sweeps in [0, 1, 3] {
        let mut loc = Locator::new(LocateParams { sweeps, ..LocateParams::default() }).unwrap();
        loc.locate(&img).unwrap();
        let t = Instant::now();
        for _ in 0..5 { loc.candidates(&img); }
        let tc = t.elapsed().as_secs_f64() / 5.0;
        let t = Instant::now();
        for _ in 0..5 { loc.locate(&img).unwrap(); }
        println!("sweeps {sweeps}: candidates {:.2} ms, locate {:.2} ms", tc * 1e3, t.elapsed().as_secs_f64() / 5.0 * 1e3);
    }
}
