use super::render::RowJob;
use super::runs::OUTSIDE;
use super::*;
use nalgebra::Matrix3;
use svaf_model::simd::{self, SimdLevel};
use svaf_model::slm::{self, PhaseLut, RampAxis};

fn setup(w: usize, h: usize) -> (SlmGeometry, Matrix3<f64>) {
    // A mirrored, slightly perspective camera of 60 x 50 px onto an SLM of w x h.
    let g = SlmGeometry::new(w, h, RampAxis::Rows);
    let hm = Matrix3::new(
        3.1,
        0.05,
        10.0,
        -0.02,
        -3.0,
        h as f64 - 5.0,
        1e-4,
        2e-4,
        1.0,
    );
    (g, hm)
}

fn smooth_focus(w: usize, h: usize) -> FocusMap {
    FocusMap {
        width: w,
        height: h,
        dioptres: (0..w * h)
            .map(|k| {
                let (x, y) = ((k % w) as f32, (k / w) as f32);
                2.0 + 1.5 * (x / 17.0).sin() * (y / 23.0).cos()
            })
            .collect(),
    }
}

fn circ(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(1.0);
    d.min(1.0 - d)
}

#[test]
fn fast_matches_naive_twin_both_axes() {
    let map = RampMap::centre(2.0, 11.93);
    for axis in [RampAxis::Rows, RampAxis::Cols] {
        let (mut g, hm) = setup(230, 170);
        g = SlmGeometry::new(g.width, g.height, axis);
        let warp = Warp::new(&hm, (60, 50), &g).unwrap();
        let f = smooth_focus(60, 50);
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        let fast = render_phase(&g, &warp, &steps, 0).unwrap();
        let slow =
            render_naive_phase(&g, &warp, &f, &map, (0.0, 4.0), RampMode::Continuous, 0.0).unwrap();
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
            .fold(0.0, f64::max);
        // f32 focus values, fixed-point steps: agreement to ~1e-6 cycles.
        assert!(
            worst < 1e-5,
            "{axis:?}: worst phase difference {worst} cycles"
        );
        // The camera frame does not cover the whole SLM here: outside pixels exist.
        assert!(slow.contains(&0.0));
    }
}

#[test]
fn field_terms_shift_the_ramp_per_camera_pixel() {
    let (g, hm) = setup(230, 170);
    let map = RampMap {
        field: Some(FieldOffset {
            tilt_x_d_per_px: 0.01,
            tilt_y_d_per_px: -0.02,
            curvature_d_per_px2: 1e-4,
            centre_px: (29.5, 24.5),
        }),
        ..RampMap::centre(2.0, 11.93)
    };
    let warp = Warp::new(&hm, (60, 50), &g).unwrap();
    let f = smooth_focus(60, 50);
    let (steps, _) =
        focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
    // Per camera pixel, the step is the ramp for the local offset.
    for (k, &s) in steps.steps.iter().enumerate() {
        let (x, y) = ((k % 60) as f64, (k / 60) as f64);
        let want = (f.dioptres[k] as f64 - map.offset_at(x, y)) / 11.93;
        let got = slm::fixed_to_cycles(s);
        assert!(circ(got, want) < 1e-9, "{k}");
    }
    assert!((map.offset_at(0.0, 0.0) - map.offset_at(59.0, 0.0)).abs() > 0.5);
    let fast = render_phase(&g, &warp, &steps, 0).unwrap();
    let slow =
        render_naive_phase(&g, &warp, &f, &map, (0.0, 4.0), RampMode::Continuous, 0.0).unwrap();
    let worst = fast
        .iter()
        .zip(&slow)
        .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
        .fold(0.0, f64::max);
    assert!(worst < 1e-5, "worst {worst}");
}

#[test]
fn long_runs_and_outside_regions_match_the_twin() {
    // Each camera pixel spans 300 SLM columns (runs longer than one code) and the camera
    // covers only part of the SLM (escapes to and from the outside).
    let g = SlmGeometry::new(1500, 40, RampAxis::Rows);
    let hm = Matrix3::new(300.0, 0.0, 200.0, 0.0, 10.0, 5.0, 0.0, 0.0, 1.0);
    let warp = Warp::new(&hm, (4, 3), &g).unwrap();
    let map = RampMap::centre(2.0, 11.93);
    let f = FocusMap {
        width: 4,
        height: 3,
        dioptres: (0..12).map(|k| 0.3 * k as f32).collect(),
    };
    let (steps, _) =
        focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
    let outside = slm::cycles_to_fixed(0.0123);
    let fast = render_phase(&g, &warp, &steps, outside).unwrap();
    let slow = render_naive_phase(
        &g,
        &warp,
        &f,
        &map,
        (0.0, 4.0),
        RampMode::Continuous,
        0.0123,
    )
    .unwrap();
    let worst = fast
        .iter()
        .zip(&slow)
        .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "worst {worst}");
    assert!(warp.runs.lens.contains(&255));
    assert!(warp.runs.escapes.contains(&OUTSIDE));
}

#[test]
fn row_patches_match_the_twin_on_rotated_perspective_warps() {
    // Rotated (about 3 and -8 degrees), perspective, 2.9 SLM px per camera px, partly off the
    // SLM: rows differ from their predecessors in short segments (column-boundary moves) and
    // long ones (camera-row changes), and in escapes to and from the outside.
    let map = RampMap::centre(2.0, 11.93);
    let f = smooth_focus(240, 150);
    for (k, (rot, persp)) in [(0.05f64, 2e-5), (-0.14, -3e-5)].into_iter().enumerate() {
        let (c, s) = (2.9 * rot.cos(), 2.9 * rot.sin());
        let hm = Matrix3::new(
            c,
            -s,
            20.0,
            s,
            c,
            15.0 - 30.0 * k as f64,
            persp,
            -persp,
            1.0,
        );
        let g = SlmGeometry::new(700, 450, RampAxis::Rows);
        let warp = Warp::new(&hm, (240, 150), &g).unwrap();
        let coded = warp.runs.coded_pixels();
        assert!(
            coded < 700 * 450 * 6 / 10,
            "patches should cover well under the frame: {coded} of {}",
            700 * 450
        );
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        let outside = slm::cycles_to_fixed(-0.031);
        let fast = render_phase(&g, &warp, &steps, outside).unwrap();
        let slow = render_naive_phase(
            &g,
            &warp,
            &f,
            &map,
            (0.0, 4.0),
            RampMode::Continuous,
            -0.031,
        )
        .unwrap();
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
            .fold(0.0, f64::max);
        assert!(worst < 1e-5, "case {k}: worst {worst}");
    }
}

#[test]
fn grey_output_is_the_lut_of_the_phase() {
    let (g, hm) = setup(200, 150);
    let map = RampMap::centre(2.0, 11.93);
    let lut = PhaseLut::linear(12, 220.0).unwrap();
    let gen = Generator::new(
        g,
        &hm,
        (60, 50),
        map,
        (0.0, 4.0),
        RampMode::Continuous,
        lut.clone(),
    )
    .unwrap();
    let f = smooth_focus(60, 50);
    let mut out = vec![0u8; 200 * 150];
    gen.generate(&f, false, &mut out).unwrap();
    let (steps, _) =
        focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
    let ph = render_phase(&g, &gen.warp, &steps, 0).unwrap();
    assert!(out.iter().zip(&ph).all(|(o, p)| *o == lut.grey_fixed(*p)));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let g = SlmGeometry::new(100, 80, RampAxis::Rows);
    let sing = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
    assert!(matches!(
        Warp::new(&sing, (10, 10), &g),
        Err(PatternError::SingularHomography { .. })
    ));
    let off = Matrix3::new(1.0, 0.0, 5000.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    assert!(matches!(
        Warp::new(&off, (10, 10), &g),
        Err(PatternError::CameraOffSlm { .. })
    ));
    // H^-1 with a denominator 1 - x/50 changes sign inside the SLM.
    let hinv = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.02, 0.0, 1.0);
    let horizon = hinv.try_inverse().unwrap();
    assert!(matches!(
        Warp::new(&horizon, (10, 10), &g),
        Err(PatternError::HorizonOnSlm)
    ));
    let map = RampMap::centre(2.0, 12.0);
    let mut f = FocusMap::constant(4, 3, 1.0);
    f.dioptres[5] = f32::NAN;
    f.dioptres[7] = 9.0;
    let e = focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, true).unwrap_err();
    assert_eq!(
        e,
        PatternError::NanFocus {
            count: 1,
            x: 1,
            y: 1
        }
    );
    let (_, rep) = focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
    assert_eq!(
        rep,
        ClipReport {
            nan: 1,
            below: 0,
            above: 1
        }
    );
    f.dioptres[5] = 1.0;
    let e = focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, true).unwrap_err();
    assert!(matches!(e, PatternError::OutOfRange { count: 1, .. }));
    let bad = RampMap::centre(2.0, 0.0);
    assert!(focus_to_increments(&f, &bad, (0.0, 4.0), RampMode::Continuous, false).is_err());
    let (steps, _) =
        focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
    let w = Warp::new(&Matrix3::identity(), (4, 3), &g).unwrap();
    let lut = PhaseLut::linear(8, 256.0).unwrap();
    assert!(matches!(
        render(&g, &w, &steps, 0, &lut, &mut [0u8; 10]),
        Err(PatternError::Size { .. })
    ));
}

/// The SIMD levels this CPU can run, portable first. The build-comparison tests run every one of
/// them whatever `SVAF_SIMD` says; the cap picks the build the rest of the suite runs through
/// the dispatch.
fn runnable_levels() -> Vec<SimdLevel> {
    [SimdLevel::Baseline, SimdLevel::Avx2, SimdLevel::Avx512]
        .into_iter()
        .filter(|l| *l <= simd::detected())
        .collect()
}

/// The stage-1 kernels' AVX2 build against the portable build, bit for bit (steps and counts),
/// on NaN, clipped and in-range values and lengths that leave vector remainders; and the
/// dispatched kernels (the build `SVAF_SIMD` selects) against the portable build.
#[test]
fn stage1_kernels_simd_build_equals_the_portable_build() {
    use super::increments::kernels::{count, steps};
    let src: Vec<f32> = (0..1037)
        .map(|k| match k % 53 {
            0 => f32::NAN,
            1 => -0.7,
            2 => 5.2,
            _ => 4.1 * (k as f32 * 0.37).sin().abs(),
        })
        .collect();
    let (lo, hi) = (0.0f64, 4.0f64);
    let range32 = (lo as f32, hi as f32);
    let (offset, scale) = (2.0, slm::FIXED_ONE_CYCLE / 11.93);
    let mut compared = 0;
    for len in [0, 1, 7, 16, 33, 530, src.len()] {
        let s = &src[..len];
        let want_counts = count::portable(s, range32.0, range32.1);
        let mut want = vec![0u32; len];
        let fused_counts = steps::portable(&mut want, s, offset, scale, (lo, hi), range32);
        assert_eq!(fused_counts, want_counts);
        assert_eq!(count(s, range32.0, range32.1), want_counts);
        let mut got = vec![1u32; len];
        assert_eq!(
            steps(&mut got, s, offset, scale, (lo, hi), range32),
            want_counts
        );
        assert_eq!(got, want, "dispatched build, length {len}");
        #[cfg(target_arch = "x86_64")]
        if simd::detected() >= SimdLevel::Avx2 {
            // SAFETY: this CPU has AVX2 (`simd::detected`).
            let counts = unsafe { count::avx2(s, range32.0, range32.1) };
            assert_eq!(counts, want_counts, "AVX2 counts, length {len}");
            let mut got = vec![1u32; len];
            // SAFETY: as above.
            let counts = unsafe { steps::avx2(&mut got, s, offset, scale, (lo, hi), range32) };
            assert_eq!(counts, want_counts, "AVX2 fused counts, length {len}");
            assert_eq!(got, want, "AVX2 steps, length {len}");
            compared += 1;
        }
    }
    if simd::detected() >= SimdLevel::Avx2 {
        assert!(compared > 0);
    }
}

/// One row job built for `level` (at most [`simd::detected`]) into fresh rows of `job.n`.
fn run_job<T: Copy + Default>(
    job: &RowJob,
    is_lower: bool,
    nrows: usize,
    level: SimdLevel,
    emit: &impl Fn(u32) -> T,
) -> Vec<T> {
    assert!(level <= simd::detected());
    let mut out = vec![T::default(); nrows * job.n];
    let mut rows: Vec<&mut [T]> = out.chunks_mut(job.n).collect();
    match level {
        SimdLevel::Baseline => job.run(is_lower, &mut rows, emit),
        // SAFETY: this CPU has AVX2 (checked above against `simd::detected`).
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => unsafe { job.run_avx2(is_lower, &mut rows, emit) },
        // SAFETY: this CPU has AVX-512 F/BW/VL and AVX2 (as above).
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 => unsafe { job.run_avx512(is_lower, &mut rows, emit) },
        #[cfg(not(target_arch = "x86_64"))]
        _ => unreachable!("no SIMD builds off x86-64"),
    }
    drop(rows);
    out
}

/// Every SIMD build of the row-axis render job (AVX2, AVX-512) against the portable build, bit
/// for bit, on every strip and both halves, for the three outputs: raw phase, grey by shift (the
/// linear-LUT path) and grey by table (the gather path).
#[test]
fn row_job_simd_builds_equal_the_portable_build() {
    let (g, hm) = setup(230, 170);
    let warp = Warp::new(&hm, (60, 50), &g).unwrap();
    let map = RampMap::centre(2.0, 11.93);
    let (steps, _) = focus_to_increments(
        &smooth_focus(60, 50),
        &map,
        (0.0, 4.0),
        RampMode::Continuous,
        false,
    )
    .unwrap();
    let runs = &warp.runs;
    let a = g.anchor.min(g.height - 1);
    let table: Vec<u8> = (0..4096u32).map(|k| (k * 7 % 251) as u8).collect();
    let mut compared = 0;
    for s in 0..runs.nstrips {
        let job = RowJob {
            runs,
            steps: &steps.steps,
            outside: slm::cycles_to_fixed(0.0123),
            anchor: a,
            strip: s,
            n: runs.strip_w.min(g.width - s * runs.strip_w),
        };
        for is_lower in [false, true] {
            let nrows = if is_lower { g.height - a } else { a };
            let base = SimdLevel::Baseline;
            let phase = run_job(&job, is_lower, nrows, base, &|p| p);
            let shift = run_job(&job, is_lower, nrows, base, &|p| (p >> 24) as u8);
            let gather = run_job(&job, is_lower, nrows, base, &|p| table[(p >> 20) as usize]);
            assert!(phase.iter().any(|&p| p != 0));
            for level in runnable_levels() {
                let at = format!("{level:?}, strip {s}, lower {is_lower}");
                assert_eq!(run_job(&job, is_lower, nrows, level, &|p| p), phase, "{at}");
                let got = run_job(&job, is_lower, nrows, level, &|p| (p >> 24) as u8);
                assert_eq!(got, shift, "{at}");
                let got = run_job(&job, is_lower, nrows, level, &|p| table[(p >> 20) as usize]);
                assert_eq!(got, gather, "{at}");
                compared += 1;
            }
        }
    }
    assert!(compared >= 2 * runs.nstrips * runnable_levels().len());
}
