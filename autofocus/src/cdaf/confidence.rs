//! The decision's confidence: the peakedness of each superpixel's contrast curve over the first
//! iteration's three uniform captures (foci `lo + W/4`, `lo + W/2`, `lo + 3W/4`, the widest and
//! best-resolved samples the search takes), scored on the *current* superpixels.
//!
//! For a decision inside `[lo + W/4, lo + 3W/4]` the peakedness is the relative spread
//! `(max - min) / (max + min)` of the three scores; for one beyond an end candidate (the curve
//! peaks at the first or last searched focus) only the drop from that end candidate to the
//! centre counts, and it is 0 when the centre scores higher (the samples contradict a peak
//! beyond the end). Either is times its significance against a pure-noise image at the noise
//! level estimated from the first capture, `1 - exp(-(hi - lo) / (4 s_noise))`. The texture
//! term, the region's best score over a quarter of the median best score (at most 1), is taken
//! on these captures too: light leaked from defocused neighbours gives a flat region a
//! focus-dependent contrast (a spread) of its own, but a weak one.

use super::labels::{box_blur, mean_per_label};
use crate::focus::FocusMeasure;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// The first iteration's captures (in focus order), smoothed at the first step's scale, and a
/// seeded pure-noise image at the first capture's noise level, smoothed alike.
pub(super) struct Triplet {
    /// Smoothed captures at `foci`.
    pub blurred: [GreyImage; 3],
    /// Their foci, dioptres, increasing.
    pub foci: [f64; 3],
    /// Smoothed pure noise about a mid grey.
    pub noise: GreyImage,
}

impl Triplet {
    /// From the smoothed captures, their foci, the noise level and the smoothing radius `r`.
    pub fn new(blurred: [GreyImage; 3], foci: [f64; 3], sigma: f64, r: usize) -> Self {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let (w, h) = blurred[0].size();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
        let nd = Normal::new(0.5, sigma.max(1e-6)).expect("normal");
        let img = GreyImage::from_fn(w, h, |_, _| nd.sample(&mut rng) as f32);
        Self {
            blurred,
            foci,
            noise: box_blur(&img, r),
        }
    }

    /// Peakedness (module docs) per label of `seg` for the decisions `d` (dioptres per label),
    /// and each label's best score over a quarter of the median best score, at most 1; with
    /// `normalise`, every score divided by its region's mean to the measure's exponent.
    pub fn peakedness(
        &self,
        measure: &dyn FocusMeasure,
        seg: &Segmentation,
        d: &[f64],
        normalise: bool,
    ) -> (Vec<f64>, Vec<f64>) {
        let e = measure.brightness_exponent();
        let mut s: Vec<Vec<f64>> = Vec::with_capacity(3);
        let mut centre_norm = vec![1.0f64; seg.n_labels];
        for (k, img) in self.blurred.iter().enumerate() {
            let mut v = measure.region_scores(img, seg);
            if normalise {
                for (l, m) in mean_per_label(seg, &img.data).into_iter().enumerate() {
                    let nm = m.max(1e-6).powi(e);
                    v[l] /= nm;
                    if k == 1 {
                        centre_norm[l] = nm;
                    }
                }
            }
            s.push(v);
        }
        let floor = measure.region_scores(&self.noise, seg);
        let [f1, _, f3] = self.foci;
        let best: Vec<f64> = (0..seg.n_labels)
            .map(|l| s[0][l].max(s[1][l]).max(s[2][l]))
            .collect();
        let texture = super::search::texture(&best);
        let peak = (0..seg.n_labels)
            .map(|l| {
                let (a, b, c) = (s[0][l], s[1][l], s[2][l]);
                let (hi, lo) = if d[l] < f1 - 1e-9 {
                    (a, b)
                } else if d[l] > f3 + 1e-9 {
                    (c, b)
                } else {
                    (a.max(b).max(c), a.min(b).min(c))
                };
                if hi <= lo {
                    return 0.0;
                }
                let rel = (hi - lo) / (hi + lo).max(1e-30);
                let noise = floor[l] / centre_norm[l];
                rel * (1.0 - (-(hi - lo) / (4.0 * noise).max(1e-30)).exp())
            })
            .collect();
        (peak, texture)
    }
}
