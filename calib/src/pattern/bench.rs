//! Benchmark fixtures and the median-time harness of `svaf-calib bench-slm` and `svaf-calib bench`.

use super::*;
use nalgebra::Matrix3;
use std::time::Instant;
use svaf_model::slm::PhaseLut;

/// The prototype-like camera -> SLM homography (close to the real registration).
pub fn prototype_homography() -> Matrix3<f64> {
    Matrix3::new(
        2.7267, 0.0019, 268.5, -0.0130, -2.7300, 2615.6, -1.0e-6, 3.1e-6, 1.0,
    )
}

/// A 1224 x 1024 focus map with smooth variation and sharp steps, in 0.2..3.8 D.
pub fn prototype_focus_map() -> FocusMap {
    let (w, h) = (1224usize, 1024usize);
    FocusMap {
        width: w,
        height: h,
        dioptres: (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32, (k / w) as f32);
                let smooth = 2.0 + 1.2 * (x / 150.0).sin() * (y / 110.0).cos();
                if ((x / 200.0) as i32 + (y / 200.0) as i32) % 3 == 0 {
                    smooth + 0.5
                } else {
                    smooth
                }
            })
            .collect(),
    }
}

/// A generator for the prototype (nominal calibration, offset 2 D, working range 0..4 D,
/// linear LUT with 2 pi at grey 256, 12-bit phase table).
pub fn prototype_generator() -> Generator {
    let cal = crate::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 2.0);
    Generator::new(
        SlmGeometry::prototype(),
        &prototype_homography(),
        (1224, 1024),
        RampMap::from_calibration(&cal).expect("nominal map"),
        (0.0, 4.0),
        RampMode::Continuous,
        PhaseLut::linear(12, 256.0).expect("linear LUT"),
    )
    .expect("prototype generator")
}

/// Median wall time of `f` in milliseconds over `runs` runs (after one warm-up run).
pub fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

/// `(kernel, size, median_ms)` rows: the memcpy floor of the 4000 x 2464 output; the whole
/// per-frame pattern (focus map -> steps -> warp -> phase -> grey) with the warp prepared for
/// the homography, linear grey response (2 pi at grey 256: the shift path); the same with a
/// non-linear grey table (the gather path); the same including the preparation for a new
/// homography; the render stage alone (linear); the focus-to-steps stage alone.
pub fn run(runs: usize) -> Vec<(String, String, f64)> {
    let gen = prototype_generator();
    let focus = prototype_focus_map();
    let n = gen.geom.width * gen.geom.height;
    let src = vec![7u8; n];
    let mut out = vec![0u8; n];
    let size = format!(
        "{}x{} from {}x{}",
        gen.geom.width, gen.geom.height, focus.width, focus.height
    );
    let copy = median_ms(runs, || {
        out.copy_from_slice(std::hint::black_box(&src));
        std::hint::black_box(&out);
    });
    let mut scratch = CameraSteps {
        width: 0,
        height: 0,
        steps: Vec::new(),
    };
    let full = median_ms(runs, || {
        gen.generate_with(std::hint::black_box(&focus), false, &mut scratch, &mut out)
            .expect("generate");
        std::hint::black_box(&out);
    });
    let cold = median_ms(runs.min(5), || {
        let g = prototype_generator();
        g.generate(std::hint::black_box(&focus), false, &mut out)
            .expect("generate");
        std::hint::black_box(&out);
    });
    // A non-linear (measured-like) grey response takes the table path.
    let mut gen_table = gen.clone();
    gen_table.lut =
        PhaseLut::from_fn(12, |c| (255.0 * c.powf(0.8)).round() as u8).expect("table LUT");
    let table = median_ms(runs, || {
        gen_table
            .generate_with(std::hint::black_box(&focus), false, &mut scratch, &mut out)
            .expect("generate");
        std::hint::black_box(&out);
    });
    let steps_only = median_ms(runs, || {
        focus_to_increments_into(
            std::hint::black_box(&focus),
            &gen.map,
            gen.range_d,
            gen.mode,
            false,
            &mut scratch,
        )
        .expect("steps");
        std::hint::black_box(&scratch);
    });
    let (steps, _) =
        focus_to_increments(&focus, &gen.map, gen.range_d, gen.mode, false).expect("steps");
    let render_only = median_ms(runs, || {
        render(
            &gen.geom,
            &gen.warp,
            &steps,
            gen.outside,
            &gen.lut,
            &mut out,
        )
        .expect("render");
        std::hint::black_box(&out);
    });
    vec![
        ("memcpy_output".into(), format!("{n} bytes"), copy),
        ("slm_pattern".into(), size.clone(), full),
        ("slm_pattern_table_lut".into(), size.clone(), table),
        ("slm_pattern_new_homography".into(), size.clone(), cold),
        ("slm_pattern_render_only".into(), size.clone(), render_only),
        ("slm_pattern_steps_only".into(), size, steps_only),
    ]
}
