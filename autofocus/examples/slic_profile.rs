//! SLIC stage timings on the benchmark image (robot texture mirrored to 1224x1024): medians of
//! `N` runs of the Lab conversion, whole segmentations at 1 and 10 iterations (their difference
//! / 9 is one assignment-and-update round) and the connectivity step.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example slic_profile [SCENE_DIR] [N]
//! ```
use std::time::Instant;
use svaf_autofocus::superpixel::slic::{enforce_connectivity, LabImage};
use svaf_autofocus::superpixel::Slic;

fn median_ms(n: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.total_cmp(b));
    if std::env::var_os("SLIC_PROFILE_MIN").is_some() {
        t[0]
    } else {
        t[n / 2]
    }
}

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let n: usize = std::env::args()
        .nth(2)
        .map_or(15, |s| s.parse().expect("N"));
    let tex = image::open(std::path::Path::new(&dir).join("texture.png"))
        .expect("texture")
        .to_rgb8();
    let w0 = tex.width();
    let rgb = image::RgbImage::from_fn(1224, tex.height(), |x, y| {
        *tex.get_pixel(if x < w0 { x } else { 2 * w0 - 2 - x }, y)
    });
    let slic = Slic {
        n_segments: 1000,
        compactness: 10.0,
        max_iter: 10,
        ..Slic::default()
    };
    let one = Slic {
        max_iter: 1,
        ..slic
    };
    let raw = Slic {
        enforce_connectivity: false,
        ..slic
    };
    let lab = LabImage::from_rgb8(&rgb);
    // SLIC_PROFILE_ONLY=full|lab|seg1|seg10: run just that N times (for `perf stat`).
    if let Ok(only) = std::env::var("SLIC_PROFILE_ONLY") {
        for _ in 0..n {
            match only.as_str() {
                "full" => drop(std::hint::black_box(slic.segment_rgb8(&rgb))),
                "lab" => drop(std::hint::black_box(LabImage::from_rgb8(&rgb))),
                "seg1" => drop(std::hint::black_box(one.segment_lab(&lab))),
                "seg10" => drop(std::hint::black_box(slic.segment_lab(&lab))),
                _ => panic!("SLIC_PROFILE_ONLY: full, lab, seg1 or seg10"),
            }
        }
        return;
    }
    let t_lab = median_ms(n, || {
        std::hint::black_box(LabImage::from_rgb8(&rgb));
    });
    let t_full = median_ms(n, || {
        std::hint::black_box(slic.segment_rgb8(&rgb));
    });
    let t_1 = median_ms(n, || {
        std::hint::black_box(one.segment_lab(&lab));
    });
    let t_10 = median_ms(n, || {
        std::hint::black_box(slic.segment_lab(&lab));
    });
    let labels = raw.segment_lab(&lab).labels;
    let (w, h) = (lab.width, lab.height);
    let min = (0.5 * (w * h) as f32 / 1015.0) as usize;
    let t_conn = median_ms(n, || {
        std::hint::black_box(enforce_connectivity(&labels, w, h, min));
    });
    println!(
        "full {t_full:.1} ms | lab {t_lab:.1} | segment_lab 1 iter {t_1:.1}, 10 iter {t_10:.1} \
         -> round {:.2} | connectivity {t_conn:.1}",
        (t_10 - t_1) / 9.0
    );
}
