//! Level 2 (pupil, Fraunhofer) against level 3 (the relay chain, plane by plane) at the prototype
//! figures.

use svaf_model::psf::pupil::PupilPsf;
use svaf_model::psf::relay::{physical_focus_gain, RelayChain};
use svaf_model::{Frame, OpticsConfig, PsfModel, SamplingSpec, Spectrum, SystemParams, View};

fn rel_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den).sqrt()
}

struct Case {
    name: &'static str,
    shift_samples: f64,
    defocus_d: f64,
    psi: f64,
    zernike: [f64; 2],
    view: View,
}

fn compare(case: &Case) -> f64 {
    let o = OpticsConfig::prototype();
    let noll = [7, 11];
    let l2 = PupilPsf::new(
        o,
        SamplingSpec::new(320, 64),
        Spectrum::mono(o.wavelength_m),
        &noll,
    )
    .unwrap();
    let l3 = RelayChain::new(&l2).unwrap();
    // The ramp whose shift is `shift_samples` pupil samples.
    let ramp = case.shift_samples * l2.dx_m() * o.slm_pitch_m / (o.wavelength_m * o.relay_focal_m);
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    sys.plate_rotation_rad = case.psi;
    sys.focus_gain_d_per_cpx = physical_focus_gain(&o, sys.c0_m2, case.psi);
    sys.zernike_waves = case.zernike.to_vec();
    let frame = Frame {
        object_d: sys.focus_offset_d + sys.focus_gain_d_per_cpx * ramp + case.defocus_d,
        ramp_cycles_per_px: ramp,
        view: case.view,
    };
    let centre = [31.7, 32.2];
    let mut ws = Default::default();
    let a = l2.forward(&sys, &frame, centre, &mut ws).unwrap();
    let b = l3.psf(&sys, &frame, centre).unwrap();
    let err = rel_l2(&a, &b);
    eprintln!(
        "{}: ramp {ramp:.4} cyc/px, relative L2 {err:.3e}",
        case.name
    );
    err
}

#[test]
fn level2_matches_relay_chain_at_prototype_figures() {
    let cases = [
        Case {
            name: "rest, in focus",
            shift_samples: 0.0,
            defocus_d: 0.0,
            psi: 0.0,
            zernike: [0.0, 0.0],
            view: View::Full,
        },
        Case {
            name: "rest, defocused 0.5 D",
            shift_samples: 0.0,
            defocus_d: 0.5,
            psi: 0.0,
            zernike: [0.0, 0.0],
            view: View::Full,
        },
        Case {
            name: "ramp, in focus",
            shift_samples: 20.0,
            defocus_d: 0.0,
            psi: 0.0,
            zernike: [0.0, 0.0],
            view: View::Full,
        },
        Case {
            name: "negative ramp, defocused",
            shift_samples: -20.0,
            defocus_d: -0.3,
            psi: 0.0,
            zernike: [0.0, 0.0],
            view: View::Full,
        },
        Case {
            name: "rotated plates, aberrated",
            shift_samples: 25.0,
            defocus_d: 0.2,
            psi: 0.05,
            zernike: [0.15, -0.1],
            view: View::Full,
        },
        Case {
            name: "dual-pixel left",
            shift_samples: 15.0,
            defocus_d: 0.3,
            psi: 0.0,
            zernike: [0.0, 0.0],
            view: View::Left,
        },
    ];
    for c in &cases {
        let err = compare(c);
        assert!(
            err <= 1e-3,
            "{}: relative L2 error {err:.3e} > 1e-3",
            c.name
        );
    }
}

#[test]
fn fractional_shift_differs_only_by_edge_interpolation() {
    // With s/dx not an integer the DFT shifts CP1's soft-edged image band-limitedly (sinc
    // interpolation, ringing at the edge) while level 2 shifts it analytically: the gap is a
    // sampling effect of the reference, not of the physics, and it shrinks as the edge is sampled
    // more finely. Here we bound it and check it exceeds the integer-shift gap.
    let frac = compare(&Case {
        name: "ramp, half-sample shift",
        shift_samples: 20.5,
        defocus_d: 0.0,
        psi: 0.0,
        zernike: [0.0, 0.0],
        view: View::Full,
    });
    let int = compare(&Case {
        name: "ramp, integer shift",
        shift_samples: 20.0,
        defocus_d: 0.0,
        psi: 0.0,
        zernike: [0.0, 0.0],
        view: View::Full,
    });
    assert!(frac < 3e-2, "half-sample shift: {frac:.3e}");
    assert!(int < frac);
}
