//! SLIC benchmark against scikit-image on a 1224x1024 image (the robot texture, mirrored to
//! 1224 columns), boundary recall against the depth map's discontinuities.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example slic_bench -- write [SCENE_DIR]
//! /tmp/skenv/bin/python autofocus/benches/slic_skimage.py /tmp/svaf_slic
//! cargo run --release -p svaf-autofocus --example slic_bench -- compare [SCENE_DIR]
//! ```
use std::path::Path;
use std::time::Instant;
use svaf_autofocus::superpixel::{boundary::jumps, boundary_recall, Segmentation, Slic};

const OUT: &str = "/tmp/svaf_slic";
const N_SEGMENTS: usize = 1000;
const COMPACTNESS: f32 = 10.0;
const TOLERANCE_PX: usize = 2;

fn mirror_to(img: &image::RgbImage, w: u32) -> image::RgbImage {
    let w0 = img.width();
    image::RgbImage::from_fn(w, img.height(), |x, y| {
        let xx = if x < w0 { x } else { 2 * w0 - 2 - x };
        *img.get_pixel(xx, y)
    })
}

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "compare".into());
    let dir = std::env::args()
        .nth(2)
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let dir = Path::new(&dir);
    let tex = image::open(dir.join("texture.png"))
        .expect("texture")
        .to_rgb8();
    let dep = image::open(dir.join("diopter.png"))
        .expect("depth")
        .to_luma8();
    let rgb = mirror_to(&tex, 1224);
    let dep_rgb = image::RgbImage::from_fn(dep.width(), dep.height(), |x, y| {
        let v = dep.get_pixel(x, y)[0];
        image::Rgb([v, v, v])
    });
    let dep = mirror_to(&dep_rgb, 1224);
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let depth_d: Vec<f32> = dep.pixels().map(|p| p.0[0] as f32 / 255.0 * 4.0).collect();
    // Ground truth: depth jumps above 0.1 D between neighbours.
    let truth = jumps(&depth_d, w, h, 0.1);
    let slic = Slic {
        n_segments: N_SEGMENTS,
        compactness: COMPACTNESS,
        max_iter: 10,
        ..Slic::default()
    };
    if mode == "write" {
        std::fs::create_dir_all(OUT).unwrap();
        rgb.save(format!("{OUT}/input.png")).unwrap();
        let params = serde_json::json!({"n_segments": N_SEGMENTS, "compactness": COMPACTNESS,
            "max_iter": slic.max_iter, "repeats": 3});
        std::fs::write(format!("{OUT}/params.json"), params.to_string()).unwrap();
        println!("wrote {OUT}/input.png ({w}x{h}) and params.json");
        return;
    }
    for _ in 0..3 {
        stages(&rgb, &slic);
    }
    let mut times = Vec::new();
    let mut seg = None;
    for _ in 0..7 {
        let t0 = Instant::now();
        seg = Some(slic.segment_rgb8(&rgb));
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    let seg = seg.unwrap();
    let r = boundary_recall(&seg, &truth, TOLERANCE_PX).unwrap();
    println!(
        "svaf Slic: {w}x{h}, K={N_SEGMENTS}, m={COMPACTNESS}: median {:.1} ms, {} labels, boundary recall {:.4}",
        times[3], seg.n_labels, r
    );
    for iters in [3usize, 5] {
        let s2 = Slic {
            max_iter: iters,
            ..slic
        };
        let mut t = Vec::new();
        let mut sg = None;
        for _ in 0..7 {
            let t0 = Instant::now();
            sg = Some(s2.segment_rgb8(&rgb));
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        let sg = sg.unwrap();
        println!(
            "svaf Slic max_iter={iters}: median {:.1} ms, {} labels, boundary recall {:.4}",
            t[3],
            sg.n_labels,
            boundary_recall(&sg, &truth, TOLERANCE_PX).unwrap()
        );
    }
    let sk = Path::new(OUT).join("skimage_labels.npy");
    if sk.exists() {
        let arr: ndarray::Array2<u32> = ndarray_npy::read_npy(&sk).expect("npy");
        let labels: Vec<u32> = arr.iter().copied().collect();
        let sseg = Segmentation::compact(labels, w, h);
        let rs = boundary_recall(&sseg, &truth, TOLERANCE_PX).unwrap();
        let timing: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(Path::new(OUT).join("skimage_timing.json")).unwrap(),
        )
        .unwrap();
        let sk_ms = timing["median_ms"].as_f64().unwrap();
        println!(
            "skimage slic: median {sk_ms:.1} ms, {} labels, boundary recall {rs:.4}",
            sseg.n_labels
        );
        println!(
            "ratio svaf/skimage time = 1/{:.1}; recall difference {:+.2} %",
            sk_ms / times[3],
            (r - rs) / rs * 100.0
        );
    } else {
        println!(
            "(no {} yet: run autofocus/benches/slic_skimage.py)",
            sk.display()
        );
    }
}

#[allow(dead_code)]
pub fn stages(rgb: &image::RgbImage, slic: &Slic) {
    use svaf_autofocus::superpixel::slic::{enforce_connectivity, update_centres, LabImage};
    let t = Instant::now();
    let lab = LabImage::from_rgb8(rgb);
    let t_lab = t.elapsed().as_secs_f64() * 1e3;
    let c = slic.initial_centres(&lab);
    let t = Instant::now();
    let l = slic.assign(&lab, &c);
    let t_assign = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let c2 = update_centres(&lab, &l, &c);
    let t_update = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let s = enforce_connectivity(&l, lab.width, lab.height, 500);
    let t_conn = t.elapsed().as_secs_f64() * 1e3;
    println!(
        "stages: lab {t_lab:.1} ms, assign {t_assign:.1} ms, update {t_update:.1} ms, connectivity {t_conn:.1} ms ({} {})",
        c2.len(),
        s.n_labels
    );
}
