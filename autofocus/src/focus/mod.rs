//! Contrast (focus) measures, scored per region of a [`Segmentation`].
//!
//! One measure per file behind [`FocusMeasure`]; [`Measure`] names one (the CDAF parameter, a CLI
//! flag) and [`by_name`] builds one from its name.
//!
//! | name | measure | kind |
//! | --- | --- | --- |
//! | `tenengrad` | mean squared Sobel gradient | gradient |
//! | `laplacian` | variance of the 4-neighbour Laplacian | second derivative |
//! | `normalized-variance` | intensity variance / mean (Groen et al. 1985) | statistics |
//!
//! Each measure states how it scales with brightness ([`FocusMeasure::brightness_exponent`]), so
//! a caller can normalise it by the region's mean intensity (CDAF does by default).
//!
//! Pixel-level responses use replicated borders; region statistics are accumulated in f64. Every
//! measure has a direct per-region twin ([`FocusMeasure::region_score_naive`]) used by tests.
//! All are larger when sharper for ordinary textures; none is guaranteed unimodal in focus for
//! periodic textures (see the CDAF notes).

pub mod normalized_variance;
pub mod tenengrad;
pub mod variance_of_laplacian;

pub use normalized_variance::NormalizedVariance;
pub use tenengrad::Tenengrad;
pub use variance_of_laplacian::VarianceOfLaplacian;

use crate::error::{out_of_range, Result};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// A contrast measure evaluated per region.
pub trait FocusMeasure: Send + Sync {
    /// Short name (the CLI flag value).
    fn name(&self) -> &'static str;

    /// Score of every label of `seg` on `img` (same size), fast path.
    fn region_scores(&self, img: &GreyImage, seg: &Segmentation) -> Vec<f64>;

    /// Score of one label by direct evaluation of the definition (the slow twin).
    fn region_score_naive(&self, img: &GreyImage, seg: &Segmentation, label: u32) -> f64;

    /// How the score scales with brightness: scaling the image by `a` scales the score by
    /// `a^brightness_exponent()` (2 for gradient and Laplacian energies, 1 for variance over
    /// mean). Dividing by the region's mean intensity to this power makes the score invariant.
    fn brightness_exponent(&self) -> i32 {
        2
    }

    /// Score of the whole image.
    fn score(&self, img: &GreyImage) -> f64 {
        let seg = Segmentation {
            width: img.width,
            height: img.height,
            labels: vec![0; img.data.len()],
            n_labels: 1,
        };
        self.region_scores(img, &seg)[0]
    }
}

/// Names accepted by [`by_name`] (and by [`Measure`]'s parser), one per measure.
pub const NAMES: [&str; 3] = ["tenengrad", "laplacian", "normalized-variance"];

/// A focus measure by name: the selector a search's parameters hold
/// ([`crate::cdaf::CdafParams::measure`]).
///
/// Written (`Display`, serde) as its name in [`NAMES`]; read (`FromStr`, serde) from those
/// names or the aliases `variance-of-laplacian` and `normalised-variance`. Any other name is
/// [`crate::AfError::OutOfRange`] for the field `focus measure`, naming the accepted values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Measure {
    /// [`Tenengrad`] (`tenengrad`).
    Tenengrad,
    /// [`VarianceOfLaplacian`] (`laplacian`).
    Laplacian,
    /// [`NormalizedVariance`] (`normalized-variance`).
    NormalizedVariance,
}

impl Measure {
    /// Every measure, in the order of [`NAMES`].
    pub const ALL: [Measure; 3] = [
        Measure::Tenengrad,
        Measure::Laplacian,
        Measure::NormalizedVariance,
    ];

    /// The measure's name (its entry of [`NAMES`]).
    pub fn name(self) -> &'static str {
        match self {
            Measure::Tenengrad => NAMES[0],
            Measure::Laplacian => NAMES[1],
            Measure::NormalizedVariance => NAMES[2],
        }
    }

    /// The measure itself.
    pub fn build(self) -> Box<dyn FocusMeasure> {
        match self {
            Measure::Tenengrad => Box::new(Tenengrad),
            Measure::Laplacian => Box::new(VarianceOfLaplacian),
            Measure::NormalizedVariance => Box::new(NormalizedVariance),
        }
    }
}

impl std::fmt::Display for Measure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Measure {
    type Err = crate::AfError;

    fn from_str(name: &str) -> Result<Self> {
        match name {
            "tenengrad" => Ok(Measure::Tenengrad),
            "laplacian" | "variance-of-laplacian" => Ok(Measure::Laplacian),
            "normalized-variance" | "normalised-variance" => Ok(Measure::NormalizedVariance),
            _ => Err(out_of_range(
                "focus measure",
                format!("one of {}", NAMES.join(", ")),
                name,
            )),
        }
    }
}

impl serde::Serialize for Measure {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Measure {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

/// The measure called `name` (see [`NAMES`]).
///
/// Errors: [`crate::AfError::OutOfRange`] naming the accepted values.
pub fn by_name(name: &str) -> Result<Box<dyn FocusMeasure>> {
    name.parse::<Measure>().map(Measure::build)
}

/// Clamped pixel read.
#[inline]
pub(crate) fn px(img: &GreyImage, x: i64, y: i64) -> f32 {
    let x = x.clamp(0, img.width as i64 - 1) as usize;
    let y = y.clamp(0, img.height as i64 - 1) as usize;
    img.data[y * img.width + x]
}

/// Per-label sums of `(v, v^2, 1)` for a per-pixel response map.
pub(crate) fn region_moments(resp: &[f32], seg: &Segmentation) -> Vec<[f64; 3]> {
    let mut m = vec![[0.0f64; 3]; seg.n_labels];
    for (&v, &l) in resp.iter().zip(&seg.labels) {
        let s = &mut m[l as usize];
        let v = v as f64;
        s[0] += v;
        s[1] += v * v;
        s[2] += 1.0;
    }
    m
}

/// Apply a 3x3 stencil `f(img, x, y)` to every pixel, rows in parallel.
pub(crate) fn response_map(
    img: &GreyImage,
    f: impl Fn(&GreyImage, i64, i64) -> f32 + Sync,
) -> Vec<f32> {
    use rayon::prelude::*;
    let w = img.width;
    let mut out = vec![0.0f32; img.data.len()];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            for (x, v) in row.iter_mut().enumerate() {
                *v = f(img, x as i64, y as i64);
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometric_kernel::GeometricKernel;
    use crate::simulator::{Scene, SimConfig, SimulatedCamera};
    use rand::{Rng, SeedableRng};
    use svaf_calib::calibration::Calibration;
    use svaf_model::OpticsConfig;

    fn texture(w: usize, h: usize) -> GreyImage {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        GreyImage::from_fn(w, h, |_, _| 0.2 + 0.6 * rng.gen::<f32>())
    }

    #[test]
    fn scores_scale_with_brightness_to_their_stated_exponent() {
        // score(a I) = a^e score(I): dividing by the region mean to the power e makes every
        // measure invariant to a brightness change.
        let img = texture(40, 30);
        let seg = crate::superpixel::Slic {
            n_segments: 12,
            ..Default::default()
        }
        .segment_grey(&img);
        let a = 0.63f32;
        let dim = GreyImage::from_fn(40, 30, |x, y| a * img.get(x, y));
        for name in NAMES {
            let m = by_name(name).unwrap();
            let e = m.brightness_exponent();
            for (s, t) in m
                .region_scores(&img, &seg)
                .iter()
                .zip(m.region_scores(&dim, &seg))
            {
                let want = s * (a as f64).powi(e);
                assert!(
                    (t - want).abs() <= 1e-5 * want.abs(),
                    "{name}: {t} vs {want}"
                );
            }
        }
    }

    #[test]
    fn fast_region_scores_equal_the_definition() {
        let img = texture(40, 30);
        let seg = crate::superpixel::Slic {
            n_segments: 12,
            ..Default::default()
        }
        .segment_grey(&img);
        for name in NAMES {
            let m = by_name(name).unwrap();
            let fast = m.region_scores(&img, &seg);
            for l in 0..seg.n_labels as u32 {
                let slow = m.region_score_naive(&img, &seg, l);
                let rel = (fast[l as usize] - slow).abs() / slow.abs().max(1e-12);
                assert!(
                    rel < 1e-6,
                    "{name} label {l}: {} vs {slow}",
                    fast[l as usize]
                );
            }
        }
    }

    #[test]
    fn scores_fall_with_defocus() {
        let (w, h) = (96, 96);
        let scene = Scene::new(texture(w, h), GreyImage::filled(w, h, 2.0)).unwrap();
        let cam = SimulatedCamera::new(
            scene,
            GeometricKernel::new(OpticsConfig::prototype()),
            &Calibration::nominal(OpticsConfig::prototype(), 2.0),
            SimConfig {
                noise: None,
                ..Default::default()
            },
        )
        .unwrap();
        for name in NAMES {
            let m = by_name(name).unwrap();
            let s: Vec<f64> = [2.0, 2.05, 2.15, 2.3, 2.5]
                .iter()
                .map(|&f| {
                    let img = cam
                        .render(&GreyImage::filled(w, h, f), crate::kernel::PupilPart::Full)
                        .unwrap();
                    m.score(&img.crop(32, 32, 32, 32))
                })
                .collect();
            assert!(s.windows(2).all(|p| p[0] > p[1]), "{name}: {s:?}");
        }
    }

    #[test]
    fn unknown_name_is_an_error() {
        let e = by_name("sharpness").err().expect("error");
        assert!(e.to_string().contains("tenengrad"), "{e}");
    }

    #[test]
    fn measure_names_parse_serialise_and_reject_unknown_values() {
        for (m, name) in Measure::ALL.iter().zip(NAMES) {
            assert_eq!(m.name(), name);
            assert_eq!(m.to_string(), name);
            assert_eq!(name.parse::<Measure>().unwrap(), *m);
            assert_eq!(m.build().name(), name);
            let json = serde_json::to_string(m).unwrap();
            assert_eq!(json, format!("\"{name}\""));
            assert_eq!(serde_json::from_str::<Measure>(&json).unwrap(), *m);
        }
        for (alias, m) in [
            ("variance-of-laplacian", Measure::Laplacian),
            ("normalised-variance", Measure::NormalizedVariance),
        ] {
            assert_eq!(alias.parse::<Measure>().unwrap(), m);
            let json = format!("\"{alias}\"");
            assert_eq!(serde_json::from_str::<Measure>(&json).unwrap(), m);
        }
        let e = "sharpness".parse::<Measure>().unwrap_err().to_string();
        assert!(
            e.contains("focus measure") && e.contains(&NAMES.join(", ")),
            "{e}"
        );
        let e = serde_json::from_str::<Measure>("\"sharpness\"")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("focus measure") && e.contains(&NAMES.join(", ")),
            "{e}"
        );
    }
}
