use svaf_calib::register::{self, corners::CornerDetector, gray::GrayF32};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let pat = GrayF32::from_image(&image::open(&a[1]).unwrap());
    let cap = GrayF32::from_image(&image::open(&a[2]).unwrap());
    let t = std::time::Instant::now();
    let pv = register::analyse_pattern(&pat, "pattern");
    match &pv {
        Ok(v) => println!(
            "pattern: {} cands {} nodes extent {:?} frame {:?} dots {:?}",
            v.candidates,
            v.lattice.nodes.len(),
            v.lattice.extent(),
            v.frame,
            v.dots
        ),
        Err(e) => println!("{e}"),
    }
    println!("{:?}", t.elapsed());
    let cfg = register::RegisterConfig::default();
    let c = cfg.detector.detect(&cap);
    println!("capture cands {}", c.len());
    dump(&cap, &c, "/tmp/cands.png");
    let cv = register::analyse_capture(&cap, "capture", &cfg, 88);
    match &cv {
        Ok(v) => println!(
            "capture: {} cands {} nodes extent {:?} spacing {} frame {:?} dots {:?}",
            v.candidates,
            v.lattice.nodes.len(),
            v.lattice.extent(),
            v.lattice.spacing_px,
            v.frame,
            v.dots
        ),
        Err(e) => println!("{e}"),
    }
    println!("{:?}", t.elapsed());
    if let (Ok(p), Ok(c)) = (pv, cv) {
        match register::register_views(&p, &c, &cfg) {
            Ok(r) => {
                println!(
                    "rms {} points {} mirrored {} H {}",
                    r.rms_px, r.points, r.mirrored, r.homography
                );
                let mut res: Vec<f64> = r.correspondences.iter().map(|c| c.residual_px).collect();
                res.sort_by(|a, b| a.total_cmp(b));
                println!("{:?}", &res[res.len() - 5..]);
                for c in &r.correspondences {
                    if c.residual_px > 3.0 || !c.inlier {
                        println!(
                            "{:.1} {:.1} -> {:.1} {:.1} res {:.2} in {}",
                            c.camera_x, c.camera_y, c.slm_x, c.slm_y, c.residual_px, c.inlier
                        );
                    }
                }
            }
            Err(e) => println!("{e}"),
        }
    }
}
#[allow(dead_code)]
pub fn dump(cap: &GrayF32, c: &[svaf_calib::register::corners::Candidate], path: &str) {
    let mut img = image::RgbImage::new(cap.width as u32, cap.height as u32);
    let (lo, hi) = cap.min_max();
    for y in 0..cap.height {
        for x in 0..cap.width {
            let v = ((cap.at(x, y) - lo) / (hi - lo) * 255.0) as u8;
            img.put_pixel(x as u32, y as u32, image::Rgb([v, v, v]));
        }
    }
    let mx = c.iter().map(|c| c.strength).fold(0.0, f64::max);
    for p in c {
        let s = (p.strength / mx * 255.0) as u8;
        for d in -3i32..=3 {
            for (dx, dy) in [(d, 0), (0, d)] {
                let (x, y) = (p.x as i32 + dx, p.y as i32 + dy);
                if x >= 0 && y >= 0 && (x as usize) < cap.width && (y as usize) < cap.height {
                    img.put_pixel(x as u32, y as u32, image::Rgb([255, 255 - s, 0]));
                }
            }
        }
    }
    img.save(path).unwrap();
}
