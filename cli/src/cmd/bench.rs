//! `svaf-calib bench`: times the core kernels; prints one JSON object per line
//! `{"kernel": ..., "size": ..., "median_ms": ...}` (plus extra fields).

use anyhow::Result;
use clap::Args;
use std::time::Instant;
use svaf_model::loss::{batch_loss_grad, FrameData, FrameObs, LossKind};
use svaf_model::{
    Frame, FrameParams, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams,
    View,
};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Repeats per kernel (the median is reported).
    #[arg(long, default_value_t = 15)]
    pub repeats: usize,
    /// Only kernels whose name contains this.
    #[arg(long, default_value = "")]
    pub filter: String,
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
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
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
    let want = |k: &str| args.filter.is_empty() || k.contains(&args.filter);
    let o = OpticsConfig::prototype();
    let noll = bench_noll();
    let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
    for (i, z) in sys.zernike_waves.iter_mut().enumerate() {
        *z = 0.02 * ((i as f64) * 0.7).sin();
    }
    for pupil_n in [64usize, 128, 256] {
        // A 64x64 crop needs a field of view above 64 px: pupil 64 cannot hold it.
        let crop = if pupil_n == 64 { 48 } else { 64 };
        let model = PupilPsf::new(
            o,
            SamplingSpec::new(pupil_n, crop),
            Spectrum::mono(o.wavelength_m),
            &noll,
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
                    .forward(&sys, f, [fp.cx_px, fp.cy_px], &mut Default::default())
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
            let m = median_ms(args.repeats * 3, || {
                let _ = svaf_model::loss::frame_loss_grad(
                    &model,
                    &sys,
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
            let m = median_ms(args.repeats * 3, || {
                let _ = model
                    .forward(&sys, &obs[3].frame, [fp.cx_px, fp.cy_px], &mut ws)
                    .unwrap();
            });
            emit("psf_forward_single", &size, m, ", \"threads\": 1");
        }
        if want("psf_value_grad_batch21") {
            let m = median_ms(args.repeats, || {
                let _ = batch_loss_grad(&model, &sys, &obs, LossKind::PoissonNll).unwrap();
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
    }
    Ok(())
}
