//! Dot grids end to end on simulated data: the field terms are recovered within their honest
//! uncertainty; the chain-rule Jacobian of the field terms and dot positions matches finite
//! differences; bad input and unidentifiable field terms are reported.

use nalgebra::DVector;
use std::path::PathBuf;
use std::sync::Arc;
use svaf_calib::calibration::Estimate;
use svaf_calib::fit::dotgrid::{
    cramer_rao_grid, field_geometry_check, fit_dot_grid, prepare_dot_grid, DotGridOptions,
    GridProblem,
};
use svaf_calib::fit::field::{curvature_d_per_px2, FieldModel, Seidel};
use svaf_calib::fit::FitError;
use svaf_calib::simulate::{simulate, Truth};
use svaf_calib::simulate_dotgrid::dot_positions;
use svaf_model::{Frame, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams};

const TRUTH: &str = r#"
kind = "dot_grid"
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
zernike = { "5" = 0.03, "8" = 0.02 }
[field]
z4_h2 = 0.3
z5_2hxhy = 0.06
z6_hx2_hy2 = 0.08
z7_hy = 0.05
z8_hx = -0.04
[grid]
dots = [NX, NY]
spacing_px = SPACING
jitter_px = 0.5
render_crop = 40
render_fft_factor = 4
[detector]
photons = PHOTONS
background_photons = 3.0
read_noise_e = 2.0
dark_offset_adu = 50.0
hot_pixels = 1
seed = SEED
[stack]
depths_d = [1.8, 1.93, 2.07, 2.2]
ramps_cpx = [-0.015, 0.0, 0.015]
image_size = SIZE
pupil_n = 64
"#;

fn opts() -> DotGridOptions {
    DotGridOptions {
        pupil_n: 64,
        fft_factor: 4,
        crop: 32,
        noll: vec![5, 6, 7, 8],
        max_iters: 30,
        ..Default::default()
    }
}

/// Simulate a grid into a fresh temporary folder; returns (folder, truth text).
fn simulate_grid(
    tag: &str,
    dots: [usize; 2],
    spacing: f64,
    size: usize,
    photons: f64,
    seed: u64,
) -> (PathBuf, String) {
    let text = TRUTH
        .replace("NX", &dots[0].to_string())
        .replace("NY", &dots[1].to_string())
        .replace("SPACING", &format!("{spacing:.1}"))
        .replace("SIZE", &size.to_string())
        .replace("PHOTONS", &format!("{photons:.1}"))
        .replace("SEED", &seed.to_string());
    let dir = std::env::temp_dir().join(format!("svaf-dotgrid-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let truth: Truth = toml::from_str(&text).unwrap();
    simulate(&truth, &text, &dir, false).unwrap();
    (dir, text)
}

#[test]
fn recovers_the_field_terms_within_two_sigma_of_the_truth() {
    let (dir, text) = simulate_grid("fit", [3, 3], 48.0, 144, 1e5, 3);
    let truth: Truth = toml::from_str(&text).unwrap();
    let o = opts();
    let grid = prepare_dot_grid(&dir, &o).unwrap();
    assert_eq!(grid.dots.len(), 9);
    // Detection: every dot within half a pixel of its true position.
    let true_dots = dot_positions(&truth).unwrap();
    for d in &grid.dots {
        let near = true_dots
            .iter()
            .map(|t| ((t[0] - d.xy0[0]).powi(2) + (t[1] - d.xy0[1]).powi(2)).sqrt())
            .fold(f64::MAX, f64::min);
        assert!(near < 0.5, "dot at {:?} is {near} px from the truth", d.xy0);
    }
    let res = fit_dot_grid(grid.clone(), &o, Arc::new(|_, _| {})).unwrap();
    assert!(
        res.not_identifiable.is_empty(),
        "{:?}",
        res.not_identifiable
    );
    let (sys, noll) = truth.system().unwrap();
    let field = truth.field.clone().unwrap().coefs();
    let crb = cramer_rao_grid(&o, &res, &sys, &noll, &field).unwrap();
    assert!(
        (0.9..1.15).contains(&res.chi2_dof),
        "chi2/dof {}",
        res.chi2_dof
    );
    let names = Seidel.names();
    for (t, name) in names.iter().enumerate() {
        let k = res
            .names
            .iter()
            .position(|n| *n == format!("field.{name}"))
            .unwrap();
        let err = (res.values[k] - field[t]) / res.sigma[k];
        assert!(
            err.abs() < 2.0,
            "{name}: {} vs truth {} ({err:+.2} sigma)",
            res.values[k],
            field[t]
        );
        let ratio = res.sigma[k] / crb[k];
        eprintln!(
            "{name}: {:+.5} +- {:.5} (truth {:+.5}, {err:+.2} sigma, sigma/CRB {ratio:.3})",
            res.values[k], res.sigma[k], field[t]
        );
        assert!(
            (0.9..1.25).contains(&ratio),
            "{name}: sigma / CRB = {ratio}"
        );
        match res.calibration.field_terms.zernike_field_waves[*name] {
            Estimate::Value { value, .. } => assert_eq!(value, res.values[k]),
            _ => panic!("{name} should be identified"),
        }
    }
    // The static system within 3 sigma (a looser bound: twelve parameters on one seed).
    for (k, name) in res.names.iter().enumerate().take(res.free_sys.len()) {
        let i = SystemParams::names(&o.model_noll())
            .iter()
            .position(|n| n == name)
            .unwrap();
        let tv = if i < 5 {
            sys.to_vec()[i]
        } else {
            let j = o.model_noll()[i - 5];
            noll.iter()
                .position(|x| *x == j)
                .map(|p| sys.zernike_waves[p])
                .unwrap_or(0.0)
        };
        let err = (res.values[k] - tv) / res.sigma[k];
        assert!(
            err.abs() < 3.0,
            "{name}: {} vs {tv} ({err:+.2} sigma)",
            res.values[k]
        );
    }
    // The calib.json field curvature is the z4 term in dioptres.
    let z4 = res.values[res.names.iter().position(|n| n == "field.z4_h2").unwrap()];
    let optics = grid.manifest.optics_config();
    let c = res
        .calibration
        .field_terms
        .field_curvature_d_per_px2
        .unwrap();
    assert_eq!(
        c.value().unwrap(),
        curvature_d_per_px2(&optics, z4, grid.field_frame.h_max_px)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn field_and_position_jacobian_matches_finite_differences() {
    let (dir, _) = simulate_grid("fd", [2, 2], 48.0, 96, 1e5, 5);
    let o = opts();
    let grid = prepare_dot_grid(&dir, &o).unwrap();
    let optics = grid.manifest.optics_config();
    let noll = o.model_noll();
    let mut sys0 = SystemParams::nominal(&optics, 2.0, noll.len());
    sys0.zernike_waves[1] = 0.03; // z5 static
    let field0 = vec![0.2, 0.05, -0.07, 0.04, 0.03];
    let all_sys: Vec<usize> = (0..5).chain([6, 7, 8, 9]).collect(); // skip static z4 (index 5)
    let problem = GridProblem::new(grid, &o, sys0, field0, all_sys, (0..5).collect()).unwrap();
    let np = problem.n_params();
    let p = DVector::from_fn(np, |i, _| 0.3 * ((i as f64) * 0.7).sin());
    let u = problem.unpack(&p);
    let nfs = problem.free_sys.len();
    let nff = problem.free_field.len();
    // Field terms, the first dot's x and y, and one system parameter (focus offset) and a
    // static Zernike, for two observations (different frames and dots).
    let check: Vec<usize> = (nfs..nfs + nff)
        .chain([nfs + nff, nfs + nff + 1, nfs + nff + 2, 1, nfs - 1])
        .collect();
    for &ob in &[0usize, 6] {
        let (_, cols) = problem
            .obs_jacobian(&u, ob, &mut Default::default())
            .unwrap();
        for &gi in &check {
            let Some((_, col)) = cols.iter().find(|c| c.0 == gi) else {
                // This observation's dot does not depend on that dot's position.
                assert!(gi >= nfs + nff && problem.grid.obs[ob].dot != (gi - nfs - nff) / 2);
                continue;
            };
            let h = 1e-4;
            let mut pp = p.clone();
            pp[gi] += h;
            let mut pm = p.clone();
            pm[gi] -= h;
            let mp = problem.model_obs(&problem.unpack(&pp), ob).unwrap();
            let mm = problem.model_obs(&problem.unpack(&pm), ob).unwrap();
            let fd: Vec<f64> = mp
                .iter()
                .zip(&mm)
                .map(|(a, b)| (a - b) / (2.0 * h))
                .collect();
            let scale = fd.iter().map(|v| v.abs()).fold(1e-12, f64::max);
            let err = fd
                .iter()
                .zip(col)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(
                err < 1e-5 * scale,
                "obs {ob} {}: max |J - FD| = {err:e} of {scale:e}",
                problem.names()[gi]
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn field_z4_is_a_focus_shift_at_zero_ramp() {
    // The calib.json field curvature in dioptres: a Z4 coefficient c at zero ramp is the same
    // PSF as a focus-offset change of curvature_d_per_px2(c, h_max = 1).
    let optics = OpticsConfig::prototype();
    let model = PupilPsf::new(
        optics,
        SamplingSpec::new(64, 32),
        Spectrum::mono(optics.wavelength_m),
        &[4],
    )
    .unwrap();
    let frame = Frame {
        object_d: 2.2,
        ramp_cycles_per_px: 0.0,
        view: Default::default(),
    };
    let c = 0.12;
    let mut a = SystemParams::nominal(&optics, 2.0, 1);
    a.zernike_waves[0] = c;
    let mut b = SystemParams::nominal(&optics, 2.0, 1);
    b.focus_offset_d += curvature_d_per_px2(&optics, c, 1.0);
    let pa = model
        .forward(&a, &frame, [15.7, 16.2], &mut Default::default())
        .unwrap();
    let pb = model
        .forward(&b, &frame, [15.7, 16.2], &mut Default::default())
        .unwrap();
    let peak = pa.iter().cloned().fold(0.0, f64::max);
    let err = pa
        .iter()
        .zip(&pb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(err < 1e-9 * peak, "max difference {err:e} of peak {peak:e}");
    // And the shift is not trivially zero: without it the PSFs differ.
    let base = SystemParams::nominal(&optics, 2.0, 1);
    let p0 = model
        .forward(&base, &frame, [15.7, 16.2], &mut Default::default())
        .unwrap();
    let d0 = pa
        .iter()
        .zip(&p0)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(d0 > 1e-3 * peak);
}

#[test]
fn too_few_dots_or_too_small_a_field_is_not_identifiable() {
    // One dot: every field term is reported as not identifiable, and calib.json says so.
    let (dir, _) = simulate_grid("one", [1, 1], 48.0, 48, 1e5, 9);
    let o = DotGridOptions {
        max_iters: 15,
        ..opts()
    };
    let grid = prepare_dot_grid(&dir, &o).unwrap();
    assert_eq!(grid.dots.len(), 1);
    assert_eq!(field_geometry_check(&grid).len(), 5);
    let res = fit_dot_grid(grid, &o, Arc::new(|_, _| {})).unwrap();
    for name in Seidel.names() {
        assert_eq!(
            res.calibration.field_terms.zernike_field_waves[name],
            Estimate::not_identifiable()
        );
        assert!(res
            .not_identifiable
            .iter()
            .any(|(n, _)| *n == format!("field.{name}")));
    }
    let json = serde_json::to_value(&res.calibration).unwrap();
    assert_eq!(
        json["field_terms"]["zernike_field_waves"]["z4_h2"],
        serde_json::json!({"identifiable": false})
    );
    let _ = std::fs::remove_dir_all(&dir);
    // A 2x2 grid in the middle of a large image: the quadratic terms vary too little over the
    // dots; the linear (coma) terms are still identifiable.
    let (dir, _) = simulate_grid("small", [2, 2], 40.0, 400, 1e5, 9);
    let grid = prepare_dot_grid(&dir, &o).unwrap();
    assert_eq!(grid.dots.len(), 4);
    let bad: Vec<usize> = field_geometry_check(&grid).iter().map(|b| b.0).collect();
    assert_eq!(bad, vec![0, 1, 2], "{:?}", field_geometry_check(&grid));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_dots_found_names_the_file_and_the_count() {
    // No light at all: the summed image holds no dot.
    let (dir, _) = simulate_grid("dark", [2, 2], 48.0, 96, 0.0, 4);
    let err = prepare_dot_grid(&dir, &opts()).unwrap_err();
    let msg = err.to_string();
    assert!(matches!(err, FitError::Data { .. }), "{msg}");
    assert!(
        msg.contains("manifest.toml") && msg.contains("0 dots found"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    // One frame without dots (a copy of the dark frame): that frame is named.
    let (dir, _) = simulate_grid("blank", [2, 2], 48.0, 96, 1e5, 4);
    std::fs::copy(dir.join("dark.png"), dir.join("f004.png")).unwrap();
    let err = prepare_dot_grid(&dir, &opts()).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("f004.png") && msg.contains("0 dots found"),
        "{msg}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    // A PSF stack is refused by the dot-grid fit, naming the kind.
    let stack = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../measurements/psf_stack");
    let msg = prepare_dot_grid(&stack, &opts()).unwrap_err().to_string();
    assert!(msg.contains("kind") && msg.contains("dot_grid"), "{msg}");
}
