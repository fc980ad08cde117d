//! End to end on simulated data: simulate a PSF stack with known truth, fit it, and check that
//! every parameter is recovered within its uncertainty and that the uncertainty is honest (close
//! to the Cramer-Rao bound, chi2/dof near 1).

use std::sync::Arc;
use svaf_calib::fit::ladder::{
    default_ladder, fit_ladder, holdout_difference, holdout_ladder, Rung,
};

use svaf_calib::fit::{cramer_rao, fit_stack, prepare, FitOptions, SolverKind, StartKind};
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
c0_m2 = 0.0201
focus_offset_d = 1.9
focus_gain_d_per_cpx = 12.3
plate_rotation_rad = -0.015
cp1_radius_m = 0.00605
zernike = { "5" = 0.05, "8" = -0.03 }
[detector]
photons = 100000.0
background_photons = 3.0
read_noise_e = 2.0
dark_offset_adu = 50.0
hot_pixels = 1
seed = SEED
[stack]
depths_d = [1.2, 1.5, 1.8, 2.1, 2.4]
ramps_cpx = [-0.05, 0.0, 0.05]
image_size = 40
pupil_n = 80
render_fft_factor = 8
"#;

fn run(seed: u64) -> (Vec<String>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, f64) {
    let text = TRUTH.replace("SEED", &seed.to_string());
    let dir = std::env::temp_dir().join(format!("svaf-fit-{seed}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, &text).unwrap();
    let truth = Truth::load(&tpath).unwrap();
    simulate(&truth, &text, &dir, false).unwrap();
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: vec![5, 6, 7, 8],
        max_iters: 40,
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    let res = fit_stack(stack.clone(), &opts, Arc::new(|_, _| {})).unwrap();
    let (mut tsys, noll) = truth.system().unwrap();
    tsys.zernike_waves = opts
        .noll
        .iter()
        .map(|j| {
            noll.iter()
                .position(|k| k == j)
                .map(|p| tsys.zernike_waves[p])
                .unwrap_or(0.0)
        })
        .collect();
    let crb = cramer_rao(&stack, &opts, &res, &tsys).unwrap();
    let names = svaf_model::SystemParams::names(&opts.noll);
    let flat = tsys.to_vec();
    let mut out = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        res.chi2_dof,
    );
    for (k, n) in res.names.iter().enumerate() {
        if let Some(i) = names.iter().position(|m| m == n) {
            out.0.push(n.clone());
            out.1.push(res.values[k]);
            out.2.push(res.sigma[k]);
            out.3.push(flat[i]);
            out.4.push(crb[k]);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
    out
}

#[test]
fn recovers_every_parameter_within_its_honest_uncertainty() {
    let (names, values, sigma, truth, crb, chi2) = run(11);
    assert_eq!(
        names.len(),
        9,
        "every system parameter is identifiable here: {names:?}"
    );
    assert!(chi2 > 0.8 && chi2 < 1.3, "chi2/dof {chi2}");
    for i in 0..names.len() {
        let z = (values[i] - truth[i]) / sigma[i];
        assert!(
            z.abs() < 4.0,
            "{}: {} vs truth {} ({z:+.2} sigma)",
            names[i],
            values[i],
            truth[i]
        );
        let ratio = sigma[i] / crb[i];
        assert!(
            ratio > 0.8 && ratio < 1.25,
            "{}: sigma {} vs Cramer-Rao {} (x{ratio:.2})",
            names[i],
            sigma[i],
            crb[i]
        );
    }
}

#[test]
fn model_ladder_picks_the_terms_the_data_hold() {
    // The truth has astigmatism (5) and coma (8) only: the ladder must prefer z5-8 over the
    // defocus-only model (misfit) and over z5-11 / z5-22 (terms the data do not need).
    let text = TRUTH.replace("SEED", "5");
    let dir = std::env::temp_dir().join(format!("svaf-ladder-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, &text).unwrap();
    simulate(&Truth::load(&tpath).unwrap(), &text, &dir, false).unwrap();
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: vec![],
        max_iters: 40,
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    let (fits, best) = fit_ladder(&stack, &opts, &default_ladder(), Arc::new(|_, _| {})).unwrap();
    let names: Vec<String> = fits
        .iter()
        .map(|f| format!("{}: BIC {:.1}", f.rung.name, f.bic))
        .collect();
    assert_eq!(fits[best].rung.name, "z5-8", "{names:?}");
    // The geometric rung (rays) cannot describe diffraction-limited PSFs near focus. It is
    // fitted by NLopt's BOBYQA.
    #[cfg(feature = "nlopt")]
    {
        let geo =
            svaf_calib::fit::ladder::fit_geometric(&stack, &opts, Arc::new(|_, _| {})).unwrap();
        assert!(geo.chi2.is_finite() && geo.values.iter().all(|v| v.is_finite()));
        assert!(
            geo.bic - fits[best].bic > 10.0,
            "geometric BIC {} vs chosen {}",
            geo.bic,
            fits[best].bic
        );
    }
    assert!(
        fits[0].bic - fits[best].bic > 10.0,
        "defocus-only must be strongly rejected: {names:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
}

/// Simulate `TRUTH` with its Zernike line replaced by `zernike`, fit the rungs `names` of the
/// default ladder and validate them on 3 held-out folds.
fn ladder_with_holdout(
    zernike: &str,
    seed: u64,
    names: &[&str],
) -> (
    Vec<svaf_calib::fit::ladder::RungFit>,
    usize,
    svaf_calib::fit::ladder::HoldOutSelection,
) {
    let text = TRUTH
        .replace(r#"zernike = { "5" = 0.05, "8" = -0.03 }"#, zernike)
        .replace("SEED", &seed.to_string());
    assert!(text.contains(zernike));
    let dir = std::env::temp_dir().join(format!("svaf-holdout-{seed}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, &text).unwrap();
    simulate(&Truth::load(&tpath).unwrap(), &text, &dir, false).unwrap();
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: vec![],
        max_iters: 40,
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    let rungs: Vec<Rung> = default_ladder()
        .into_iter()
        .filter(|r| names.contains(&r.name.as_str()))
        .collect();
    assert_eq!(rungs.len(), names.len());
    let (fits, best) = fit_ladder(&stack, &opts, &rungs, Arc::new(|_, _| {})).unwrap();
    let h = holdout_ladder(&stack, &opts, &fits, 3, &|_| {}).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
    // Every frame is predicted by every rung, and predicting is worse than fitting.
    for (f, r) in fits.iter().zip(&h.rungs) {
        assert_eq!(r.n_frames, stack.frames.len(), "{}", f.rung.name);
        assert!(
            r.chi2 > f.chi2,
            "{}: held-out chi2 {} vs in-sample {}",
            f.rung.name,
            r.chi2,
            f.chi2
        );
    }
    (fits, best, h)
}

#[test]
fn held_out_frames_prefer_the_terms_the_data_hold() {
    // Truth with terms up to Noll 11: held-out frames must prefer z5-11 over defocus only
    // (far beyond the noise of the comparison) and over z5-8, and agree with BIC.
    let (fits, best, h) = ladder_with_holdout(
        r#"zernike = { "5" = 0.05, "6" = -0.02, "7" = 0.03, "8" = -0.03, "9" = 0.02, "10" = -0.02, "11" = 0.03 }"#,
        31,
        &["defocus", "z5-8", "z5-11"],
    );
    let table: Vec<String> = fits
        .iter()
        .zip(&h.rungs)
        .zip(&h.delta_vs_best)
        .map(|((f, r), d)| {
            format!(
                "{}: held-out {:.1} ({:+.1} +- {:.1})",
                f.rung.name, r.chi2, d.0, d.1
            )
        })
        .collect();
    eprintln!("held-out, truth up to Noll 11: {table:?}");
    assert_eq!(fits[h.best].rung.name, "z5-11", "{table:?}");
    assert_eq!(h.best, best, "held-out and BIC choices: {table:?}");
    let (d, se) = holdout_difference(&h.rungs[0], &h.rungs[h.best]);
    // The standard error is over frames (the misfit sits in the in-focus frames, so it is far
    // larger than the pixel noise of the difference); 3.8 on this seed.
    assert!(d > 3.0 * se && se > 0.0, "defocus vs z5-11: {d} +- {se}");
}

#[test]
fn held_out_frames_do_not_prefer_terms_the_data_lack() {
    // No aberrations: the largest rung must not predict held-out frames better than defocus
    // only by more than two standard errors of the comparison.
    let (fits, _, h) = ladder_with_holdout("zernike = {}", 33, &["defocus", "z5-22"]);
    let (d, se) = holdout_difference(&h.rungs[0], &h.rungs[1]);
    eprintln!(
        "held-out, no aberrations: defocus {:.1}, z5-22 {:.1}, difference {d:+.1} +- {se:.1}",
        h.rungs[0].chi2, h.rungs[1].chi2
    );
    assert!(
        d < 2.0 * se,
        "defocus minus z5-22 held-out chi2 {d:.1} +- {se:.1} ({} vs {})",
        fits[0].rung.name,
        fits[1].rung.name
    );
}

#[test]
fn adjoint_gradient_of_the_stack_cost_equals_the_normal_equations_gradient() {
    // Two independent paths to dC/dp: the backward passes (used by L-BFGS) and J^T W r from the
    // forward-mode Jacobian (used by Levenberg-Marquardt).
    let text = TRUTH.replace("SEED", "9");
    let dir = std::env::temp_dir().join(format!("svaf-grad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let tpath = dir.with_extension("toml");
    std::fs::write(&tpath, &text).unwrap();
    simulate(&Truth::load(&tpath).unwrap(), &text, &dir, false).unwrap();
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: vec![5, 8],
        max_iters: 1,
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    let problem = svaf_calib::fit::stack_problem_at_start(&stack, &opts).unwrap();
    let p = nalgebra::DVector::from_fn(problem.n_params(), |i, _| 0.3 * ((i as f64) * 0.7).sin());
    let adj = problem.adjoint_gradient(&p).unwrap();
    let ne = problem.normal_equations(&p, false).unwrap();
    let scale = ne.jtr.amax();
    for i in 0..adj.len() {
        assert!(
            (adj[i] - ne.jtr[i]).abs() <= 1e-8 * scale,
            "entry {i}: adjoint {} vs J^T W r {}",
            adj[i],
            ne.jtr[i]
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_file(&tpath).unwrap();
}

/// A simulated stack of `TRUTH` in a temporary folder; removed by [`Simulated::drop`].
struct Simulated {
    dir: std::path::PathBuf,
    tpath: std::path::PathBuf,
}

impl Simulated {
    fn new(seed: u64, tag: &str) -> Self {
        Self::from_truth(TRUTH, seed, tag)
    }

    fn from_truth(truth: &str, seed: u64, tag: &str) -> Self {
        let text = truth.replace("SEED", &seed.to_string());
        let dir = std::env::temp_dir().join(format!("svaf-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let tpath = dir.with_extension("toml");
        std::fs::write(&tpath, &text).unwrap();
        simulate(&Truth::load(&tpath).unwrap(), &text, &dir, false).unwrap();
        Self { dir, tpath }
    }
}

impl Drop for Simulated {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
        let _ = std::fs::remove_file(&self.tpath);
    }
}

fn small_opts(noll: Vec<usize>) -> FitOptions {
    FitOptions {
        pupil_n: 80,
        crop: 40,
        noll,
        max_iters: 60,
        ..Default::default()
    }
}

/// (value, sigma) of a named parameter.
fn get(r: &svaf_calib::fit::FitResult, name: &str) -> (f64, f64) {
    let k = r.names.iter().position(|n| n == name).expect(name);
    (r.values[k], r.sigma[k])
}

const MAP: [&str; 3] = ["c0_m2", "focus_offset_d", "focus_gain_d_per_cpx"];

#[test]
fn converges_from_nominal_values_far_from_the_truth() {
    // The issue's start: nominal C0 off by +-30 %, offset by +-1 D, gain by +-20 %, zero
    // aberrations. Every corner of that box must reach the optimum the fit finds from the
    // truth's own nominal values (same data), within a tenth of a sigma.
    let sim = Simulated::new(21, "far");
    let opts = small_opts(vec![5, 8]);
    let base = prepare(&sim.dir, &opts).unwrap();
    let (c0, off, gain) = (0.0201, 1.9, 12.3);
    let fit_from = |fc: f64, do_: f64, fg: f64, start: StartKind| {
        let mut s = base.clone();
        s.manifest.optics.c0_m2 = c0 * fc;
        s.manifest.optics.focus_offset_d = Some(off + do_);
        s.manifest.optics.focus_gain_d_per_cpx = Some(gain * fg);
        let o = FitOptions {
            start,
            max_evals: 400,
            ..opts.clone()
        };
        fit_stack(s, &o, Arc::new(|_, _| {})).unwrap()
    };
    let reference = fit_from(1.0, 0.0, 1.0, StartKind::Nominal);
    assert!(
        reference.chi2_dof < 1.3,
        "reference chi2/dof {}",
        reference.chi2_dof
    );
    for fc in [0.7, 1.3] {
        for do_ in [-1.0, 1.0] {
            for fg in [0.8, 1.2] {
                let r = fit_from(fc, do_, fg, StartKind::Coarse);
                for n in MAP {
                    let (v, _) = get(&r, n);
                    let (v0, s0) = get(&reference, n);
                    assert!(
                        ((v - v0) / s0).abs() < 0.1,
                        "start C0 x{fc}, offset {do_:+} D, gain x{fg}: {n} = {v} vs {v0} (sigma {s0})"
                    );
                }
            }
        }
    }
    // The global start (NLopt MLSL) reaches it too from the farthest corner without the data's
    // coarse focus map.
    #[cfg(feature = "nlopt")]
    {
        let r = fit_from(1.3, 1.0, 1.2, StartKind::Global);
        for n in MAP {
            let (v, _) = get(&r, n);
            let (v0, s0) = get(&reference, n);
            assert!(
                ((v - v0) / s0).abs() < 0.1,
                "global start: {n} = {v} vs {v0} (sigma {s0})"
            );
        }
    }
}

#[test]
#[cfg(feature = "nlopt")]
fn derivative_free_bobyqa_reaches_the_levenberg_marquardt_optimum() {
    // BOBYQA (no derivatives in its iterations, whitened by the Fisher information at the
    // start) must reach LM's optimum from the same start: every system parameter and the source
    // position within 0.25 of LM's sigma (0.00-0.09 over seeds 1-5 and 23), and the same chi2. Before the whitening it stopped with
    // C0 12.6 sigma and the source's y 17 sigma away (chi2/dof 1.0561 vs 1.0437).
    let sim = Simulated::new(23, "bobyqa");
    let opts = small_opts(vec![5, 8]);
    let stack = prepare(&sim.dir, &opts).unwrap();
    let lm = fit_stack(stack.clone(), &opts, Arc::new(|_, _| {})).unwrap();
    let bo = fit_stack(
        stack,
        &FitOptions {
            solver: SolverKind::NloptBobyqa,
            ..opts
        },
        Arc::new(|_, _| {}),
    )
    .unwrap();
    assert!(
        (bo.chi2_dof - lm.chi2_dof).abs() <= 1e-4 * lm.chi2_dof,
        "BOBYQA chi2/dof {} vs LM {}",
        bo.chi2_dof,
        lm.chi2_dof
    );
    let mut compared = 0;
    for (k, n) in lm.names.iter().enumerate() {
        if n.ends_with(".amplitude") || n.ends_with(".background") {
            continue;
        }
        let (v, _) = get(&bo, n);
        let z = (v - lm.values[k]) / lm.sigma[k];
        assert!(
            z.abs() < 0.25,
            "{n}: BOBYQA {v} vs LM {} ({z:+.3} LM sigma)",
            lm.values[k]
        );
        compared += 1;
    }
    assert_eq!(
        compared,
        5 + 2 + 1 + 2,
        "5 scalars, 2 Zernikes, the object-space defocus scale, the source: {:?}",
        lm.names
    );
}

#[test]
#[cfg(not(feature = "nlopt"))]
fn without_nlopt_its_solvers_the_global_start_and_the_geometric_rung_are_typed_errors() {
    // A build without the `nlopt` feature keeps the solver and start kinds; asking for them
    // gives `FitError::MissingFeature` naming the feature, not a panic or a silent fallback.
    use svaf_calib::fit::FitError;
    let sim = Simulated::new(27, "no-nlopt");
    let opts = small_opts(vec![5]);
    let stack = prepare(&sim.dir, &opts).unwrap();
    let missing = |r: Result<(), FitError>, what: &str| match r {
        Err(FitError::MissingFeature { feature, what: w }) => {
            assert_eq!(feature, "nlopt", "{what}");
            assert!(w.contains(what), "{w} vs {what}");
        }
        other => panic!("{what}: expected MissingFeature, got {other:?}"),
    };
    for (solver, what) in [
        (SolverKind::NloptLbfgs, "nlopt-lbfgs"),
        (SolverKind::NloptBobyqa, "nlopt-bobyqa"),
    ] {
        let o = FitOptions {
            solver,
            ..opts.clone()
        };
        missing(
            fit_stack(stack.clone(), &o, Arc::new(|_, _| {})).map(|_| ()),
            what,
        );
    }
    let o = FitOptions {
        start: StartKind::Global,
        ..opts.clone()
    };
    missing(
        fit_stack(stack.clone(), &o, Arc::new(|_, _| {})).map(|_| ()),
        "global start",
    );
    missing(
        svaf_calib::fit::ladder::fit_geometric(&stack, &opts, Arc::new(|_, _| {})).map(|_| ()),
        "BOBYQA",
    );
    let problem = svaf_calib::fit::stack_problem_at_start(&stack, &opts).unwrap();
    missing(
        svaf_calib::fit::global::global_start(
            &problem,
            svaf_calib::fit::global::GlobalBox::default(),
            100,
            &|_, _| {},
        )
        .map(|_| ()),
        "MLSL",
    );
    let e = fit_stack(
        stack,
        &FitOptions {
            solver: SolverKind::NloptBobyqa,
            ..opts
        },
        Arc::new(|_, _| {}),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`nlopt` cargo feature"), "{e}");
}

#[test]
fn variable_projection_solves_amplitude_and_background_exactly() {
    // At the projected point the full cost equals the projected cost, and moving any frame's
    // amplitude or background away from it raises the cost (the 2x2 solve is the minimum).
    let sim = Simulated::new(25, "varpro");
    let opts = small_opts(vec![5]);
    let stack = prepare(&sim.dir, &opts).unwrap();
    let problem = svaf_calib::fit::stack_problem_at_start(&stack, &opts).unwrap();
    let proj = svaf_calib::fit::global::Projected::new(&problem);
    let q: Vec<f64> = (0..proj.n())
        .map(|i| 0.2 * ((i as f64) * 1.3).cos())
        .collect();
    let (p, c) = proj.expand(&q).unwrap();
    let full = problem.cost_of(&p).unwrap();
    assert!((full - c).abs() <= 1e-9 * c, "projected {c} vs full {full}");
    for k in proj.n()..p.len() {
        for h in [-1e-3, 1e-3] {
            let mut p2 = p.clone();
            p2[k] += h;
            assert!(
                problem.cost_of(&p2).unwrap() > full,
                "parameter {k} step {h}"
            );
        }
    }
}

#[test]
fn the_verdict_flags_an_objective_off_its_nominal_focal_length_when_the_scale_is_held() {
    // Rendered with the true objective 4 % longer than the manifest's nominal 40 mm (the
    // object-space defocus scale 8 % off): with the scale held at its nominal value the model
    // cannot fit and the verdict must say so; fitted (the default), it fits at the noise floor.
    // A fit cut off at one iteration must say it did not converge.
    use svaf_calib::fit::quality::FitQuality;
    let off = TRUTH.replace(
        "cp1_radius_m = 0.00605",
        "cp1_radius_m = 0.00605\nobjective_focal_mm = 41.6",
    );
    let opts = small_opts(vec![5, 6, 7, 8]);
    let held = FitOptions {
        fit_object_defocus_scale: false,
        ..opts.clone()
    };
    let nominal = Simulated::new(31, "verdict-nominal");
    let r = fit_stack(
        prepare(&nominal.dir, &held).unwrap(),
        &held,
        Arc::new(|_, _| {}),
    )
    .unwrap();
    assert_eq!(r.quality.quality, FitQuality::Ok, "{:?}", r.quality);
    assert_eq!(r.calibration.quality(), Some("ok"));
    assert!(r.calibration.check_quality().is_ok());
    let cut = FitOptions {
        max_iters: 1,
        ..opts.clone()
    };
    let r1 = fit_stack(
        prepare(&nominal.dir, &cut).unwrap(),
        &cut,
        Arc::new(|_, _| {}),
    )
    .unwrap();
    assert!(!r1.converged);
    assert!(
        r1.quality
            .failures
            .iter()
            .any(|f| f.check == FitQuality::NotConverged),
        "{:?}",
        r1.quality
    );
    assert!(r1.calibration.check_quality().is_err());
    let bent = Simulated::from_truth(&off, 31, "verdict-objective");
    let r = fit_stack(
        prepare(&bent.dir, &held).unwrap(),
        &held,
        Arc::new(|_, _| {}),
    )
    .unwrap();
    assert_eq!(
        r.quality.quality,
        FitQuality::ModelInadequate,
        "{:?}",
        r.quality
    );
    assert!(r.chi2_dof > opts.quality_limits.max_chi2_dof);
    assert!((r.quality.sigma_inflation - r.chi2_dof.sqrt()).abs() < 1e-12);
    let e = r.calibration.check_quality().unwrap_err();
    assert_eq!(e.quality, "model_inadequate");
    assert!(e.details.contains("chi2/dof"), "{}", e.details);
    // Fitted, the scale absorbs it: ok, and the file's optics carry the fitted objective.
    let r = fit_stack(
        prepare(&bent.dir, &opts).unwrap(),
        &opts,
        Arc::new(|_, _| {}),
    )
    .unwrap();
    assert_eq!(r.quality.quality, FitQuality::Ok, "{:?}", r.quality);
    let (k, k_s) = get(&r, svaf_calib::fit::OBJECT_DEFOCUS_SCALE);
    let k_true = (41.6f64 / 40.0).powi(2);
    assert!((k - k_true).abs() < 3.0 * k_s, "{k} +- {k_s} vs {k_true}");
    let f_fit = r.calibration.optics.objective_focal_m;
    assert!((f_fit - 0.04 * k.sqrt()).abs() < 1e-12, "{f_fit}");
    // The calibration file alone reproduces the fit's own model of every frame: its optics and
    // object-space parameters against the fit's nominal model at (k D, k offset, k gain).
    let stack = prepare(&bent.dir, &opts).unwrap();
    let (optics, sys, noll) =
        svaf_calib::calibrated_model::calibrated_system(&r.calibration, None).unwrap();
    assert_eq!(noll, opts.noll);
    let spectrum = svaf_model::Spectrum::mono(optics.wavelength_m);
    let sampling = opts.sampling(stack.crop);
    let from_file = svaf_model::PupilPsf::new(optics, sampling, spectrum.clone(), &noll).unwrap();
    let nominal_optics = stack.manifest.optics_config();
    let fitted = svaf_model::PupilPsf::new(nominal_optics, sampling, spectrum, &noll).unwrap();
    use svaf_model::PsfModel;
    for f in &stack.frames {
        let s = r.unpacked.sources[f.source];
        let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
        let scaled = svaf_model::Frame {
            object_d: f.frame.object_d * r.unpacked.object_defocus_scale,
            ..f.frame
        };
        let a = fitted
            .forward(
                &r.unpacked.model_sys,
                &scaled,
                centre,
                &mut Default::default(),
            )
            .unwrap();
        let b = from_file
            .forward(&sys, &f.frame, centre, &mut Default::default())
            .unwrap();
        let peak = a.iter().cloned().fold(0.0, f64::max);
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-9 * peak,
            "{}: {worst:e} of peak {peak:e}",
            f.file
        );
    }
}

#[test]
fn the_defocus_scale_is_the_objective_focal_length_and_its_gradient_matches_differences() {
    // The fit evaluates the object-space defocus scale k as (k D, k offset, k gain) in the
    // nominal model. That must equal the model built with the objective sqrt(k) times longer,
    // and the scale's Jacobian column must match central differences of the plain cost.
    use svaf_model::{PsfModel, PupilPsf, Spectrum};
    let sim = Simulated::new(41, "defocus-scale");
    let opts = small_opts(vec![5, 8]);
    let stack = prepare(&sim.dir, &opts).unwrap();
    let mut problem = svaf_calib::fit::stack_problem_at_start(&stack, &opts).unwrap();
    let names = problem.names();
    let ks = names
        .iter()
        .position(|n| n == svaf_calib::fit::OBJECT_DEFOCUS_SCALE)
        .expect("the scale is a fit parameter");
    let k = 1.0813;
    problem.theta0[ks] = k;
    let p = nalgebra::DVector::from_fn(problem.n_params(), |i, _| 0.2 * ((i as f64) * 1.3).cos());
    let u = problem.unpack(&p);
    assert!((u.object_defocus_scale - (k + problem.scale[ks] * p[ks])).abs() < 1e-15);
    let mut optics = stack.manifest.optics_config();
    optics.objective_focal_m *= u.object_defocus_scale.sqrt();
    let direct = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )
    .unwrap();
    for a in [0, problem.active.len() / 2, problem.active.len() - 1] {
        let f = &stack.frames[problem.active[a]];
        let s = u.sources[f.source];
        let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
        let want = direct
            .forward(&u.sys, &f.frame, centre, &mut Default::default())
            .unwrap();
        let got = problem.model_frame(&u, a).unwrap();
        let peak = want.iter().fold(0.0f64, |m, v| m.max(*v));
        for (g, w) in got.iter().zip(&want) {
            let w = u.amp[a] * w + u.bg[a];
            assert!(
                (g - w).abs() <= 1e-9 * u.amp[a] * peak,
                "frame {a}: {g} vs {w}"
            );
        }
    }
    let ne = problem.normal_equations(&p, false).unwrap();
    let adj = problem.adjoint_gradient(&p).unwrap();
    for i in [ks, 0, 1, 2] {
        let h = 1e-4;
        let mut pp = p.clone();
        pp[i] += h;
        let cp = problem.cost_of(&pp).unwrap();
        pp[i] -= 2.0 * h;
        let cm = problem.cost_of(&pp).unwrap();
        let fd = (cp - cm) / (2.0 * h);
        let tol = 1e-5 * fd.abs().max(ne.jtr.amax() * 1e-3);
        assert!(
            (ne.jtr[i] - fd).abs() <= tol,
            "{}: J^T W r {} vs differences {fd}",
            names[i],
            ne.jtr[i]
        );
        assert!(
            (adj[i] - fd).abs() <= tol,
            "{}: adjoint {} vs differences {fd}",
            names[i],
            adj[i]
        );
    }
}

/// The bench the issue describes: an objective 3-5 % off its nominal focal length, C0 3-10 %
/// and CP1's radius 5 % off their nominal values, fitted from the default start.
fn off_nominal_truth(seed: u64) -> String {
    let t = seed as f64;
    let objective = 40.0 * (1.03 + 0.02 * ((t * 0.37).fract()));
    let c0 = 0.019337
        * (1.0
            + if seed.is_multiple_of(2) { 1.0 } else { -1.0 }
                * (0.03 + 0.07 * ((t * 0.61).fract())));
    let cp1 = 6.25e-3 * if seed.is_multiple_of(3) { 1.05 } else { 0.95 };
    TRUTH
        .replace("c0_m2 = 0.0201", &format!("c0_m2 = {c0:.6}"))
        .replace(
            "cp1_radius_m = 0.00605",
            &format!("cp1_radius_m = {cp1:.7}\nobjective_focal_mm = {objective:.4}"),
        )
}

#[test]
#[ignore = "slow: 24 seeded fits for the coverage statistic; .ci/run runs it"]
fn a_bench_off_its_nominal_objective_c0_and_cp1_is_recovered_within_two_sigma() {
    let opts = small_opts(vec![5, 6, 7, 8]);
    let seeds: Vec<u64> = (101..125).collect();
    let mut within = [0usize; 3];
    for &seed in &seeds {
        let text = off_nominal_truth(seed);
        let sim = Simulated::from_truth(&text, seed, &format!("offnom-{seed}"));
        let truth = Truth::load(&sim.tpath).unwrap();
        let (sys, _) = truth.system().unwrap();
        let r = fit_stack(
            prepare(&sim.dir, &opts).unwrap(),
            &opts,
            Arc::new(|_, _| {}),
        )
        .unwrap();
        assert_eq!(
            r.quality.quality,
            svaf_calib::fit::quality::FitQuality::Ok,
            "seed {seed}: {:?}",
            r.quality
        );
        let (c0, c0_s) = get(&r, "c0_m2");
        let (gain, gain_s) = get(&r, "focus_gain_d_per_cpx");
        let (off, off_s) = get(&r, "focus_offset_d");
        let (k, _) = get(&r, svaf_calib::fit::OBJECT_DEFOCUS_SCALE);
        assert!(
            (c0 / sys.c0_m2 - 1.0).abs() < 0.03,
            "seed {seed}: C0 {c0} vs {}",
            sys.c0_m2
        );
        assert!(
            (gain / sys.focus_gain_d_per_cpx - 1.0).abs() < 0.003,
            "seed {seed}: gain {gain} vs {}",
            sys.focus_gain_d_per_cpx
        );
        assert!(
            (off - sys.focus_offset_d).abs() < 0.01,
            "seed {seed}: offset {off} vs {}",
            sys.focus_offset_d
        );
        assert!(
            (k / truth.object_defocus_scale() - 1.0).abs() < 0.01,
            "seed {seed}: scale {k}"
        );
        for (j, (v, s, t)) in [
            (c0, c0_s, sys.c0_m2),
            (gain, gain_s, sys.focus_gain_d_per_cpx),
            (off, off_s, sys.focus_offset_d),
        ]
        .into_iter()
        .enumerate()
        {
            within[j] += usize::from((v - t).abs() <= 2.0 * s);
        }
    }
    for (j, name) in ["C0", "gain", "offset"].iter().enumerate() {
        assert!(
            within[j] * 10 >= seeds.len() * 9,
            "{name}: within 2 sigma in {} of {} seeds",
            within[j],
            seeds.len()
        );
    }
}
