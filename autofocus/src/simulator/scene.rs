//! The scene the simulator renders: linear texture and depth map, loaded or built.

use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use std::path::Path;

/// A scene: linear grey texture and depth (dioptres) of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Linear intensity in [0, 1].
    pub texture: GreyImage,
    /// Depth in dioptres (1/m), per pixel.
    pub depth_d: GreyImage,
}

impl Scene {
    /// A scene from a texture and a depth map; errors if their sizes differ or a value is not
    /// finite.
    pub fn new(texture: GreyImage, depth_d: GreyImage) -> Result<Self> {
        texture.check_same_size(&depth_d, "scene depth map vs texture")?;
        if let Some(v) = depth_d.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("depth_d", "finite dioptres", v));
        }
        if let Some(v) = texture.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("texture", "finite intensities", v));
        }
        Ok(Self { texture, depth_d })
    }

    /// Load `DIR/texture.png` (sRGB, linearised to grey) and `DIR/diopter.png` (8-bit or
    /// 16-bit, `value / max * 4` dioptres, the shared-data convention).
    pub fn load(dir: &Path) -> Result<Self> {
        let texture = crate::image::load_linear_grey(&dir.join("texture.png"))?;
        let dpath = dir.join("diopter.png");
        if !dpath.exists() {
            return Err(AfError::Io {
                path: dpath,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
            });
        }
        let dimg = image::open(&dpath).map_err(|source| AfError::Image {
            path: dpath.clone(),
            source,
        })?;
        let d16 = dimg.to_luma16();
        let depth = GreyImage::from_fn(d16.width() as usize, d16.height() as usize, |x, y| {
            d16.get_pixel(x as u32, y as u32)[0] as f32 / 65535.0 * 4.0
        });
        if texture.size() != depth.size() {
            return Err(AfError::SizeMismatch {
                what: format!("scene {}: diopter.png vs texture.png", dir.display()),
                expected: format!("{}x{}", texture.width, texture.height),
                got: format!("{}x{}", depth.width, depth.height),
            });
        }
        Self::new(texture, depth)
    }

    /// Check every depth lies in `[lo, hi]` dioptres.
    pub fn check_depth_range(&self, lo: f64, hi: f64) -> Result<()> {
        let (mn, mx) = self
            .depth_d
            .data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if (mn as f64) < lo - 1e-6 || (mx as f64) > hi + 1e-6 {
            return Err(out_of_range(
                "scene depth_d",
                format!("depths within the working range [{lo}, {hi}] D"),
                format!("[{mn}, {mx}] D"),
            ));
        }
        Ok(())
    }
}
