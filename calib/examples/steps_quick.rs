use svaf_calib::pattern::{self, bench, CameraSteps};
fn main() {
    let gen = bench::prototype_generator();
    let focus = bench::prototype_focus_map();
    let mut sc = CameraSteps {
        width: 0,
        height: 0,
        steps: Vec::new(),
    };
    let mut out = vec![0u8; 4000 * 2464];
    for _ in 0..2 {
        let a = bench::median_ms(21, || {
            pattern::focus_to_increments_into(
                &focus,
                &gen.map,
                gen.range_d,
                gen.mode,
                false,
                &mut sc,
            )
            .unwrap();
        });
        let b = bench::median_ms(21, || {
            pattern::render(&gen.geom, &gen.warp, &sc, 0, &gen.lut, &mut out).unwrap();
        });
        let c = bench::median_ms(21, || {
            pattern::focus_to_increments_into(
                &focus,
                &gen.map,
                gen.range_d,
                gen.mode,
                false,
                &mut sc,
            )
            .unwrap();
            pattern::render(&gen.geom, &gen.warp, &sc, 0, &gen.lut, &mut out).unwrap();
        });
        let d = bench::median_ms(21, || {
            gen.generate_with(&focus, false, &mut sc, &mut out).unwrap();
        });
        println!("steps {a:.3} render {b:.3} seq {c:.3} generate {d:.3}");
    }
}
