//! The image-optimal focus `F*`: per pixel, the focus that serves the image best, to report
//! beside the depth RMSE against the truth.
//!
//! The simulator gathers at the destination pixel: a pixel's value depends on the focus at that
//! pixel alone. So noiseless uniform renders at foci `F_k` (`step_d` apart over the working
//! range) give every pixel's value under any focus map on that grid, and `F*(p)` is the `F_k`
//! that minimises the mean squared error against a reference over the `(2r + 1)^2` window
//! around `p` (clipped at the image border). The reference is each pixel imaged in focus
//! without its neighbours' light: the texture as a flat scene at the pixel's depth, rendered
//! focused there (the same PSF and throughput as the oracle, so away from depth edges `F*` is
//! the truth). Within blur reach of a depth edge a defocused neighbour's light spreads over `p`,
//! and `F*` may leave the truth (`docs/notes/pdaf-image-optimal-focus.md`).
//!
//! The scene's depth is first rounded to the simulator's layers (`SimConfig::depth_step_d`),
//! which it renders at their mean depth anyway, so that a flat scene at a pixel's depth renders
//! that pixel's layer exactly. The camera is the prototype's noiseless dual-pixel camera
//! ([`DualPixelCamera::prototype`]).

use crate::dual_pixel::DualPixelCamera;
use crate::error::Result;
use crate::image::GreyImage;
use crate::kernel::PupilPart;
use crate::simulator::{Scene, SimConfig};
use crate::Camera;

/// What [`image_optimal_focus`] finds.
#[derive(Debug, Clone)]
pub struct ImageOptimalFocus {
    /// The scene's depth on the simulator's layers (dioptres): the truth `F*` is compared with.
    pub truth_d: GreyImage,
    /// `F*` per pixel (dioptres), one of `foci_d`.
    pub focus_d: GreyImage,
    /// The halo-free reference image (each pixel in focus without its neighbours' light).
    pub reference: GreyImage,
    /// The noiseless render under `focus_d`.
    pub render: GreyImage,
    /// The foci of the uniform stack (dioptres), ascending.
    pub foci_d: Vec<f64>,
    /// Largest absolute difference between the stack's composite at `F*` and `render`: zero up
    /// to rounding while the simulator gathers at the destination.
    pub gather_error: f32,
}

/// Mean of `v` over the `(2r + 1)^2` window around each pixel, clipped to the image.
pub(crate) fn box_mean(v: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    let mut rows = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = v[y * w + a..=y * w + b].iter().sum::<f64>() / (b - a + 1) as f64;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).map(|yy| rows[yy * w + x]).sum::<f64>() / (b - a + 1) as f64;
        }
    }
    out
}

/// `scene` with its depth rounded to the simulator's default layers (`depth_step_d`).
pub fn depth_on_layers(scene: &Scene) -> Scene {
    let ds = SimConfig::default().depth_step_d;
    let mut s = scene.clone();
    s.depth_d
        .data
        .iter_mut()
        .for_each(|d| *d = ((*d as f64 / ds).round() * ds) as f32);
    s
}

/// The image-optimal focus of `scene` (see the module notes): window half-width `window_r` px,
/// stack spacing `step_d` dioptres (0.05 in the decision record).
///
/// Errors: as [`DualPixelCamera::prototype`] and its render (a depth outside the working range).
pub fn image_optimal_focus(
    scene: &Scene,
    window_r: usize,
    step_d: f64,
) -> Result<ImageOptimalFocus> {
    let scene = depth_on_layers(scene);
    let truth = scene.depth_d.clone();
    let tex = scene.texture.clone();
    let (w, h) = truth.size();
    let quiet = DualPixelCamera::prototype(scene, None, 0)?;
    let (lo, hi) = quiet.working_range_d();
    let steps = ((hi - lo) / step_d).round() as usize;
    let foci: Vec<f64> = (0..=steps).map(|k| lo + k as f64 * step_d).collect();
    // The reference: for the focus nearest each pixel's depth, the texture as a flat scene at
    // that depth rendered focused there.
    let nearest = |d: f32| (((d as f64 - lo) / step_d).round().max(0.0) as usize).min(steps);
    let mut reference = GreyImage::filled(w, h, 0.0);
    let mut need = vec![false; foci.len()];
    truth.data.iter().for_each(|&d| need[nearest(d)] = true);
    for (k, &f) in foci.iter().enumerate().filter(|(k, _)| need[*k]) {
        let flat = Scene::new(tex.clone(), GreyImage::filled(w, h, f as f32))?;
        let img = DualPixelCamera::prototype(flat, None, 0)?
            .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)?;
        for (i, &d) in truth.data.iter().enumerate() {
            if nearest(d) == k {
                reference.data[i] = img.data[i];
            }
        }
    }
    // Per pixel: the least windowed error, its focus index, and the stack's value there.
    let mut best = vec![(f64::INFINITY, 0usize); w * h];
    let mut composite = GreyImage::filled(w, h, 0.0);
    for (k, &f) in foci.iter().enumerate() {
        let img = quiet.render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)?;
        let sq: Vec<f64> = img
            .data
            .iter()
            .zip(&reference.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .collect();
        for (i, e) in box_mean(&sq, w, h, window_r).into_iter().enumerate() {
            if e < best[i].0 {
                best[i] = (e, k);
                composite.data[i] = img.data[i];
            }
        }
    }
    let focus_d = GreyImage {
        width: w,
        height: h,
        data: best.iter().map(|b| foci[b.1] as f32).collect(),
    };
    let render = quiet.render(&focus_d, PupilPart::Full)?;
    let gather_error = composite
        .data
        .iter()
        .zip(&render.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    Ok(ImageOptimalFocus {
        truth_d: truth,
        focus_d,
        reference,
        render,
        foci_d: foci,
        gather_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::away_from_depth_edges;
    use crate::scenes;

    #[test]
    fn box_mean_is_the_clipped_window_mean() {
        let v: Vec<f64> = (0..12).map(|i| i as f64).collect();
        let m = box_mean(&v, 4, 3, 1);
        // Corner (0, 0): pixels 0, 1, 4, 5.
        assert!((m[0] - 2.5).abs() < 1e-12);
        // Centre (1, 1): pixels 0-2, 4-6, 8-10.
        assert!((m[5] - 5.0).abs() < 1e-12);
    }

    #[test]
    fn a_plane_wants_its_own_depth_and_a_step_edge_its_truth_away_from_the_edge() {
        let plane = scenes::tilted_plane(48, 32, 2.0, 2.0, 3);
        let o = image_optimal_focus(&plane, 2, 0.1).unwrap();
        assert!(o.gather_error < 1e-3, "gather error {}", o.gather_error);
        let err = o
            .focus_d
            .data
            .iter()
            .zip(&o.truth_d.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-4, "plane: F* differs from the truth by {err} D");

        let step = scenes::step_edge(96, 32, 1.0, 1.5, 5);
        let o = image_optimal_focus(&step, 2, 0.1).unwrap();
        assert_eq!(
            o.foci_d.len(),
            o.foci_d.iter().filter(|f| f.is_finite()).count()
        );
        // Beyond the blur reach of the edge (0.5 D, about 16 px) the image wants the truth.
        let away = away_from_depth_edges(&o.truth_d, 0.3, 24);
        assert!(away.iter().any(|&a| a));
        for (i, &a) in away.iter().enumerate() {
            if a {
                let e = (o.focus_d.data[i] - o.truth_d.data[i]).abs();
                assert!(
                    e < 1e-4,
                    "pixel {i}: F* {} truth {}",
                    o.focus_d.data[i],
                    o.truth_d.data[i]
                );
            }
        }
    }
}
