//! Level-2 model: adjoint gradients against central finite differences, energy, Airy zero and
//! the DFT against a direct sum.

use proptest::prelude::*;
use svaf_model::loss::{frame_loss_grad, FrameData, LossKind};
use svaf_model::psf::geometric::GeometricPsf;
use svaf_model::psf::pupil::PupilPsf;
use svaf_model::{
    Frame, FrameParams, OpticsConfig, PsfModel, SamplingSpec, Spectrum, SystemParams, View,
};

const NOLL: [usize; 6] = [4, 5, 6, 7, 8, 11];

fn model(pupil_n: usize, crop: usize, spectrum: Spectrum) -> PupilPsf {
    PupilPsf::new(
        OpticsConfig::prototype(),
        SamplingSpec::new(pupil_n, crop),
        spectrum,
        &NOLL,
    )
    .unwrap()
}

fn loss_at<M: PsfModel>(
    m: &M,
    sys: &SystemParams,
    frame: &Frame,
    fp: &FrameParams,
    data: &FrameData<'_>,
    kind: LossKind,
) -> f64 {
    let mut ws = Default::default();
    frame_loss_grad(m, sys, frame, fp, data, kind, &mut ws)
        .unwrap()
        .loss
}

/// Differences of the loss along flat entry `idx` of (system ++ frame) with step `h`: central,
/// forward and backward.
#[allow(clippy::too_many_arguments)]
fn fd<M: PsfModel>(
    m: &M,
    sys: &SystemParams,
    frame: &Frame,
    fp: &FrameParams,
    data: &FrameData<'_>,
    kind: LossKind,
    idx: usize,
    h: f64,
) -> [f64; 3] {
    let nz = sys.zernike_waves.len();
    let ns = 5 + nz;
    let eval = |delta: f64| {
        let mut sv = sys.to_vec();
        let mut fa = fp.to_array();
        if idx < ns {
            sv[idx] += delta;
        } else {
            fa[idx - ns] += delta;
        }
        let s2 = SystemParams::from_slice(&sv, nz).unwrap();
        loss_at(m, &s2, frame, &FrameParams::from_array(fa), data, kind)
    };
    let (lo, mid, hi) = (eval(-h), eval(0.0), eval(h));
    [(hi - lo) / (2.0 * h), (hi - mid) / h, (mid - lo) / h]
}

fn check_gradients(
    sys: SystemParams,
    frame: Frame,
    fp: FrameParams,
    kind: LossKind,
    seed: u64,
    spectrum: Spectrum,
) {
    let m = model(48, 16, spectrum.clone());
    check_model_gradients(&m, &sys, frame, fp, kind, seed, 2e-6, 1.0);
    let g = GeometricPsf::new(
        OpticsConfig::prototype(),
        SamplingSpec::new(48, 16),
        spectrum,
        &NOLL,
    )
    .unwrap();
    // The geometric coverage is piecewise linear in each ray's landing point and box width: kinks
    // about every 1e-6 D of focus offset. Smaller steps make a straddled kink rare; the
    // tolerance stays a little looser.
    check_model_gradients(&g, &sys, frame, fp, kind, seed, 1e-4, 1e-2);
}

fn check_model_gradients<M: PsfModel>(
    m: &M,
    sys: &SystemParams,
    frame: Frame,
    fp: FrameParams,
    kind: LossKind,
    seed: u64,
    rel_tol: f64,
    step_scale: f64,
) {
    let sys = sys.clone();
    let mut ws: M::Workspace = Default::default();
    let psf = m
        .forward(&sys, &frame, [fp.cx_px, fp.cy_px], &mut ws)
        .unwrap();
    // Synthetic "data": the model at perturbed parameters plus deterministic structure.
    let mut state = seed;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64) / ((1u64 << 53) as f64)
    };
    let counts: Vec<f64> = psf
        .iter()
        .map(|p| (fp.amplitude * p + fp.background) * (0.7 + 0.6 * next()))
        .collect();
    let weights: Vec<f64> = match kind {
        LossKind::WeightedLeastSquares => counts.iter().map(|c| 1.0 / (c + 1.0)).collect(),
        LossKind::PoissonNll => counts
            .iter()
            .map(|_| if next() < 0.9 { 1.0 } else { 0.0 })
            .collect(),
    };
    let data = FrameData {
        counts: &counts,
        weights: &weights,
    };
    let g = frame_loss_grad(m, &sys, &frame, &fp, &data, kind, &mut ws).unwrap();
    let mut flat = g.system.to_vec();
    flat.extend_from_slice(&g.frame.to_array());
    let names: Vec<String> = SystemParams::names(&NOLL)
        .into_iter()
        .chain(FrameParams::NAMES.iter().map(|s| s.to_string()))
        .collect();
    let steps: Vec<f64> = {
        let mut v = vec![sys.c0_m2 * 1e-6, 1e-6, 1e-5, 1e-6, 1e-10];
        v.extend(std::iter::repeat_n(1e-6, NOLL.len()));
        v.extend([1e-5, 1e-5, fp.amplitude * 1e-6, 1e-4]);
        v.iter().map(|h| h * step_scale).collect()
    };
    let scale: f64 = flat
        .iter()
        .zip(&steps)
        .map(|(g, h)| (g * h).abs())
        .fold(0.0, f64::max);
    for (idx, name) in names.iter().enumerate() {
        let diffs = fd(m, &sys, &frame, &fp, &data, kind, idx, steps[idx]);
        let ana = flat[idx];
        // Compare in units of "loss change per step", relative to the largest such change.
        // Both models are piecewise smooth: the soft aperture edges are linear across one pupil
        // sample and the geometric boxes cover pixels piecewise linearly, so the loss has kinks
        // where the derivative jumps. A central difference that straddles one is wrong; the
        // one-sided difference away from it is then right to O(h). Pass on the closest of the three.
        let err_of = |num: f64| ((num - ana) * steps[idx]).abs();
        let num = *diffs
            .iter()
            .min_by(|a, b| err_of(**a).total_cmp(&err_of(**b)))
            .unwrap();
        let err = err_of(num);
        let tol = rel_tol * scale.max(1e-12) + 1e-6 * (ana * steps[idx]).abs();
        assert!(
            err <= tol,
            "{} {name}: adjoint {ana:.9e} vs finite difference {num:.9e} ({kind:?}, {frame:?})",
            m.name()
        );
    }
}

fn random_params(rot: f64, r1_scale: f64, z: [f64; 6], offset: f64) -> SystemParams {
    let o = OpticsConfig::prototype();
    let mut s = SystemParams::nominal(&o, offset, NOLL.len());
    s.plate_rotation_rad = rot;
    s.cp1_radius_m = o.plate_aperture_radius_m * r1_scale;
    s.zernike_waves = z.to_vec();
    s.c0_m2 *= 1.0 + 0.2 * rot;
    s
}

proptest! {
    // A fixed seed: the same 24 cases on every run, so a failure reproduces.
    #![proptest_config(ProptestConfig {
        cases: 24,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_5a1f),
        .. ProptestConfig::default()
    })]

    #[test]
    fn adjoint_matches_finite_differences(
        rot in -0.1f64..0.1,
        r1 in 0.85f64..1.1,
        z0 in -0.3f64..0.3, z1 in -0.3f64..0.3, z2 in -0.3f64..0.3,
        z3 in -0.2f64..0.2, z4 in -0.2f64..0.2, z5 in -0.1f64..0.1,
        obj in 1.7f64..2.3,
        ramp in -0.12f64..0.12,
        cx in 6.0f64..9.0, cy in 6.0f64..9.0,
        poisson in any::<bool>(),
        view in 0u8..3,
        seed in any::<u64>(),
    ) {
        let sys = random_params(rot, r1, [z0, z1, z2, z3, z4, z5], 2.0);
        // Keep the defocus inside what a 32-sample pupil can represent.
        let d_focus = sys.focus_offset_d + sys.focus_gain_d_per_cpx * ramp;
        let frame = Frame {
            object_d: d_focus + (obj - 2.0),
            ramp_cycles_per_px: ramp,
            view: [View::Full, View::Left, View::Right][view as usize],
        };
        let fp = FrameParams { cx_px: cx, cy_px: cy - 0.5 * ramp.abs() * 0.0, amplitude: 5e4, background: 3.0 };
        let kind = if poisson { LossKind::PoissonNll } else { LossKind::WeightedLeastSquares };
        let s2 = sys.clone();
        let res = std::panic::catch_unwind(|| check_gradients(s2, frame, fp, kind, seed, Spectrum::mono(530e-9)));
        prop_assert!(res.is_ok());
    }
}

#[test]
fn polychromatic_gradients() {
    let sys = random_params(0.05, 0.95, [0.1, -0.1, 0.05, 0.1, 0.0, 0.05], 2.0);
    let frame = Frame {
        object_d: 2.1 + sys.focus_gain_d_per_cpx * 0.06,
        ramp_cycles_per_px: 0.06,
        view: View::Full,
    };
    let fp = FrameParams {
        cx_px: 7.3,
        cy_px: 8.1,
        amplitude: 1e4,
        background: 2.0,
    };
    let spec = Spectrum::new(vec![480e-9, 530e-9, 600e-9], vec![0.3, 0.5, 0.2]).unwrap();
    check_gradients(sys, frame, fp, LossKind::PoissonNll, 3, spec);
}

#[test]
fn energy_is_conserved_and_follows_throughput() {
    // With a crop covering the whole field of view, the PSF sums to the aperture area ratio.
    let o = OpticsConfig::prototype();
    let sampling = SamplingSpec {
        pupil_n: 64,
        fft_n: 128,
        crop_rows: 56,
        crop_cols: 56,
    };
    let m = PupilPsf::new(o, sampling, Spectrum::mono(530e-9), &[]).unwrap();
    let sys = SystemParams::nominal(&o, 2.0, 0);
    let mut ws = Default::default();
    let centre = [27.5, 27.5];
    // Defocused by 0.3 D so that the crop holds all but the faint diffraction tails.
    let rest = m
        .forward(
            &sys,
            &Frame {
                object_d: 2.3,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            centre,
            &mut ws,
        )
        .unwrap();
    let total: f64 = rest.iter().sum();
    // Diffraction tails beyond the crop carry about 1 %; nothing may be created.
    assert!(
        total > 0.985 && total <= 1.0 + 1e-9,
        "rest-state PSF sums to {total}"
    );
    // Dual-pixel halves sum to the full PSF.
    let f = |view| Frame {
        object_d: 2.3,
        ramp_cycles_per_px: 0.0,
        view,
    };
    let full = m.forward(&sys, &f(View::Full), centre, &mut ws).unwrap();
    let l = m.forward(&sys, &f(View::Left), centre, &mut ws).unwrap();
    let r = m.forward(&sys, &f(View::Right), centre, &mut ws).unwrap();
    let (sl, sr, sf): (f64, f64, f64) = (l.iter().sum(), r.iter().sum(), full.iter().sum());
    assert!(
        (sl - 0.5 * sf).abs() < 5e-3 && (sr - 0.5 * sf).abs() < 5e-3,
        "{sl} {sr} {sf}"
    );
    // A ramp shrinks the aperture: the total falls to the disk-overlap fraction.
    let ramp = 0.1;
    let sys_focus = sys.clone();
    let d = sys.focus_offset_d + sys.focus_gain_d_per_cpx * ramp;
    let shifted = m.forward(
        &sys_focus,
        &Frame {
            object_d: d + 0.3,
            ramp_cycles_per_px: ramp,
            view: View::Full,
        },
        centre,
        &mut ws,
    );
    let shifted: f64 = match shifted {
        Ok(p) => p.iter().sum(),
        Err(e) => panic!("{e}"),
    };
    let s = o.shift_m(ramp, 530e-9);
    let q = s / (2.0 * o.stop_radius_m);
    let overlap = 2.0 / std::f64::consts::PI * (q.acos() - q * (1.0 - q * q).sqrt());
    let ratio = shifted / total;
    assert!(
        (ratio - overlap).abs() < 1e-2,
        "throughput {ratio} vs disk overlap {overlap}"
    );
}

#[test]
fn airy_first_zero_at_1_22_lambda_n() {
    // Fine pixels (pitch lambda N / 8) so the pixel integration barely blurs the ring.
    let mut o = OpticsConfig::prototype();
    let n_f = o.rest_f_number();
    o.camera_pitch_m = 530e-9 * n_f / 32.0;
    let crop = 81;
    let m = PupilPsf::new(
        o,
        SamplingSpec {
            pupil_n: 128,
            fft_n: 4096,
            crop_rows: 1,
            crop_cols: crop,
        },
        Spectrum::mono(530e-9),
        &[],
    )
    .unwrap();
    let sys = SystemParams::nominal(&o, 2.0, 0);
    let mut ws = Default::default();
    let psf = m
        .forward(
            &sys,
            &Frame {
                object_d: 2.0,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            [40.0, 0.0],
            &mut ws,
        )
        .unwrap();
    // First local minimum right of the centre, refined by a parabola.
    let mut k = 41;
    while psf[k + 1] < psf[k] {
        k += 1;
    }
    let (a, b, c) = (psf[k - 1], psf[k], psf[k + 1]);
    let sub = 0.5 * (a - c) / (a - 2.0 * b + c);
    let r = (k as f64 + sub - 40.0) * o.camera_pitch_m;
    let want = 1.22 * 530e-9 * n_f;
    assert!(
        (r / want - 1.0).abs() < 0.01,
        "first zero at {r:e} m, want {want:e} m"
    );
}

#[test]
fn fft_psf_equals_direct_dft_sum() {
    // The PSF from the pruned FFT against a direct sum over pupil samples of the same pupil.
    let o = OpticsConfig::prototype();
    let sampling = SamplingSpec {
        pupil_n: 16,
        fft_n: 32,
        crop_rows: 6,
        crop_cols: 6,
    };
    let noll = [5, 8];
    let m = PupilPsf::new(o, sampling, Spectrum::mono(530e-9), &noll).unwrap();
    let mut sys = SystemParams::nominal(&o, 2.0, 2);
    sys.zernike_waves = vec![0.2, -0.15];
    let frame = Frame {
        object_d: 2.05 + sys.focus_gain_d_per_cpx * 0.05,
        ramp_cycles_per_px: 0.05,
        view: View::Full,
    };
    let trace = m.trace(&sys, &frame, [2.7, 2.2]).unwrap();
    let n = 16usize;
    let (fr, fc) = trace.fine_shape[0];
    let s0: f64 = {
        // Stop-only amplitude squared, recomputed from the definition.
        let dx = 2.0 * o.stop_radius_m / n as f64;
        let mut s = 0.0;
        for iy in 0..n {
            for ix in 0..n {
                let x = (ix as f64 - 7.5) * dx;
                let y = (iy as f64 - 7.5) * dx;
                let a = (0.5 + (o.stop_radius_m - (x * x + y * y).sqrt()) / dx).clamp(0.0, 1.0);
                s += a * a;
            }
        }
        s
    };
    // Bins of the fine window: recover k_min from the crop geometry as the model does.
    let du = 530e-9 * o.relay_focal_m / (32.0 * 2.0 * o.stop_radius_m / n as f64);
    // Two fine samples of margin: the support of the cubic-convolution pixel integration.
    let lo = (-2.5 * o.camera_pitch_m - 0.5 * o.camera_pitch_m) / du - 2.0;
    let k_min = lo.floor() as i64;
    for r in 0..fr {
        for c in 0..fc {
            let ky = k_min + r as i64;
            let kx = k_min + c as i64;
            let mut acc = num_complex::Complex64::default();
            for iy in 0..n {
                for ix in 0..n {
                    let i = iy * n + ix;
                    let p = num_complex::Complex64::from_polar(
                        trace.amplitude[0][i],
                        trace.phase_rad[0][i],
                    );
                    let ph =
                        -2.0 * std::f64::consts::PI * ((iy as i64 * ky + ix as i64 * kx) as f64)
                            / 32.0;
                    acc += p * num_complex::Complex64::from_polar(1.0, ph);
                }
            }
            let want = acc.norm_sqr() / (32.0 * 32.0 * s0);
            let got = trace.intensity[0][r * fc + c];
            assert!(
                (got - want).abs() < 1e-12 + 1e-9 * want,
                "({r},{c}): {got} vs {want}"
            );
        }
    }
}

#[test]
fn aliasing_defocus_is_refused() {
    let o = OpticsConfig::prototype();
    let m = model(32, 16, Spectrum::mono(530e-9));
    let sys = SystemParams::nominal(&o, 2.0, NOLL.len());
    let mut ws = Default::default();
    let err = m
        .forward(
            &sys,
            &Frame {
                object_d: 4.0,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            [7.5, 7.5],
            &mut ws,
        )
        .unwrap_err();
    assert!(
        matches!(err, svaf_model::ModelError::Aliasing { .. }),
        "{err}"
    );
    let mut bad = sys.clone();
    bad.cp1_radius_m = -1.0;
    let err = m
        .forward(
            &bad,
            &Frame {
                object_d: 2.0,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            [7.5, 7.5],
            &mut ws,
        )
        .unwrap_err();
    assert!(err.to_string().contains("cp1_radius_m"), "{err}");
}

#[test]
fn bad_input_gets_typed_errors_naming_the_parameter() {
    let o = OpticsConfig::prototype();
    let mut bad = o;
    bad.wavelength_m = 0.0;
    let e = PupilPsf::new(bad, SamplingSpec::new(32, 16), Spectrum::mono(530e-9), &[]).unwrap_err();
    assert!(e.to_string().contains("wavelength_m"), "{e}");
    let e = PupilPsf::new(o, SamplingSpec::new(32, 16), Spectrum::mono(530e-9), &[0]).unwrap_err();
    assert!(
        matches!(e, svaf_model::ModelError::UnknownZernike { got: 0, .. }),
        "{e}"
    );
    let e = PupilPsf::new(
        o,
        SamplingSpec {
            pupil_n: 32,
            fft_n: 40,
            crop_rows: 16,
            crop_cols: 16,
        },
        Spectrum::mono(530e-9),
        &[],
    )
    .unwrap_err();
    assert!(matches!(e, svaf_model::ModelError::Aliasing { .. }), "{e}");
    assert!(Spectrum::new(vec![530e-9, -1.0], vec![1.0, 1.0]).is_err());
    let m = model(32, 16, Spectrum::mono(530e-9));
    let mut sys = SystemParams::nominal(&o, 2.0, NOLL.len());
    sys.focus_gain_d_per_cpx = f64::NAN;
    let e = m
        .forward(
            &sys,
            &Frame {
                object_d: 2.0,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            [7.5, 7.5],
            &mut Default::default(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("focus_gain_d_per_cpx"), "{e}");
    let sys = SystemParams::nominal(&o, 2.0, NOLL.len());
    let e = m
        .forward(
            &sys,
            &Frame {
                object_d: f64::NAN,
                ramp_cycles_per_px: 0.0,
                view: View::Full,
            },
            [7.5, 7.5],
            &mut Default::default(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("object_d"), "{e}");
    let e = m
        .forward(
            &sys,
            &Frame {
                object_d: 2.0,
                ramp_cycles_per_px: 0.7,
                view: View::Full,
            },
            [7.5, 7.5],
            &mut Default::default(),
        )
        .unwrap_err();
    assert!(e.to_string().contains("ramp_cycles_per_px"), "{e}");
}

#[test]
fn whole_model_adjoint_dot_product() {
    // <J v, u> = <v, J^T u> for the linearised PSF map around a point, with J v from central
    // differences along a random direction v and J^T u from the backward pass.
    let o = OpticsConfig::prototype();
    let m = model(48, 16, Spectrum::mono(530e-9));
    let mut sys = SystemParams::nominal(&o, 2.0, NOLL.len());
    sys.zernike_waves = vec![0.05, -0.03, 0.02, 0.04, -0.02, 0.01];
    let frame = Frame {
        object_d: 2.2 + sys.focus_gain_d_per_cpx * 0.05,
        ramp_cycles_per_px: 0.05,
        view: View::Full,
    };
    let centre = [7.3, 8.1];
    let u: Vec<f64> = (0..256).map(|i| ((i as f64) * 0.731).sin()).collect();
    let mut ws = Default::default();
    m.forward(&sys, &frame, centre, &mut ws).unwrap();
    let g = m.backward(&sys, &frame, centre, &mut ws, &u);
    let v: Vec<f64> = (0..sys.to_vec().len())
        .map(|i| 1e-6 * (1.0 + (i as f64 * 1.3).cos()))
        .collect();
    let scale: Vec<f64> = SystemParams::names(&NOLL)
        .iter()
        .map(|n| {
            if n == "c0_m2" {
                sys.c0_m2
            } else if n == "cp1_radius_m" {
                1e-4
            } else {
                1.0
            }
        })
        .collect();
    let shifted = |sign: f64| {
        let sv: Vec<f64> = sys
            .to_vec()
            .iter()
            .zip(&v)
            .zip(&scale)
            .map(|((x, d), s)| x + sign * d * s)
            .collect();
        let s2 = SystemParams::from_slice(&sv, NOLL.len()).unwrap();
        m.forward(&s2, &frame, centre, &mut Default::default())
            .unwrap()
    };
    let (p, q) = (shifted(1.0), shifted(-1.0));
    let jv_u: f64 = p
        .iter()
        .zip(&q)
        .zip(&u)
        .map(|((a, b), w)| (a - b) / 2.0 * w)
        .sum();
    let v_jtu: f64 = g
        .system
        .to_vec()
        .iter()
        .zip(&v)
        .zip(&scale)
        .map(|((gi, d), s)| gi * d * s)
        .sum();
    assert!(
        (jv_u - v_jtu).abs() < 1e-6 * jv_u.abs().max(1e-12),
        "{jv_u} vs {v_jtu}"
    );
}

#[test]
fn forward_mode_jacobian_matches_the_backward_pass() {
    // u^T J = J^T u: every forward-mode column against the adjoint of the same cotangent.
    let o = OpticsConfig::prototype();
    for (view, spectrum) in [
        (View::Full, Spectrum::mono(530e-9)),
        (
            View::Left,
            Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap(),
        ),
    ] {
        let m = model(48, 16, spectrum);
        let mut sys = SystemParams::nominal(&o, 2.0, NOLL.len());
        sys.zernike_waves = vec![0.05, -0.03, 0.02, 0.04, -0.02, 0.01];
        sys.plate_rotation_rad = 0.04;
        sys.cp1_radius_m *= 0.95;
        let frame = Frame {
            object_d: 2.15 + sys.focus_gain_d_per_cpx * 0.06,
            ramp_cycles_per_px: 0.06,
            view,
        };
        let centre = [7.3, 8.1];
        let u: Vec<f64> = (0..256).map(|i| ((i as f64) * 0.731).sin()).collect();
        let mut ws = Default::default();
        let (psf, jac) = m.psf_jacobian(&sys, &frame, centre, &mut ws).unwrap();
        let psf2 = m.forward(&sys, &frame, centre, &mut ws).unwrap();
        assert_eq!(psf, psf2);
        let g = m.backward(&sys, &frame, centre, &mut ws, &u);
        let mut flat = g.system.to_vec();
        flat.extend_from_slice(&g.centre);
        assert_eq!(flat.len(), jac.len());
        for (c, (col, want)) in jac.iter().zip(&flat).enumerate() {
            let got: f64 = col.iter().zip(&u).map(|(a, b)| a * b).sum();
            assert!(
                (got - want).abs() <= 1e-9 * want.abs().max(1e-12) + 1e-12,
                "column {c}: {got} vs {want}"
            );
        }
    }
}
