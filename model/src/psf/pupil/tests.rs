use super::state::{PupilPsf, PupilWorkspace, N_MONO};
use crate::config::OpticsConfig;
use crate::params::{Frame, Spectrum, SystemParams, View};
use crate::sampling::SamplingSpec;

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
