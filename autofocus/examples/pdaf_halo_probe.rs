//! What biases the far side of a depth edge when the focus is already right (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_halo_probe`.
//!
//! Renders the 0.8 | 3.1 D step edge (far half left) noiselessly with the focus at the true
//! depth, with the near half textured as usual, a uniform grey, or black, and prints the
//! disparity (px and dioptres) of 16-px column stripes on the far side, by plain SSD and by
//! zero-mean SSD (the difference's mean removed per stripe and shift), both brute force over
//! +-8 px with a parabola through the minimum. The true disparity there is 0.
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::pdaf::DisparityGain;
use svaf_autofocus::{scenes, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn minimum(costs: &[f64], r: i64) -> f64 {
    let (k, _) = costs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .unwrap();
    let mut d = k as f64 - r as f64;
    if k > 0 && k + 1 < costs.len() {
        let (a, b, c) = (costs[k - 1], costs[k], costs[k + 1]);
        let den = a + c - 2.0 * b;
        if den > 0.0 {
            d += 0.5 * (a - c) / den;
        }
    }
    d
}

/// Sums over the 16-px stripe at `x0` (rows 8..h-8) of `e = a(x) - b(x + s)`: `(sum e^2,
/// sum e, count)`, pixels whose shifted partner leaves the image skipped.
fn stripe_sums(a: &GreyImage, b: &GreyImage, x0: usize, s: i64) -> (f64, f64, f64) {
    let (w, h) = a.size();
    let (mut se2, mut se, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for y in 8..h - 8 {
        for x in x0..x0 + 16 {
            let xr = x as i64 + s;
            if xr < 0 || xr >= w as i64 {
                continue;
            }
            let e = (a.get(x, y) - b.get(xr as usize, y)) as f64;
            se2 += e * e;
            se += e;
            n += 1.0;
        }
    }
    (se2, se, n)
}

fn main() {
    let optics = OpticsConfig::prototype();
    let gain = DisparityGain::from_calibration(&Calibration::nominal(optics, 2.0)).unwrap();
    let g = gain.px_per_d_at_focus(0.8);
    let (w, h) = (256usize, 192usize);
    for near in ["textured", "grey", "black"] {
        let mut scene = scenes::step_edge(w, h, 0.8, 3.1, 5);
        for y in 0..h {
            for x in w / 2..w {
                let v = match near {
                    "grey" => 0.5,
                    "black" => 0.0,
                    _ => scene.texture.get(x, y),
                };
                scene.texture.data[y * w + x] = v;
            }
        }
        let truth: GreyImage = scene.depth_d.clone();
        let cam = DualPixelCamera::prototype(scene, None, 0).unwrap();
        let l = cam.render(&truth, PupilPart::Left).unwrap();
        let r = cam.render(&truth, PupilPart::Right).unwrap();
        let rad = 8i64;
        let mut line_ssd = String::new();
        let mut line_z = String::new();
        for s0 in (0..w / 2).step_by(16) {
            let mut ssd = Vec::new();
            let mut zssd = Vec::new();
            for s in -rad..=rad {
                let (se2, se, n) = stripe_sums(&l, &r, s0, s);
                ssd.push(se2 / n);
                zssd.push((se2 - se * se / n) / n);
            }
            let (d1, d2) = (minimum(&ssd, rad), minimum(&zssd, rad));
            line_ssd += &format!("{:6.2}", d1 / g);
            line_z += &format!("{:6.2}", d2 / g);
        }
        println!("near half {near}: far-side stripes x = 0, 16, .. 112 (edge at 128), error in D");
        println!("  SSD   {line_ssd}");
        println!("  ZSSD  {line_z}");
    }
    // The far half focused at `f` (truth 0.8), the near half at its 3.1 D: SSD curve over
    // +-64 px of one stripe next to the edge and one far from it.
    let fs: Vec<f32> = std::env::var("FAR_F")
        .unwrap_or_else(|_| "1.7".into())
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    for f in fs {
        let scene = scenes::step_edge(w, h, 0.8, 3.1, 5);
        let mut focus = scene.depth_d.clone();
        for y in 0..h {
            for x in 0..w / 2 {
                focus.data[y * w + x] = f;
            }
        }
        let cam = DualPixelCamera::prototype(scene, None, 0).unwrap();
        let l = cam.render(&focus, PupilPart::Left).unwrap();
        let r = cam.render(&focus, PupilPart::Right).unwrap();
        let gf = gain.px_per_d_at_focus(f as f64);
        println!(
            "far half at {f} D: own defocus {:+.1} px, halo {:+.1} px (g {gf:.1} px/D)",
            gf * (0.8 - f as f64),
            gf * (3.1 - f as f64)
        );
        // Variants of the views against a multiplicative (partial occlusion) or additive
        // (halo) difference between them: box means over a (2k+1)^2 window.
        let boxmean = |img: &GreyImage, k: usize| -> GreyImage {
            GreyImage::from_fn(w, h, |x, y| {
                let (mut s, mut n) = (0.0f32, 0.0f32);
                for yy in y.saturating_sub(k)..(y + k + 1).min(h) {
                    for xx in x.saturating_sub(k)..(x + k + 1).min(w) {
                        s += img.get(xx, yy);
                        n += 1.0;
                    }
                }
                s / n
            })
        };
        let (lm, rm) = (boxmean(&l, 8), boxmean(&r, 8));
        let ratio = |a: &GreyImage, m: &GreyImage| {
            GreyImage::from_fn(w, h, |x, y| a.get(x, y) / m.get(x, y).max(1e-4))
        };
        let hp = |a: &GreyImage, m: &GreyImage| {
            GreyImage::from_fn(w, h, |x, y| a.get(x, y) - m.get(x, y))
        };
        let variants = [
            ("plain", l.clone(), r.clone()),
            ("ratio17", ratio(&l, &lm), ratio(&r, &rm)),
            ("highpass17", hp(&l, &lm), hp(&r, &rm)),
        ];
        for (name, a, b) in &variants {
            let mut line = String::new();
            for s0 in [16usize, 64, 80, 96, 112] {
                let rad = 40i64;
                let costs: Vec<f64> = (-rad..=rad)
                    .map(|s| {
                        let (se2, _, n) = stripe_sums(a, b, s0, s);
                        if n > 0.0 {
                            se2 / n
                        } else {
                            f64::INFINITY
                        }
                    })
                    .collect();
                line += &format!(" x{s0}: {:+6.1}", minimum(&costs, rad));
            }
            println!("  {name:>10}: disparity px{line}");
        }
        for s0 in [16usize, 64, 96, 112] {
            let mut line = String::new();
            let mut best = (0i64, f64::MAX);
            for s in (-64i64..=64).step_by(4) {
                let (se2, _, n) = stripe_sums(&l, &r, s0, s);
                let c = se2 / n;
                if c < best.1 {
                    best = (s, c);
                }
                line += &format!("{:5.0}", 1e5 * c);
            }
            println!(
                "  x {s0:3}: min at {:+} px; cost x1e5 over -64..64 step 4:\n   {line}",
                best.0
            );
        }
    }
}
