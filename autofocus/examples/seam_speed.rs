//! Cost of the focus seams in the pyramid estimator (diagnostic):
//! `cargo run --release -p svaf-autofocus --example seam_speed`.
//!
//! A 1224x1024 textured pair shifted per 48-px block, ~550 blocks, +-112 px: median time of
//! the plain estimate, with a uniform focus map (no seam), and with a focus map whose blocks
//! differ by 0.3 D (a seam on every block border).
use std::time::Instant;
use svaf_autofocus::disparity::{DisparityEstimator, DisparityParams, FocusSeams, Pyramid};
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{scenes, GreyImage};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let (w, h, bs) = (1224usize, 1024usize, 48usize);
    let tex = scenes::texture(w, h, 3);
    let nx = w.div_ceil(bs);
    let label = |x: usize, y: usize| (y / bs * nx + x / bs) as u32;
    let seg = Segmentation {
        width: w,
        height: h,
        labels: (0..w * h).map(|i| label(i % w, i / w)).collect(),
        n_labels: nx * h.div_ceil(bs),
    };
    let shift = |l: u32| (l as i64 * 7 % 31) - 15;
    let right = GreyImage::from_fn(w, h, |x, y| {
        let xs = (x as i64 - shift(label(x, y))).clamp(0, w as i64 - 1) as usize;
        tex.get(xs, y)
    });
    let p = DisparityParams {
        max_disparity_px: 112,
        noise_sigma: Some(0.01),
        ..Default::default()
    };
    let uniform = GreyImage::filled(w, h, 1.5);
    let blocks = GreyImage::from_fn(w, h, |x, y| 0.3 * (label(x, y) % 7) as f32);
    let reps = 15;
    let time = |seams: Option<&FocusSeams>| {
        median(
            (0..reps)
                .map(|_| {
                    let t = Instant::now();
                    let e = Pyramid
                        .estimate_with(&tex, &right, &seg, seams, &p)
                        .unwrap();
                    std::hint::black_box(e);
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect(),
        )
    };
    let s = |f| FocusSeams {
        focus_d: f,
        step_d: 0.15,
        min_share: 0.25,
    };
    for _ in 0..2 {
        println!(
            "plain {:.2} ms | uniform focus {:.2} ms | seam on every block {:.2} ms",
            time(None),
            time(Some(&s(&uniform))),
            time(Some(&s(&blocks)))
        );
    }
}
