//! Time the level-2 model's loss + full gradient for one PSF, the same case as
//! `tests/reference/bench_jax.py`: 64x64 crop, 15 Zernike terms (Noll 2..16), Poisson NLL, at
//! pupil 128 / FFT 256 and pupil 256 / FFT 512. Median over repeated runs after a warm-up; one JSON
//! object per line, `{"kernel": "svaf_loss_grad", "size": "pupil128_fft256", "median_ms": ...}`.
//!
//! ```text
//! flock /tmp/svaf-build.lock cargo run --release -p svaf-model --example bench_loss_grad
//! ```

use std::time::Instant;
use svaf_model::loss::{frame_loss_grad, FrameData, LossKind};
use svaf_model::{
    Frame, FrameParams, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams,
    View,
};

const RAMP: f64 = 0.05;
const DEFOCUS_D: f64 = 0.1;
const CROP: usize = 64;

fn bench(pupil_n: usize, fft_n: usize, repeats: usize, warmup: usize) -> f64 {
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
        cx_px: 31.5 + 0.3,
        cy_px: 31.5 - 0.2,
        amplitude: 5e4,
        background: 3.0,
    };
    let sampling = SamplingSpec {
        pupil_n,
        fft_n,
        crop_rows: CROP,
        crop_cols: CROP,
    };
    let model = PupilPsf::new(o, sampling, Spectrum::mono(530e-9), &noll).expect("model");
    let mut ws = Default::default();
    let psf = model
        .forward(&sys, &frame, [fp.cx_px, fp.cy_px], &mut ws)
        .expect("forward");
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
    let mut run = || {
        let g = frame_loss_grad(
            &model,
            &sys,
            &frame,
            &fp,
            &data,
            LossKind::PoissonNll,
            &mut ws,
        )
        .expect("loss");
        std::hint::black_box(g);
    };
    for _ in 0..warmup {
        run();
    }
    let mut times: Vec<f64> = (0..repeats)
        .map(|_| {
            let t0 = Instant::now();
            run();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let m = times.len();
    if m % 2 == 1 {
        times[m / 2]
    } else {
        0.5 * (times[m / 2 - 1] + times[m / 2])
    }
}

fn main() {
    for (pupil_n, fft_n, repeats) in [(128, 256, 50), (256, 512, 20)] {
        let ms = bench(pupil_n, fft_n, repeats, 3);
        println!(
            "{{\"kernel\": \"svaf_loss_grad\", \"size\": \"pupil{pupil_n}_fft{fft_n}\", \"median_ms\": {ms:.4}}}"
        );
    }
}
