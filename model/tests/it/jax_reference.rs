//! The level-2 model against the independent JAX reference in `tests/reference/`.
//!
//! `tests/reference/jax_reference.py` implements the same documented equations in vectorised JAX
//! (float64, `jnp.fft.fft2` on the zero-padded pupil, dense pixel-integration matrices, Zernikes
//! from the factorial formula, gradients by `jax.grad`) and writes `golden.json`. This test rebuilds
//! every case with [`PupilPsf::new`] and [`frame_loss_grad`] and requires agreement to 1e-9:
//! - the PSF: relative L2 error over the crop;
//! - each loss (weighted least squares and Poisson NLL): relative error;
//! - each gradient entry (system vector in [`SystemParams::names`] order, then the frame vector):
//!   see [`grad_error`] for the scale.

use serde_json::Value;
use std::path::PathBuf;
use svaf_model::loss::{frame_loss_grad, FrameData, LossKind};
use svaf_model::{
    Frame, FrameParams, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams,
};

const TOL: f64 = 1e-9;

/// Floor of the gradient comparison scale, relative to the norm of the step-scaled gradient.
const GRAD_FLOOR: f64 = 1e-5;

/// An error above the tolerance, or NaN.
fn fails(e: f64) -> bool {
    e.is_nan() || e > TOL
}

fn golden() -> Value {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/reference/golden.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).expect("golden.json is not valid JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_str().expect("string").to_string())
        .collect()
}

/// Typical parameter steps, the same "comparable effect" steps as the finite-difference test in
/// `psf_models.rs`: c0 * 1e-6, 1e-6 D, 1e-5 D/cpx, 1e-6 rad, 1e-10 m, 1e-6 waves, 1e-5 px,
/// amplitude * 1e-6, 1e-4 counts.
fn steps(sys: &[f64], fp: &[f64]) -> Vec<f64> {
    let mut v = vec![sys[0] * 1e-6, 1e-6, 1e-5, 1e-6, 1e-10];
    v.extend(std::iter::repeat_n(1e-6, sys.len() - 5));
    v.extend([1e-5, 1e-5, fp[2] * 1e-6, 1e-4]);
    v
}

/// Relative error of every gradient entry.
///
/// The entries carry different units (per m^2, per dioptre, per radian, per metre, per wave, per
/// pixel, per count), so a plain relative error fails for entries that are zero or nearly zero
/// (by symmetry, or a piston term), where both implementations only return rounding noise of the
/// size of the *other* contributions to the same pupil sums. Each entry is therefore compared in
/// units of "loss change per typical step" `g_j h_j` (the steps of [`steps`]), relative to
/// `max(|g_j h_j|, GRAD_FLOOR * ||g h||_2)`: an entry of ordinary size gets a true relative test,
/// and one below 1e-5 of the gradient's scaled norm is checked to `1e-14 ||g h||`, i.e. to
/// rounding level of the whole gradient. Returns (max error, its name).
fn grad_error(names: &[String], got: &[f64], want: &[f64], h: &[f64]) -> Vec<(f64, String)> {
    assert_eq!(got.len(), want.len());
    assert_eq!(names.len(), want.len());
    let norm = want
        .iter()
        .zip(h)
        .map(|(g, h)| (g * h) * (g * h))
        .sum::<f64>()
        .sqrt();
    names
        .iter()
        .enumerate()
        .map(|(j, name)| {
            let scale = (want[j] * h[j]).abs().max(GRAD_FLOOR * norm);
            (((got[j] - want[j]) * h[j]).abs() / scale, name.clone())
        })
        .collect()
}

#[test]
fn level2_model_matches_the_jax_reference() {
    let doc = golden();
    assert_eq!(doc["format"], "svaf-jax-reference-v1");
    let cases = doc["cases"].as_array().expect("cases");
    assert!(cases.len() >= 6, "only {} cases", cases.len());
    let mut report = Vec::new();
    let mut failures = Vec::new();
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let optics: OpticsConfig = serde_json::from_value(case["optics"].clone()).unwrap();
        let sampling: SamplingSpec = serde_json::from_value(case["sampling"].clone()).unwrap();
        let spectrum = Spectrum::new(
            floats(&case["spectrum"]["wavelengths_m"]),
            floats(&case["spectrum"]["weights"]),
        )
        .unwrap();
        let noll: Vec<usize> = case["noll"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        let sys_v = floats(&case["system"]);
        let sys = SystemParams::from_slice(&sys_v, noll.len()).unwrap();
        let frame: Frame = serde_json::from_value(case["frame"].clone()).unwrap();
        let fp_v = floats(&case["frame_params"]);
        let fp = FrameParams::from_array([fp_v[0], fp_v[1], fp_v[2], fp_v[3]]);
        let mut names = strings(&case["system_names"]);
        assert_eq!(names, SystemParams::names(&noll), "{name}: system names");
        let frame_names = strings(&case["frame_param_names"]);
        assert_eq!(frame_names, FrameParams::NAMES, "{name}: frame names");
        names.extend(frame_names);

        let model = PupilPsf::new(optics, sampling, spectrum, &noll)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut ws = Default::default();

        // PSF: relative L2 error.
        let psf = model
            .forward(&sys, &frame, [fp.cx_px, fp.cy_px], &mut ws)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let want_psf = floats(&case["outputs"]["psf"]);
        assert_eq!(psf.len(), want_psf.len(), "{name}: PSF size");
        let diff: f64 = psf
            .iter()
            .zip(&want_psf)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
            .sqrt();
        let ref_norm: f64 = want_psf.iter().map(|b| b * b).sum::<f64>().sqrt();
        let psf_err = diff / ref_norm;
        if fails(psf_err) {
            failures.push(format!("{name}: PSF relative L2 error {psf_err:.3e}"));
        }

        let counts = floats(&case["data"]["counts"]);
        let h = steps(&sys_v, &fp_v);
        let mut line = format!("{name:20} psf {psf_err:.2e}");
        for (key, kind, wkey) in [
            ("wls", LossKind::WeightedLeastSquares, "weights_wls"),
            ("poisson", LossKind::PoissonNll, "weights_poisson"),
        ] {
            let weights = floats(&case["data"][wkey]);
            let data = FrameData {
                counts: &counts,
                weights: &weights,
            };
            let g = frame_loss_grad(&model, &sys, &frame, &fp, &data, kind, &mut ws)
                .unwrap_or_else(|e| panic!("{name} {key}: {e}"));
            let out = &case["outputs"][key];
            let want_loss = out["loss"].as_f64().unwrap();
            let loss_err = (g.loss - want_loss).abs() / want_loss.abs();
            if fails(loss_err) {
                failures.push(format!(
                    "{name} {key}: loss {} vs reference {want_loss} (relative error {loss_err:.3e})",
                    g.loss
                ));
            }
            let mut got = g.system.to_vec();
            got.extend_from_slice(&g.frame.to_array());
            let mut want = floats(&out["grad_system"]);
            want.extend(floats(&out["grad_frame"]));
            let errs = grad_error(&names, &got, &want, &h);
            let mut worst = (0.0f64, String::new());
            for (j, (e, n)) in errs.iter().enumerate() {
                if fails(*e) {
                    failures.push(format!(
                        "{name} {key}: d/d{n} = {:.12e} vs reference {:.12e} (error {e:.3e})",
                        got[j], want[j]
                    ));
                }
                if *e > worst.0 {
                    worst = (*e, n.clone());
                }
            }
            line.push_str(&format!(
                "  {key}: loss {loss_err:.2e} grad {:.2e} ({})",
                worst.0, worst.1
            ));
        }
        report.push(line);
    }
    eprintln!("max relative errors per case:\n{}", report.join("\n"));
    assert!(
        failures.is_empty(),
        "Rust and JAX disagree:\n{}",
        failures.join("\n")
    );
}
