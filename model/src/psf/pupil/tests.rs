use super::kernels::{dot, moments};
#[cfg(target_arch = "x86_64")]
use super::kernels::{dot_avx2, moments_avx2};
use super::state::{BandState, JacScratch, PupilPsf, PupilWorkspace, N_MONO};
use crate::config::OpticsConfig;
use crate::params::{Frame, Spectrum, SystemParams, View};
use crate::sampling::SamplingSpec;
use crate::simd::{self, SimdLevel};
use num_complex::Complex64;

/// The quadratic columns' monomial coefficients against `jac_dw`, sample by sample on the
/// support (up to a constant, which does not change the intensity), for both ramp signs,
/// a rotated plate and two wavelengths.
#[test]
fn quadratic_columns_reproduce_the_phase_derivatives() {
    let o = OpticsConfig::prototype();
    let noll = [2, 3, 4, 5, 6, 7, 8, 11];
    let spectrum = Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap();
    let m = PupilPsf::new(o, SamplingSpec::new(48, 24), spectrum, &noll).unwrap();
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    sys.plate_rotation_rad = 0.04;
    let ns = m.support.len();
    let mut dw = vec![0.0; ns];
    let mut n_quad = 0;
    for ramp in [-0.06, 0.0, 0.05] {
        let frame = Frame {
            object_d: 2.15 + sys.focus_gain_d_per_cpx * ramp,
            ramp_cycles_per_px: ramp,
            view: View::Full,
        };
        for b in &m.bands {
            let g = m.geom(&sys, &frame, [10.3, 12.8], b);
            let quad = m.quadratic_columns(&g, &sys);
            // Every column but the CP1 radius and the Zernike terms of order 3 (7, 8, 11).
            assert_eq!(quad.len(), m.n_jacobian_columns() - 4);
            for (col, a) in &quad {
                m.jac_dw(*col, &g, &sys, &mut dw);
                let scale = dw.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                let resid: Vec<f64> = (0..ns)
                    .map(|k| (0..N_MONO).map(|i| a[i] * m.mono[i * ns + k]).sum::<f64>() - dw[k])
                    .collect();
                let err = resid
                    .iter()
                    .fold(0.0f64, |s, r| s.max((r - resid[0]).abs()));
                assert!(
                    err <= 1e-12 * scale.max(1e-300),
                    "column {col}, ramp {ramp}: {err} of {scale}"
                );
                n_quad += 1;
            }
        }
    }
    assert!(n_quad > 0);
}

/// The fused Jacobian pass against its slow twin (general pruned DFT on the full grid, general
/// pixel integration), column by column, for a full and a half-pupil view, one and two bands,
/// 2x and 3x DFT lengths and a rectangular crop.
#[test]
fn fused_jacobian_equals_the_reference() {
    let o = OpticsConfig::prototype();
    let noll = [4, 5, 6, 7, 8, 11, 16];
    let cases = [
        (View::Full, Spectrum::mono(530e-9), 2, (24, 24)),
        (View::Full, Spectrum::mono(530e-9), 3, (20, 28)),
        (
            View::Left,
            Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap(),
            3,
            (24, 24),
        ),
    ];
    for (view, spectrum, factor, (rows, cols)) in cases {
        let sampling = SamplingSpec {
            fft_n: factor * 48,
            crop_rows: rows,
            crop_cols: cols,
            ..SamplingSpec::new(48, rows)
        };
        let m = PupilPsf::new(o, sampling, spectrum, &noll).unwrap();
        let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
        sys.zernike_waves = vec![0.05, -0.03, 0.02, 0.04, -0.02, 0.01, 0.03];
        sys.plate_rotation_rad = 0.04;
        sys.cp1_radius_m *= 0.95;
        let frame = Frame {
            object_d: 2.15 + sys.focus_gain_d_per_cpx * 0.06,
            ramp_cycles_per_px: 0.06,
            view,
        };
        let centre = [(cols as f64) / 2.0 - 0.7, (rows as f64) / 2.0 + 0.4];
        let mut ws = PupilWorkspace::default();
        let (psf_r, jac_r) = m
            .psf_jacobian_reference(&sys, &frame, centre, &mut ws)
            .unwrap();
        // Twice with one workspace: stale buffers must not leak into the second call.
        for _ in 0..2 {
            let (psf, jac) = m.psf_jacobian(&sys, &frame, centre, &mut ws).unwrap();
            assert_eq!(psf, psf_r);
            assert_eq!(jac.len(), jac_r.len());
            for (c, (a, b)) in jac.iter().zip(&jac_r).enumerate() {
                let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                assert!(scale > 0.0, "column {c} is zero");
                let err = a
                    .iter()
                    .zip(b)
                    .fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
                assert!(err <= 1e-12 * scale, "column {c}: {err} of {scale}");
            }
        }
    }
}

/// The bit patterns of `v` (exact comparison, NaN and signed zero included).
fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Whether this CPU runs the AVX2+FMA builds. The build-comparison tests run them whatever
/// `SVAF_SIMD` says; the cap picks the build the rest of the suite runs through the dispatch.
fn avx2_runs() -> bool {
    simd::detected() >= SimdLevel::Avx2
}

/// A model with two bands, Zernike terms of orders 2 to 4 and a perturbed system.
fn kernel_fixture() -> (PupilPsf, SystemParams) {
    let o = OpticsConfig::prototype();
    let noll = [4, 5, 6, 7, 8, 11];
    let spectrum = Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap();
    let m = PupilPsf::new(o, SamplingSpec::new(48, 24), spectrum, &noll).unwrap();
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    sys.zernike_waves = vec![0.05, -0.03, 0.02, 0.04, -0.02, 0.01];
    sys.plate_rotation_rad = 0.04;
    sys.cp1_radius_m *= 0.95;
    (m, sys)
}

/// The AVX2+FMA builds of the forward pass's hot loops (Zernike path, pupil fill) against the
/// portable builds, bit for bit, for the full and both half-pupil views in two bands; and the
/// dispatched loops (the build `SVAF_SIMD` selects) against the portable builds.
#[test]
fn forward_kernels_simd_builds_equal_the_portable_builds() {
    let (m, sys) = kernel_fixture();
    let ns = m.support.len();
    let mut zpath = Vec::new();
    m.zernike_path_impl(&sys, &mut zpath);
    assert!(zpath.iter().any(|&z| z != 0.0));
    let mut z = Vec::new();
    m.zernike_path(&sys, &mut z);
    assert_eq!(bits(&z), bits(&zpath), "dispatched Zernike path");
    #[cfg(target_arch = "x86_64")]
    if avx2_runs() {
        let mut z = Vec::new();
        // SAFETY: this CPU has AVX2 and FMA (`simd::detected`).
        unsafe { m.zernike_path_avx2(&sys, &mut z) };
        assert_eq!(bits(&z), bits(&zpath), "AVX2 Zernike path");
    }
    let fresh = || {
        let mut st = BandState::default();
        for v in [
            &mut st.amp,
            &mut st.da,
            &mut st.phase,
            &mut st.re,
            &mut st.im,
        ] {
            v.resize(ns, 0.0);
        }
        st
    };
    let same = |a: &BandState, b: &BandState, at: &str| {
        assert_eq!(bits(&a.amp), bits(&b.amp), "amplitude, {at}");
        assert_eq!(bits(&a.da), bits(&b.da), "amplitude derivative, {at}");
        assert_eq!(bits(&a.phase), bits(&b.phase), "phase, {at}");
        assert_eq!(bits(&a.re), bits(&b.re), "real part, {at}");
        assert_eq!(bits(&a.im), bits(&b.im), "imaginary part, {at}");
        assert_eq!(a.edge, b.edge, "edge, {at}");
    };
    for view in [View::Full, View::Left, View::Right] {
        let frame = Frame {
            object_d: 2.15 + sys.focus_gain_d_per_cpx * 0.06,
            ramp_cycles_per_px: 0.06,
            view,
        };
        for (bi, b) in m.bands.iter().enumerate() {
            let at = format!("{view:?}, band {bi}");
            let g = m.geom(&sys, &frame, [10.3, 12.8], b);
            let mut want = fresh();
            m.fill_band_impl(&mut want, &g, &sys, &frame, &zpath);
            assert!(!want.edge.is_empty());
            let mut got = fresh();
            m.fill_band(&mut got, &g, &sys, &frame, &zpath);
            same(&got, &want, &format!("dispatched, {at}"));
            #[cfg(target_arch = "x86_64")]
            if avx2_runs() {
                let mut got = fresh();
                // SAFETY: this CPU has AVX2 and FMA (`simd::detected`).
                unsafe { m.fill_band_avx2(&mut got, &g, &sys, &frame, &zpath) };
                same(&got, &want, &format!("AVX2, {at}"));
            }
        }
    }
}

/// The AVX2+FMA builds of the backward pass's reductions (gradient moments, Zernike dot
/// products) against the portable builds, bit for bit, on lengths that leave every remainder;
/// and the dispatched reductions against the portable builds.
#[test]
fn backward_kernels_simd_builds_equal_the_portable_builds() {
    let (m, _) = kernel_fixture();
    let ns = m.support.len();
    let gw: Vec<f64> = (0..ns)
        .map(|k| 1e3 * (k as f64 * 0.731).sin() + 0.1)
        .collect();
    let want = moments(&gw, &m.sx, &m.sy);
    assert_eq!(
        bits(&m.moments_dispatch(&gw)),
        bits(&want),
        "dispatched moments"
    );
    let mut want_z = vec![0.25; m.noll.len()];
    for (j, gz) in want_z.iter_mut().enumerate() {
        *gz += dot(&m.basis[j * ns..(j + 1) * ns], &gw) * 530e-9;
    }
    let mut got_z = vec![0.25; m.noll.len()];
    m.zernike_grads(&gw, 530e-9, &mut got_z);
    assert_eq!(bits(&got_z), bits(&want_z), "dispatched Zernike gradients");
    #[cfg(target_arch = "x86_64")]
    if avx2_runs() {
        for len in [0, 1, 3, 4, 5, 7, 8, 9, 17, 63, ns - 1, ns] {
            let (w, x, y) = (&gw[..len], &m.sx[..len], &m.sy[..len]);
            // SAFETY: this CPU has AVX2 and FMA (`simd::detected`).
            let got = unsafe { moments_avx2(w, x, y) };
            assert_eq!(bits(&got), bits(&moments(w, x, y)), "AVX2 moments, {len}");
            // SAFETY: as above.
            let got = unsafe { dot_avx2(w, y) };
            assert_eq!(got.to_bits(), dot(w, y).to_bits(), "AVX2 dot, {len}");
        }
    }
}

/// The AVX2+FMA build of one fused Jacobian column against the portable build, bit for bit, for
/// 2x and 3x DFT lengths, a rectangular crop and two bands; and the dispatched column against the
/// portable build.
#[test]
fn jacobian_column_simd_build_equals_the_portable_build() {
    let o = OpticsConfig::prototype();
    let cases = [
        (2, (24, 24), Spectrum::mono(530e-9)),
        (
            3,
            (20, 28),
            Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap(),
        ),
    ];
    for (factor, (rows, cols), spectrum) in cases {
        let sampling = SamplingSpec {
            fft_n: factor * 48,
            crop_rows: rows,
            crop_cols: cols,
            ..SamplingSpec::new(48, rows)
        };
        let m = PupilPsf::new(o, sampling, spectrum, &[4, 5]).unwrap();
        let ns = m.support.len();
        for (bi, b) in m.bands.iter().enumerate() {
            let at = format!("factor {factor}, band {bi}");
            let nf = b.rows.n_k * b.cols.n_k;
            let scratch = || JacScratch {
                dp: (0..ns)
                    .map(|k| Complex64::new((k as f64 * 0.37).sin(), (k as f64 * 0.11).cos()))
                    .collect(),
                field_t: (0..nf)
                    .map(|k| Complex64::new((k as f64 * 0.23).cos(), (k as f64 * 0.53).sin()))
                    .collect(),
                ..JacScratch::default()
            };
            let mut want = vec![0.5; rows * cols];
            m.jac_column_impl(b, &mut scratch(), &mut want);
            assert!(want.iter().any(|&v| v != 0.5));
            let mut got = vec![0.5; rows * cols];
            m.jac_column(b, &mut scratch(), &mut got);
            assert_eq!(bits(&got), bits(&want), "dispatched, {at}");
            #[cfg(target_arch = "x86_64")]
            if avx2_runs() {
                let mut got = vec![0.5; rows * cols];
                // SAFETY: this CPU has AVX2 and FMA (`simd::detected`).
                unsafe { m.jac_column_avx2(b, &mut scratch(), &mut got) };
                assert_eq!(bits(&got), bits(&want), "AVX2, {at}");
            }
        }
    }
}
