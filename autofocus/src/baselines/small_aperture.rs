//! Small aperture: the stop closed down to f/N, one capture at the middle of the working range.
//!
//! # Parameterisation
//! The rest aperture is f/6.8 (`N = f0 / (2 R2)`, R2 = 6.25 mm, f0 = 85 mm). Closing the stop to
//! `R2' = f0 / (2 N)` scales the geometric blur by `R2' / R2` (31.6 px/D becomes 9.8 px/D at
//! f/22) and the light by `(R2' / R2)^2` (1/10.5 at f/22): at the same exposure the full-scale
//! signal is `full_well_e (R2'/R2)^2` electrons, amplified back to the same brightness, so the
//! shot noise grows by `R2 / R2'` and the read noise by `(R2 / R2')^2` relative to the signal.
//! Default: **f/22**, the common "stop down for depth of field" setting. CP1's image (R1) is
//! unchanged (the stop is what closes).
//!
//! Diffraction is no longer negligible at f/22 (Airy radius `1.22 lambda N` = 14 um = 3.8 px):
//! the geometric kernel is convolved with a Gaussian of `sigma = 0.42 lambda N` (the standard fit
//! of the Airy core; 1.3 px at f/22), see [`Diffracted`]. At the rest aperture the same term is
//! 0.4 px, which the other methods' geometric kernel leaves out.

use super::{AifResult, AllInFocusMethod, Setup};
use crate::camera::Camera;
use crate::error::Result;
use crate::geometric_kernel::GeometricKernel;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use crate::simulator::{NoiseModel, SimConfig, SimulatedCamera};

/// The small-aperture baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallAperture {
    /// f-number of the closed stop.
    pub f_number: f64,
}

impl Default for SmallAperture {
    fn default() -> Self {
        Self { f_number: 22.0 }
    }
}

/// A kernel convolved with a Gaussian diffraction core of `sigma_px`.
#[derive(Debug, Clone, Copy)]
pub struct Diffracted<K> {
    /// The geometric kernel.
    pub inner: K,
    /// Gaussian sigma, sensor pixels.
    pub sigma_px: f64,
}

impl<K: BlurKernel> BlurKernel for Diffracted<K> {
    fn kernel(&self, defocus_d: f64, ramp_cycles_per_px: f64, part: PupilPart) -> Kernel {
        let k = self.inner.kernel(defocus_d, ramp_cycles_per_px, part);
        if self.sigma_px <= 0.0 {
            return k;
        }
        let r = (3.0 * self.sigma_px).ceil() as i64;
        let taps: Vec<f64> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * self.sigma_px * self.sigma_px)).exp())
            .collect();
        let ts: f64 = taps.iter().sum();
        let taps: Vec<f64> = taps.iter().map(|t| t / ts).collect();
        let n = 2 * r as usize + 1;
        let (w, h) = (k.width + n - 1, k.height + n - 1);
        let mut data = vec![0.0f64; w * h];
        for j in 0..k.height {
            for i in 0..k.width {
                let v = k.data[j * k.width + i] as f64;
                if v == 0.0 {
                    continue;
                }
                for (b, tb) in taps.iter().enumerate() {
                    for (a, ta) in taps.iter().enumerate() {
                        data[(j + b) * w + i + a] += v * ta * tb;
                    }
                }
            }
        }
        Kernel {
            width: w,
            height: h,
            min_dx: k.min_dx - r,
            min_dy: k.min_dy - r,
            data: data.iter().map(|&v| v as f32).collect(),
        }
    }
    fn blur_radius_px(&self, defocus_d: f64) -> f64 {
        self.inner.blur_radius_px(defocus_d) + 3.0 * self.sigma_px
    }
    fn throughput(&self, ramp_cycles_per_px: f64) -> f64 {
        self.inner.throughput(ramp_cycles_per_px)
    }
}

impl SmallAperture {
    /// Ratio `R2' / R2` of the closed stop to the rest stop.
    pub fn radius_ratio(&self, setup: &Setup) -> f64 {
        let r2 = setup.optics.relay_focal_m / (2.0 * self.f_number);
        r2 / setup.optics.stop_radius_m
    }

    /// The stopped-down camera: smaller stop, diffraction core, fewer photons.
    pub fn camera(&self, setup: &Setup) -> Result<SimulatedCamera<Diffracted<GeometricKernel>>> {
        let mut optics = setup.optics;
        let ratio = self.radius_ratio(setup);
        optics.stop_radius_m *= ratio;
        let sigma_px = 0.42 * optics.wavelength_m * self.f_number / optics.camera_pitch_m;
        let noise = setup.config.noise.map(|n| NoiseModel {
            full_well_e: n.full_well_e * ratio * ratio,
            ..n
        });
        SimulatedCamera::new(
            setup.scene.clone(),
            Diffracted {
                inner: GeometricKernel::new(optics),
                sigma_px,
            },
            &setup.calib,
            SimConfig {
                noise,
                ..setup.config
            },
        )
    }
}

impl AllInFocusMethod for SmallAperture {
    fn name(&self) -> String {
        format!("small aperture f/{:.0}", self.f_number)
    }
    fn family(&self) -> &'static str {
        "small aperture"
    }
    fn run(&self, setup: &Setup) -> Result<AifResult> {
        let mut cam = self.camera(setup)?;
        let (w, h) = cam.size();
        let (lo, hi) = cam.working_range_d();
        let img = cam
            .capture(&GreyImage::filled(w, h, (0.5 * (lo + hi)) as f32))?
            .image;
        Ok(AifResult {
            all_in_focus: img,
            captures: 1,
            depth_d: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulator::Scene;
    use svaf_calib::calibration::Calibration;
    use svaf_model::OpticsConfig;

    fn setup() -> Setup {
        Setup {
            scene: Scene {
                texture: crate::scenes::texture(48, 40, 2),
                depth_d: GreyImage::filled(48, 40, 1.0),
            },
            optics: OpticsConfig::prototype(),
            calib: Calibration::nominal(OpticsConfig::prototype(), 2.0),
            config: SimConfig::default(),
        }
    }

    #[test]
    fn smaller_stop_shrinks_blur_and_light_by_the_radius_ratio() {
        let s = setup();
        let sa = SmallAperture { f_number: 27.2 };
        let ratio = sa.radius_ratio(&s);
        // Rest is f/6.8: f/27.2 is a quarter of the radius.
        assert!((ratio - 0.25).abs() < 1e-3, "{ratio}");
        let cam = sa.camera(&s).unwrap();
        let rest = GeometricKernel::new(s.optics);
        let r_small = cam.kernel.inner.blur_radius_px(1.0);
        assert!((r_small / rest.blur_radius_px(1.0) - ratio).abs() < 1e-9);
        let fw = cam.config.noise.unwrap().full_well_e;
        assert!((fw / 10_000.0 - ratio * ratio).abs() < 1e-9);
    }

    #[test]
    fn diffraction_core_keeps_energy_and_widens_the_kernel() {
        let g = GeometricKernel::new(OpticsConfig::prototype());
        let d = Diffracted {
            inner: g,
            sigma_px: 1.5,
        };
        let k0 = g.kernel(0.0, 0.0, PupilPart::Full);
        let k = d.kernel(0.0, 0.0, PupilPart::Full);
        assert!((k.sum() - k0.sum()).abs() < 1e-5);
        let var = |k: &Kernel| {
            let (cx, cy) = k.centroid();
            let mut s = 0.0;
            for j in 0..k.height {
                for i in 0..k.width {
                    let dx = (i as i64 + k.min_dx) as f64 - cx;
                    let dy = (j as i64 + k.min_dy) as f64 - cy;
                    s += k.data[j * k.width + i] as f64 * (dx * dx + dy * dy);
                }
            }
            s / k.sum()
        };
        // Variances add: 2 sigma^2 from the Gaussian (both axes), within the tap truncation.
        let add = var(&k) - var(&k0);
        assert!((add - 2.0 * 1.5 * 1.5).abs() < 0.1, "{add}");
    }

    #[test]
    fn stopped_down_capture_is_sharper_than_the_rest_aperture_one() {
        let mut s = setup();
        s.config.noise = None;
        // Sharpness alone: the wide capture is dimmed by the throughput where the oracle is not.
        s.config.apply_throughput = false;
        let sa = SmallAperture::default().run(&s).unwrap();
        let mut cam = s.camera().unwrap();
        let wide = cam.capture(&GreyImage::filled(48, 40, 2.0)).unwrap().image;
        let oracle = s.oracle().unwrap();
        let e_small = crate::metrics::rmse(&sa.all_in_focus, &oracle);
        let e_wide = crate::metrics::rmse(&wide, &oracle);
        assert!(e_small < 0.9 * e_wide, "{e_small} vs {e_wide}");
    }
}
