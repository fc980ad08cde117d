//! The fast Levenberg-Marquardt path of `fit_stack` (chord steps, matrices from the
//! Nyquist-rate model before the settling step, fused cost and gradient) against its slow twin
//! `fit_stack_reference` (a full Jacobian of the fit's own model at every accepted point): the
//! same optimum and the same uncertainty, on a simulated stack rendered at 8x and fitted at the
//! default 3x.

use std::sync::Arc;
use svaf_calib::fit::{build_problem, fit_stack, fit_stack_reference, prepare, start, FitOptions};
use svaf_calib::simulate::{simulate, Truth};

const TRUTH: &str = r#"
kind = "psf_stack"
[optics]
wavelength_nm = 530.0
relay_focal_mm = 85.0
objective_focal_mm = 40.0
c0_m2 = 0.019337
stop_radius_mm = 6.25
plate_aperture_radius_mm = 6.25
[camera]
pixel_pitch_um = 3.72
bit_depth = 16
[slm]
pixel_pitch_um = 3.74
[truth]
c0_m2 = 0.0199
focus_offset_d = 2.0
focus_gain_d_per_cpx = 11.6
plate_rotation_rad = 0.02
cp1_radius_m = 0.0061
zernike = { "5" = 0.04, "7" = -0.03, "8" = 0.02, "11" = 0.03 }
[detector]
photons = 100000.0
background_photons = 5.0
read_noise_e = 2.0
dark_offset_adu = 100.0
seed = 7
[stack]
depths_d = [1.2, 1.5, 1.8, 2.1, 2.4, 2.7]
ramps_cpx = [-0.05, 0.0, 0.05]
image_size = 40
pupil_n = 80
render_fft_factor = 8
"#;

/// The simulated stack in a temporary folder (removed by the caller).
fn simulated(tag: &str) -> (std::path::PathBuf, std::path::PathBuf) {
    let dir = std::env::temp_dir().join(format!("svaf-shortcut-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, TRUTH).unwrap();
    simulate(&Truth::load(&tpath).unwrap(), TRUTH, &dir, false).unwrap();
    (dir, tpath)
}

/// The fused cost and gradient against the cost and the adjoint gradient evaluated apart, and
/// the start's cost (from the sampling guard's passes) against the problem's cost at `p = 0`.
#[test]
fn fused_cost_and_gradient_and_the_start_cost_equal_their_separate_evaluations() {
    let (dir, tpath) = simulated("fused-cost");
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: (5..=8).collect(),
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
    let st = start(&stack, &opts).unwrap();
    let n_sys = 5 + opts.noll.len();
    let problem = build_problem(&stack, &opts, &st, (0..n_sys).collect()).unwrap();
    let p0 = nalgebra::DVector::zeros(problem.n_params());
    let c0 = problem.cost_of(&p0).unwrap();
    let sc = st.cost().expect("computed by start");
    assert!((sc - c0).abs() <= 1e-12 * c0, "{sc} vs {c0}");
    let p = nalgebra::DVector::from_fn(problem.n_params(), |i, _| 0.3 * ((i as f64) * 0.7).sin());
    let (c, g) = problem.cost_and_gradient(&p).unwrap();
    let c_ref = problem.cost_of(&p).unwrap();
    let g_ref = problem.adjoint_gradient(&p).unwrap();
    assert!((c - c_ref).abs() <= 1e-12 * c_ref, "{c} vs {c_ref}");
    assert!((&g - &g_ref).norm() <= 1e-12 * g_ref.norm());
}

#[test]
fn fast_levenberg_marquardt_reaches_the_reference_optimum_and_sigma() {
    let dir = std::env::temp_dir().join(format!("svaf-shortcuts-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, TRUTH).unwrap();
    simulate(&Truth::load(&tpath).unwrap(), TRUTH, &dir, false).unwrap();
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: (5..=11).collect(),
        max_iters: 60,
        ..Default::default()
    };
    assert_eq!(
        opts.fft_factor, 3,
        "the shortcut applies above the Nyquist rate"
    );
    let stack = prepare(&dir, &opts).unwrap();
    let fast = fit_stack(stack.clone(), &opts, Arc::new(|_, _| {})).unwrap();
    let slow = fit_stack_reference(stack, &opts, Arc::new(|_, _| {})).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
    // The fast path ran: coarse matrices were used, and the reference used none.
    assert!(fast.calibration.fit["coarse_assemblies"].as_u64().unwrap() >= 1);
    assert_eq!(slow.calibration.fit["coarse_assemblies"].as_u64(), Some(0));
    assert_eq!(slow.calibration.fit["chord_steps"].as_u64(), Some(0));
    assert_eq!(fast.names, slow.names);
    // Tolerances: 0.01 sigma in the values, 0.5 % in sigma (both take the Fisher information
    // within the settling step of the optimum, measured 0.17 % apart here; one from the
    // Nyquist-rate model differs by up to 2.5 % on the benchmark stack).
    let (mut max_dv, mut max_ds) = (0.0f64, 0.0f64);
    for (k, name) in slow.names.iter().enumerate() {
        let dv = (fast.values[k] - slow.values[k]) / slow.sigma[k];
        let ds = fast.sigma[k] / slow.sigma[k] - 1.0;
        assert!(dv.abs() < 0.01, "{name}: values differ by {dv} sigma");
        assert!(ds.abs() < 0.005, "{name}: sigmas differ by {ds}");
        (max_dv, max_ds) = (max_dv.max(dv.abs()), max_ds.max(ds.abs()));
    }
    eprintln!("largest differences: {max_dv:.2e} sigma in value, {max_ds:.2e} in sigma");
    assert!((fast.chi2_dof - slow.chi2_dof).abs() < 1e-6 * slow.chi2_dof);
}
