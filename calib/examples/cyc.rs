use svaf_calib::pattern::{self, bench, CameraSteps};
fn main() {
    let what = std::env::args().nth(1).unwrap();
    let gen = bench::prototype_generator();
    let focus = bench::prototype_focus_map();
    let mut sc = CameraSteps {
        width: 0,
        height: 0,
        steps: Vec::new(),
    };
    let mut out = vec![0u8; 4000 * 2464];
    pattern::focus_to_increments_into(&focus, &gen.map, gen.range_d, gen.mode, false, &mut sc)
        .unwrap();
    let t = std::time::Instant::now();
    for _ in 0..50 {
        match what.as_str() {
            "steps" => {
                pattern::focus_to_increments_into(
                    &focus,
                    &gen.map,
                    gen.range_d,
                    gen.mode,
                    false,
                    &mut sc,
                )
                .unwrap();
            }
            "render" => {
                pattern::render(&gen.geom, &gen.warp, &sc, 0, &gen.lut, &mut out).unwrap();
            }
            _ => {}
        }
    }
    eprintln!(
        "{what}: {:.3} ms/iter wall",
        t.elapsed().as_secs_f64() * 1e3 / 50.0
    );
}
