//! `svaf-calib bench`: times the core kernels; prints one JSON object per line
//! `{"kernel": ..., "size": ..., "median_ms": ...}` (plus extra fields).

use anyhow::{Context, Result};
use clap::Args;
use std::time::Instant;
use svaf_model::loss::{batch_loss_grad, FrameData, FrameObs, LossKind};
use svaf_model::{
    Frame, FrameParams, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams,
    View,
};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Repeats per kernel, 1 to 10000 (the median is reported).
    #[arg(long, default_value_t = 15)]
    pub repeats: usize,
    /// Only kernels whose name contains this.
    #[arg(long, default_value = "")]
    pub filter: String,
    /// Python of a JAX environment (e.g. `.venv-jax/bin/python` after `tests/reference/check.sh`):
    /// also time `tests/reference/bench_jax.py` in the same run and print the ratios.
    #[arg(long)]
    pub jax_python: Option<std::path::PathBuf>,
}

/// The JAX-matched case of `tests/reference/bench_jax.py`: one PSF, 64x64 crop, 15 Zernike terms
/// (Noll 2..16), Poisson NLL, loss and full gradient. Returns the median ms.
fn jax_case(pupil_n: usize, repeats: usize) -> Result<f64> {
    const RAMP: f64 = 0.05;
    const DEFOCUS_D: f64 = 0.1;
    const CROP: usize = 64;
    let o = OpticsConfig::prototype();
    let noll: Vec<usize> = (2..17).collect();
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    sys.c0_m2 *= 1.01;
    sys.plate_rotation_rad = 0.02;
    sys.cp1_radius_m *= 0.97;
    sys.zernike_waves = (0..15)
        .map(|i| 0.05 * if i % 2 == 0 { 1.0 } else { -1.0 } / (1.0 + 0.2 * i as f64))
        .collect();
    let frame = Frame {
        object_d: 2.0 + o.nominal_focus_gain_d_per_cpx() * RAMP + DEFOCUS_D,
        ramp_cycles_per_px: RAMP,
        view: View::Full,
    };
    let fp = FrameParams {
        cx_px: 31.8,
        cy_px: 31.3,
        amplitude: 5e4,
        background: 3.0,
    };
    let model = PupilPsf::new(
        o,
        SamplingSpec::new(pupil_n, CROP),
        Spectrum::mono(530e-9),
        &noll,
    )?;
    let mut ws = Default::default();
    let psf = model.forward(&sys, &frame, [fp.cx_px, fp.cy_px], &mut ws)?;
    let counts: Vec<f64> = psf
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let (r, c) = ((i / CROP) as f64, (i % CROP) as f64);
            (5e4 * p + 3.0) * (1.0 + 0.1 * (0.7 * r + 0.3 * c).sin())
        })
        .collect();
    let weights = vec![1.0; CROP * CROP];
    let data = FrameData {
        counts: &counts,
        weights: &weights,
    };
    Ok(median_ms(repeats, || {
        let g = svaf_model::loss::frame_loss_grad(
            &model,
            &sys,
            &frame,
            &fp,
            &data,
            LossKind::PoissonNll,
            &mut ws,
        )
        .expect("benchmark case is valid");
        std::hint::black_box(g);
    }))
}

/// Median wall time in ms of `f` over `repeats` runs after one warm-up.
pub fn median_ms(repeats: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    t[t.len() / 2]
}

fn emit(kernel: &str, size: &str, median: f64, extra: &str) {
    println!(
        "{{\"kernel\": \"{kernel}\", \"size\": \"{size}\", \"median_ms\": {median:.4}{extra}}}"
    );
}

/// The 15-term Zernike block used by the benchmarks (Noll 4..=18).
pub fn bench_noll() -> Vec<usize> {
    (4..=18).collect()
}

pub fn run(args: BenchArgs) -> Result<()> {
    super::bounds::count_in("--repeats", args.repeats, 1, 10_000)?;
    let want = |k: &str| args.filter.is_empty() || k.contains(&args.filter);
    if want("svaf_loss_grad") || args.jax_python.is_some() {
        let mut ours = Vec::new();
        for (pupil_n, reps) in [(128usize, 50usize), (256, 20)] {
            let m = jax_case(pupil_n, reps.max(args.repeats))?;
            let size = format!("pupil{pupil_n}_fft{}", 2 * pupil_n);
            emit("svaf_loss_grad", &size, m, ", \"threads\": 1");
            ours.push((size, m));
        }
        if let Some(py) = &args.jax_python {
            let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../tests/reference/bench_jax.py");
            let out = std::process::Command::new(py)
                .arg(&script)
                .output()
                .with_context(|| format!("running {} {}", py.display(), script.display()))?;
            anyhow::ensure!(
                out.status.success(),
                "{} failed: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr)
            );
            for line in String::from_utf8_lossy(&out.stdout).lines() {
                println!("{line}");
                let v: serde_json::Value = serde_json::from_str(line)
                    .with_context(|| format!("bench_jax.py printed `{line}`"))?;
                let (Some(size), Some(jax)) = (v["size"].as_str(), v["median_ms"].as_f64()) else {
                    continue;
                };
                if let Some((_, m)) = ours.iter().find(|(s, _)| s == size) {
                    println!(
                        "{{\"kernel\": \"ratio_svaf_over_jax\", \"size\": \"{size}\", \"ratio\": {:.3}, \"svaf_ms\": {m:.4}, \"jax_ms\": {jax:.4}}}",
                        m / jax
                    );
                }
            }
        }
    }
    let o = OpticsConfig::prototype();
    let noll = bench_noll();
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    for (i, z) in sys.zernike_waves.iter_mut().enumerate() {
        *z = 0.02 * ((i as f64) * 0.7).sin();
    }
    if want("fit_psf_stack") {
        bench_fit(args.repeats.clamp(1, 3))?;
    }
    if want("pattern") {
        for (kernel, size, ms) in super::bench_slm::bench_pattern() {
            emit(&kernel, &size, ms, "");
        }
    }
    if want("autofocus") || want("sim") || want("slic") {
        for (kernel, size, ms) in super::bench_af::bench_autofocus() {
            if want(&kernel) || want("autofocus") {
                emit(&kernel, &size, ms, "");
            }
        }
    }
    if want("pdaf") || want("autofocus") {
        for (kernel, size, ms, extra) in super::bench_pdaf::bench_pdaf(args.repeats) {
            emit(&kernel, &size, ms, &extra);
        }
    }
    for (kernel, size, ms) in super::bench_stages::bench_estimates(&want) {
        emit(&kernel, &size, ms, "");
    }
    for pupil_n in [64usize, 128, 256] {
        bench_psf(pupil_n, o, &noll, &sys, args.repeats, &want)?;
    }
    Ok(())
}

/// The PSF kernels at `pupil_n` (the 64-sample pupil on a 48x48 crop, the others 64x64): one
/// frame's loss and gradient, one forward model and the 21-frame batch, each when `want`ed.
fn bench_psf(
    pupil_n: usize,
    o: OpticsConfig,
    noll: &[usize],
    sys: &SystemParams,
    repeats: usize,
    want: &dyn Fn(&str) -> bool,
) -> Result<()> {
    // A 64x64 crop needs a field of view above 64 px: pupil 64 cannot hold it.
    let crop = if pupil_n == 64 { 48 } else { 64 };
    let model = PupilPsf::new(
        o,
        SamplingSpec::new(pupil_n, crop),
        Spectrum::mono(o.wavelength_m),
        noll,
    )?;
    let max_defocus = if pupil_n == 64 { 0.25 } else { 0.5 };
    let frames: Vec<Frame> = (0..21)
        .map(|i| {
            let ramp = -0.1 + 0.01 * i as f64;
            Frame {
                object_d: sys.focus_offset_d
                    + sys.focus_gain_d_per_cpx * ramp
                    + max_defocus * ((i as f64) * 0.9).sin(),
                ramp_cycles_per_px: ramp,
                view: View::Full,
            }
        })
        .collect();
    let centre = (crop as f64 - 1.0) / 2.0;
    let fp = FrameParams {
        cx_px: centre + 0.3,
        cy_px: centre - 0.2,
        amplitude: 1e5,
        background: 2.0,
    };
    let data: Vec<Vec<f64>> = frames
        .iter()
        .map(|f| {
            let p = model
                .forward(sys, f, [fp.cx_px, fp.cy_px], &mut Default::default())
                .unwrap();
            p.iter()
                .map(|v| fp.amplitude * v + fp.background + 0.5)
                .collect()
        })
        .collect();
    let weights = vec![1.0; crop * crop];
    let obs: Vec<FrameObs> = frames
        .iter()
        .zip(&data)
        .map(|(f, d)| FrameObs {
            frame: *f,
            params: fp,
            data: FrameData {
                counts: d,
                weights: &weights,
            },
        })
        .collect();
    let size = format!("pupil{pupil_n}_fft{}_crop{crop}_z15", 2 * pupil_n);
    if want("psf_loss_grad_single") {
        let mut ws = Default::default();
        let m = median_ms(repeats * 3, || {
            let _ = svaf_model::loss::frame_loss_grad(
                &model,
                sys,
                &obs[3].frame,
                &fp,
                &obs[3].data,
                LossKind::PoissonNll,
                &mut ws,
            )
            .unwrap();
        });
        emit("psf_loss_grad_single", &size, m, ", \"threads\": 1");
    }
    if want("psf_forward_single") {
        let mut ws = Default::default();
        let m = median_ms(repeats * 3, || {
            let _ = model
                .forward(sys, &obs[3].frame, [fp.cx_px, fp.cy_px], &mut ws)
                .unwrap();
        });
        emit("psf_forward_single", &size, m, ", \"threads\": 1");
    }
    if want("psf_value_grad_batch21") {
        let m = median_ms(repeats, || {
            let _ = batch_loss_grad(&model, sys, &obs, LossKind::PoissonNll).unwrap();
        });
        emit(
            "psf_value_grad_batch21",
            &size,
            m,
            &format!(
                ", \"per_psf_ms\": {:.4}, \"threads\": {}",
                m / 21.0,
                rayon::current_num_threads()
            ),
        );
    }
    Ok(())
}

/// The fit benchmark (target 2 s, `docs/benchmarks.md`, "Calibration"): 21 depths x 5 ramps,
/// 64x64 crops, pupil model with 15 Zernike terms (Noll 5..=19); simulated once into a
/// temporary folder, then fitted from the coarse start. Then `fit_psf_stack_kernel` rows: the
/// default fit's kernels at its start, median of 5 (`bench_stages::bench_fit_kernels`).
fn bench_fit(repeats: usize) -> Result<()> {
    let depths: Vec<String> = (0..21)
        .map(|i| format!("{:.2}", 1.0 + 0.1 * i as f64))
        .collect();
    let truth = format!(
        r#"kind = "psf_stack"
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
zernike = {{ "5" = 0.04, "7" = -0.03, "8" = 0.02, "11" = 0.03 }}
[detector]
photons = 100000.0
background_photons = 5.0
read_noise_e = 2.0
dark_offset_adu = 100.0
seed = 3
[stack]
depths_d = [{}]
ramps_cpx = [-0.08, -0.04, 0.0, 0.04, 0.08]
image_size = 64
pupil_n = 128
"#,
        depths.join(", ")
    );
    let scratch = svaf_calib::publish::cleanup::ScratchDir::new("svaf-bench-fit")?;
    let dir = scratch.path().join("stack");
    let t: svaf_calib::simulate::Truth = toml::from_str(&truth)?;
    svaf_calib::simulate::simulate(&t, &truth, &dir, true)?;
    // The default sampling (3x, unbiased against an 8x render) and the Nyquist-rate 2x; the
    // peer row holds the object-space defocus scale (one parameter fewer).
    let mut kernels = Vec::new();
    for (fft_factor, fit_scale) in [(3usize, true), (3, false), (2, true)] {
        let opts = svaf_calib::fit::FitOptions {
            pupil_n: 128,
            crop: 64,
            noll: (5..=19).collect(),
            max_iters: 60,
            fft_factor,
            fit_object_defocus_scale: fit_scale,
            ..Default::default()
        };
        let stack = svaf_calib::fit::prepare(&dir, &opts)?;
        let mut last = None;
        let m = median_ms(repeats, || {
            last = Some(
                svaf_calib::fit::fit_stack(stack.clone(), &opts, std::sync::Arc::new(|_, _| {}))
                    .expect("benchmark fit"),
            );
        });
        let r = last.expect("ran");
        if fft_factor == 3 && fit_scale {
            kernels = super::bench_stages::bench_fit_kernels(&stack, &opts, 5)?;
        }
        emit(
            "fit_psf_stack",
            &format!(
                "21x5_frames_crop64_pupil128_fft{fft_factor}x_z15{}",
                if fit_scale { "" } else { "_scale_held" }
            ),
            m,
            &format!(
                ", \"iterations\": {}, \"chi2_dof\": {:.3}, \"frames_used\": {}, \"threads\": {}",
                r.iterations,
                r.chi2_dof,
                r.calibration.fit["frames_used"],
                rayon::current_num_threads()
            ),
        );
    }
    // The default fit's kernels at its start (`bench_stages.rs`).
    for (name, ms) in kernels {
        emit(
            "fit_psf_stack_kernel",
            &format!("{name}, 21x5_frames_crop64_pupil128_fft3x_z15"),
            ms,
            &format!(", \"threads\": {}", rayon::current_num_threads()),
        );
    }
    drop(scratch);
    Ok(())
}
