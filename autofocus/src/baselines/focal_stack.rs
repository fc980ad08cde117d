//! Focal stack: `n` uniform-focus captures, merged per pixel by a focus measure.
//!
//! Foci are the centres of `n` equal bins of the working range ([`super::bin_centres`]). The
//! per-pixel focus measure is the squared 4-neighbour Laplacian averaged over a
//! `(2r + 1)^2` box ([`crate::cdaf::box_blur`], replicated borders); each output pixel is taken
//! from the capture with the largest measure (ties keep the earlier capture), and the depth
//! estimate is that capture's focus. No blending across captures: a seam is visible where the
//! winner changes, which is what the PSNR then measures.
//!
//! Failure behaviour: in textureless regions every capture scores alike and the choice is
//! decided by noise (the merged value is still a plausible capture of that region, so the error
//! is small there). Light leaking from a defocused neighbour over a depth edge can win over a
//! flat in-focus region (the same weakness as contrast autofocus).

use super::{bin_centres, AifResult, AllInFocusMethod, Setup};
use crate::camera::Camera;
use crate::cdaf::box_blur;
use crate::error::Result;
use crate::image::GreyImage;

/// The focal-stack baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalStack {
    /// Number of captures.
    pub n: usize,
    /// Radius of the focus-measure window, pixels.
    pub window_radius_px: usize,
}

impl Default for FocalStack {
    fn default() -> Self {
        Self {
            n: 5,
            window_radius_px: 4,
        }
    }
}

/// Squared 4-neighbour Laplacian per pixel (replicated borders).
pub fn laplacian_energy(img: &GreyImage) -> GreyImage {
    let (w, h) = img.size();
    GreyImage::from_fn(w, h, |x, y| {
        let at = |dx: i64, dy: i64| {
            let xx = (x as i64 + dx).clamp(0, w as i64 - 1) as usize;
            let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
            img.get(xx, yy)
        };
        let l = at(-1, 0) + at(1, 0) + at(0, -1) + at(0, 1) - 4.0 * at(0, 0);
        l * l
    })
}

/// Merge `captures` (same size) per pixel: returns the merged image and, per pixel, the index
/// of the winning capture.
pub fn merge(captures: &[GreyImage], window_radius_px: usize) -> (GreyImage, Vec<usize>) {
    assert!(!captures.is_empty(), "merge needs at least one capture");
    let (w, h) = captures[0].size();
    let scores: Vec<GreyImage> = captures
        .iter()
        .map(|c| box_blur(&laplacian_energy(c), window_radius_px))
        .collect();
    let mut idx = vec![0usize; w * h];
    let mut out = GreyImage::filled(w, h, 0.0);
    for i in 0..w * h {
        let mut best = 0;
        for k in 1..captures.len() {
            if scores[k].data[i] > scores[best].data[i] {
                best = k;
            }
        }
        idx[i] = best;
        out.data[i] = captures[best].data[i];
    }
    (out, idx)
}

impl AllInFocusMethod for FocalStack {
    fn name(&self) -> String {
        format!("focal stack N={}", self.n)
    }
    fn family(&self) -> &'static str {
        "focal stack"
    }
    fn run(&self, setup: &Setup) -> Result<AifResult> {
        let mut cam = setup.camera()?;
        let (w, h) = cam.size();
        let (lo, hi) = cam.working_range_d();
        let foci = bin_centres(lo, hi, self.n.max(1));
        let mut caps = Vec::with_capacity(foci.len());
        for &f in &foci {
            caps.push(cam.capture(&GreyImage::filled(w, h, f as f32))?.image);
        }
        let (img, idx) = merge(&caps, self.window_radius_px);
        let depth = GreyImage::from_vec(w, h, idx.iter().map(|&k| foci[k] as f32).collect())?;
        Ok(AifResult {
            all_in_focus: img,
            captures: cam.captures(),
            depth_d: Some(depth),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::PupilPart;
    use crate::simulator::{Scene, SimConfig};
    use svaf_calib::calibration::Calibration;
    use svaf_model::OpticsConfig;

    fn setup(scene: Scene, noise: bool) -> Setup {
        Setup {
            scene,
            optics: OpticsConfig::prototype(),
            calib: Calibration::nominal(OpticsConfig::prototype(), 2.0),
            config: SimConfig {
                noise: if noise {
                    Some(Default::default())
                } else {
                    None
                },
                ..SimConfig::default()
            },
        }
    }

    #[test]
    fn flat_scene_at_a_stack_depth_merges_to_the_in_focus_capture() {
        // N = 4 over [0, 4] D: foci 0.5, 1.5, 2.5, 3.5; the plane sits at 2.5 D.
        let scene = Scene {
            texture: crate::scenes::texture(64, 48, 3),
            depth_d: GreyImage::filled(64, 48, 2.5),
        };
        let s = setup(scene, false);
        let fs = FocalStack {
            n: 4,
            window_radius_px: 3,
        };
        let out = fs.run(&s).unwrap();
        assert_eq!(out.captures, 4);
        let cam = s.camera().unwrap();
        let sharp = cam
            .render(&GreyImage::filled(64, 48, 2.5), PupilPart::Full)
            .unwrap();
        let picked_right = out
            .depth_d
            .unwrap()
            .data
            .iter()
            .filter(|&&d| (d - 2.5).abs() < 1e-6)
            .count();
        assert_eq!(
            picked_right,
            64 * 48,
            "every pixel from the in-focus capture"
        );
        assert!(crate::metrics::rmse(&out.all_in_focus, &sharp) < 1e-7);
    }

    #[test]
    fn merge_takes_the_sharper_capture_per_region() {
        // Left half sharp in capture 0, right half sharp in capture 1.
        let t = crate::scenes::texture(40, 20, 5);
        let blur = box_blur(&t, 3);
        let a = GreyImage::from_fn(
            40,
            20,
            |x, y| if x < 20 { t.get(x, y) } else { blur.get(x, y) },
        );
        let b = GreyImage::from_fn(
            40,
            20,
            |x, y| if x < 20 { blur.get(x, y) } else { t.get(x, y) },
        );
        let (m, idx) = merge(&[a, b], 2);
        for y in 0..20 {
            for x in [0usize, 5, 15, 25, 35, 39] {
                let want = usize::from(x >= 20);
                assert_eq!(idx[y * 40 + x], want, "pixel ({x}, {y})");
                assert_eq!(m.get(x, y), t.get(x, y));
            }
        }
    }
}
