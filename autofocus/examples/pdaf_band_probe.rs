//! What a band of a 0.8 | 3.1 D step edge reads when it alone is shown at the wrong focus
//! (diagnostic): `cargo run --release -p svaf-autofocus --example pdaf_band_probe -- [band_focus_d]
//! [x0] [x1]`. The 256x192 step edge has its edge at x = 128 (0.8 D left, 3.1 D right); every
//! pixel is shown at its true depth except the band `x0..x1` (default 96..128, the far side next
//! to the edge), shown at `band_focus_d` (default 3.1, the near side's focus: the state the
//! loop sticks in from a 4 D start). Noiseless. Prints the views' column means (left / right)
//! across the edge, the band's mean cost by shift with its partners kept inside the band (what
//! the focus seams allow) and anywhere in the row, and both estimators' reading of the band
//! with and without seams (`MAXD`: the search range, default 64 px).
//!
//! Session 13 found: shown at 3.1 D, the 32-px band needs about -62 px but its partners leave
//! the band beyond +-32 px, so the seamed cost falls all the way to the support's edge: both
//! estimators read -24 px at confidence 0 (the sign right, the size a bound), and without seams
//! the sharp neighbour pulls the reading to -0.1 px at confidence 1.0.
use svaf_autofocus::disparity::{self, DisparityParams, FocusSeams};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{scenes, Camera, GreyImage};

fn main() {
    let a: Vec<f64> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("a number"))
        .collect();
    let band_f = a.first().copied().unwrap_or(3.1) as f32;
    let x0 = a.get(1).copied().unwrap_or(96.0) as usize;
    let x1 = a.get(2).copied().unwrap_or(128.0) as usize;
    let (w, h, edge) = (256, 192, 128);
    let scene = scenes::step_edge(w, h, 0.8, 3.1, 5);
    let mut cam = DualPixelCamera::prototype(scene, None, 0).expect("camera");
    let in_band = |x: usize| x >= x0 && x < x1;
    let focus = GreyImage::from_fn(w, h, |x, _| {
        if in_band(x) {
            band_f
        } else if x < edge {
            0.8
        } else {
            3.1
        }
    });
    let cap = cam.capture(&focus).expect("capture");
    let (l, r) = (cap.left.expect("left view"), cap.right.expect("right view"));
    let col =
        |im: &GreyImage, x: usize| (0..h).map(|y| im.get(x, y) as f64).sum::<f64>() / h as f64;
    let mut line = String::new();
    for x in (64..160).step_by(4) {
        line += &format!(" {x}:{:.3}/{:.3}", col(&l, x), col(&r, x));
    }
    println!("column means left/right:{line}");
    for seamed in [true, false] {
        let mut line = String::new();
        for d in (-40i64..=40).step_by(4) {
            let (mut sq, mut n) = (0.0f64, 0usize);
            for y in 0..h {
                for x in x0..x1 {
                    let xp = x as i64 + d;
                    let ok = if seamed {
                        xp >= x0 as i64 && xp < x1 as i64
                    } else {
                        xp >= 0 && xp < w as i64
                    };
                    if ok {
                        let e = (l.get(x, y) - r.get(xp as usize, y)) as f64;
                        sq += e * e;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                line += &format!(" {d}:{:.2e}", sq / n as f64);
            }
        }
        let what = if seamed {
            "inside the band"
        } else {
            "anywhere"
        };
        println!("band cost by shift, partners {what}:{line}");
    }
    // Three regions: the band and the rest of either side.
    let seg = Segmentation {
        width: w,
        height: h,
        labels: (0..w * h)
            .map(|i| match i % w {
                x if in_band(x) => 1,
                x if x < edge => 0,
                _ => 2,
            })
            .collect(),
        n_labels: 3,
    };
    let max_d = std::env::var("MAXD")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64);
    let dp = DisparityParams {
        max_disparity_px: max_d,
        noise_sigma: Some(0.002),
        ..Default::default()
    };
    let seams = FocusSeams {
        focus_d: &focus,
        step_d: 0.15,
        min_share: 0.25,
    };
    for name in disparity::NAMES {
        let e = disparity::by_name(name).expect("estimator");
        let with = e
            .estimate_with(&l, &r, &seg, Some(&seams), &dp)
            .expect("estimate");
        let without = e.estimate_with(&l, &r, &seg, None, &dp).expect("estimate");
        for (what, est) in [("with seams", with[1]), ("without", without[1])] {
            println!(
                "{name:>11} {what:>10}: {:+.2} px, confidence {:.2}, sigma {:.3} px",
                est.disparity_px, est.confidence, est.sigma_px
            );
        }
    }
}
