//! Pattern generation across crates: continuous vs the prototype's integer periods, phase
//! continuity at focus steps, the full-size prototype pattern against its slow twin.

use nalgebra::Matrix3;
use svaf_calib::calibration::Calibration;
use svaf_calib::lut::{DioptreLut, Provenance};
use svaf_calib::pattern::{self, bench, FocusMap, Generator, RampMap, RampMode, SlmGeometry, Warp};
use svaf_model::slm::{self, PhaseLut, RampAxis};
use svaf_model::OpticsConfig;

fn nominal() -> (Calibration, RampMap) {
    let cal = Calibration::nominal(OpticsConfig::prototype(), 2.0);
    let map = RampMap::from_calibration(&cal).unwrap();
    (cal, map)
}

/// The working range: the usable range of the dioptre LUT at the paper's 76 % throughput floor.
fn working_range(cal: &Calibration) -> (f64, f64) {
    let prov = Provenance {
        calibration_sha256: "nominal".into(),
        calibration_path: None,
        wavelength_m: cal.optics.wavelength_m,
        tool: "test".into(),
    };
    DioptreLut::build(cal, prov, 0.76, 0.25, 2)
        .unwrap()
        .usable_range_d
}

/// Focus measured from an 8-bit pattern: grey -> phase through the linear LUT's inverse, then the
/// least-squares slope of the unwrapped phase down one SLM column.
fn measured_focus(out: &[u8], w: usize, h: usize, x: usize, map: &RampMap) -> f64 {
    let col: Vec<f64> = (0..h)
        .map(|y| (out[y * w + x] as f64 + 0.5) / 256.0)
        .collect();
    map.focus(slm::fit_frequency(&col, true))
}

#[test]
fn continuous_ramps_hit_every_focus_integer_periods_do_not() {
    let (cal, map) = nominal();
    let range = working_range(&cal);
    println!("working range {:.3}..{:.3} D", range.0, range.1);
    let (w, h, cw, ch) = (64usize, 512usize, 16usize, 16usize);
    // Camera 16 x 16 covering the SLM (4 x 32 SLM px per camera px).
    let hm = Matrix3::new(4.0, 0.0, 1.5, 0.0, 32.0, 15.5, 0.0, 0.0, 1.0);
    let geom = SlmGeometry::new(w, h, RampAxis::Rows);
    let lut = PhaseLut::linear(12, 256.0).unwrap();
    let mut worst = [0.0f64; 2];
    let n = 81;
    for k in 0..n {
        let d = range.0 + (range.1 - range.0) * k as f64 / (n - 1) as f64;
        let focus = FocusMap::constant(cw, ch, d as f32);
        for (m, mode) in [
            RampMode::Continuous,
            RampMode::IntegerPeriod {
                max_period_px: 4096,
            },
        ]
        .into_iter()
        .enumerate()
        {
            let gen = Generator::new(geom, &hm, (cw, ch), map, range, mode, lut.clone()).unwrap();
            let mut out = vec![0u8; w * h];
            gen.generate(&focus, true, &mut out).unwrap();
            // The f32 focus map itself rounds d: compare with what was asked in f32.
            let err = (measured_focus(&out, w, h, w / 2, &map) - focus.dioptres[0] as f64).abs();
            worst[m] = worst[m].max(err);
        }
    }
    println!(
        "max focus error over the working range: continuous {:.5} D, integer periods {:.3} D",
        worst[0], worst[1]
    );
    assert!(worst[0] <= 0.01, "continuous: {}", worst[0]);
    // Near the ends of the range neighbouring integer periods are a large step apart.
    assert!(worst[1] >= 0.15, "integer periods: {}", worst[1]);
}

#[test]
fn integer_period_step_size_near_the_range_ends_is_large() {
    // The prototype's own figure: near |nu| = 0.25 neighbouring settings differ by ~0.05 c/px.
    let (_, map) = nominal();
    let a = slm::integer_period_ramp(0.25, 1000);
    let b = slm::integer_period_ramp(0.2, 1000);
    let step_d = (map.focus(a) - map.focus(b)).abs();
    println!("integer-period step at P = 4..5: {step_d:.3} D");
    assert!(step_d >= 0.5);
}

#[test]
fn focus_steps_leave_no_phase_defect() {
    // A focus map with a sharp step between camera rows: the phase steps down each SLM column by
    // exactly the target ramp of the pixel entered, on both sides of the step and across it.
    let (_, map) = nominal();
    let (w, h, cw, ch) = (40usize, 300usize, 10usize, 30usize);
    let hm = Matrix3::new(4.0, 0.0, 1.5, 0.0, 10.0, 4.5, 0.0, 0.0, 1.0);
    let geom = SlmGeometry::new(w, h, RampAxis::Rows);
    let mut focus = FocusMap::constant(cw, ch, 1.0);
    for y in 12..ch {
        for x in 0..cw {
            focus.dioptres[y * cw + x] = 3.3;
        }
    }
    let warp = Warp::new(&hm, (cw, ch), &geom).unwrap();
    let (steps, _) =
        pattern::focus_to_increments(&focus, &map, (0.0, 4.0), RampMode::Continuous, true).unwrap();
    let ph = pattern::render_phase(&geom, &warp, &steps, 0).unwrap();
    for x in 0..w {
        for y in 1..h {
            let d = ph[y * w + x].wrapping_sub(ph[(y - 1) * w + x]);
            let (cx, cy) = warp.nearest_camera(x as f64, y as f64);
            let want = steps.steps[cy as usize * cw + cx as usize];
            assert_eq!(d, want, "x {x} y {y}");
        }
    }
    // The prototype's formula, phase = (y mod P) / P with integer P, jumps at the step.
    let p = |d: f64| 1.0 / slm::integer_period_ramp(map.ramp(d), 4096).abs();
    let (p1, p2) = (p(1.0), p(3.3));
    let y_step = 12 * 10 - 5; // first SLM row that sees camera row 12
    let before = ((y_step - 1) as f64 % p1) / p1;
    let after = (y_step as f64 % p2) / p2;
    let jump = (after - before).rem_euclid(1.0);
    let expected_step = 1.0 / p2;
    println!("prototype phase change across the step {jump:.3} cycles vs a ramp step of {expected_step:.3}");
    assert!((jump - expected_step).abs() > 0.05);
}

#[test]
fn full_size_prototype_pattern_matches_the_slow_twin_where_it_is_cheap_to_check() {
    // The benchmark's own fixture: 4000 x 2464 from 1224 x 1024 with the real-like homography.
    let gen = bench::prototype_generator();
    let focus = bench::prototype_focus_map();
    let mut out = vec![0u8; 4000 * 2464];
    let rep = gen.generate(&focus, false, &mut out).unwrap();
    assert_eq!(rep.nan, 0);
    // Every grey level of the linear LUT is used (a real ramp pattern).
    let mut seen = [false; 256];
    out.iter().for_each(|&g| seen[g as usize] = true);
    assert!(seen.iter().all(|&s| s));
    // Twin check on the rows near the anchor and at the top edge for a stripe of columns: the
    // naive generator is run on a cropped geometry with the same anchor offset.
    let (steps, _) =
        pattern::focus_to_increments(&focus, &gen.map, gen.range_d, gen.mode, false).unwrap();
    let ph = pattern::render_phase(&gen.geom, &gen.warp, &steps, 0).unwrap();
    let x = 1234usize;
    let mut nu = Vec::new();
    for y in 0..gen.geom.height {
        let (u, v) = gen.warp.nearest_camera(x as f64, y as f64);
        let ok = u >= 0.0 && v >= 0.0 && (u as usize) < 1224 && (v as usize) < 1024;
        nu.push(if ok {
            gen.map
                .ramp((focus.dioptres[v as usize * 1224 + u as usize] as f64).clamp(0.0, 4.0))
        } else {
            0.0
        });
    }
    let want =
        slm::accumulate_phase_cycles(&nu, 1, gen.geom.height, RampAxis::Rows, gen.geom.anchor)
            .unwrap();
    for y in 0..gen.geom.height {
        let got = slm::fixed_to_cycles(ph[y * 4000 + x]);
        let d = (got - want[y]).rem_euclid(1.0);
        assert!(d.min(1.0 - d) < 1e-5, "y {y}: {got} vs {}", want[y]);
        assert_eq!(out[y * 4000 + x], gen.lut.grey_fixed(ph[y * 4000 + x]));
    }
}
