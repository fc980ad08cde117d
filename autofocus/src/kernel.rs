//! Blur kernels: the per-pixel PSF the simulator spreads each scene pixel with.
//!
//! A [`BlurKernel`] maps a signed defocus (dioptres, `depth - focus`, object space) and the local
//! SLM ramp (cycles per SLM pixel, which sets the aperture shape and the lateral tilt) to a
//! sampled, energy-normalised [`Kernel`] on the sensor grid. The geometric model lives in
//! [`crate::geometric_kernel`]; the optical model's pupil-level PSFs plug in through the same
//! trait.
//!
//! Convention: a source pixel at `(x, y)` sends the fraction `kernel.at(dx, dy)` of its light to
//! sensor pixel `(x + dx, y + dy)`, `(x, y) = (col, row)`. Offsets may be asymmetric (the tilt
//! moves the kernel sideways), so a kernel carries its own origin.

/// Which part of the pupil a view sees (`docs/physics.md#dual-pixel-views`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PupilPart {
    /// The whole aperture (a normal capture).
    Full,
    /// Half pupil x < 0 (the left photodiode).
    Left,
    /// Half pupil x > 0 (the right photodiode).
    Right,
}

/// A sampled PSF on the sensor grid, `(x, y) = (col, row)` offsets from the source pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Kernel {
    /// Columns of `data`.
    pub width: usize,
    /// Rows of `data`.
    pub height: usize,
    /// Offset (dx, dy) of `data[0]`: `data[j * width + i]` is the weight at
    /// `(dx, dy) = (i + min_dx, j + min_dy)`.
    pub min_dx: i64,
    /// See `min_dx`.
    pub min_dy: i64,
    /// Weights, row by row; they sum to the kernel's throughput relative to [`Kernel::sum`].
    pub data: Vec<f32>,
}

impl Kernel {
    /// The identity kernel (a delta at offset (0, 0)).
    pub fn delta() -> Self {
        Self {
            width: 1,
            height: 1,
            min_dx: 0,
            min_dy: 0,
            data: vec![1.0],
        }
    }

    /// Weight at offset `(dx, dy)`; zero outside the support.
    pub fn at(&self, dx: i64, dy: i64) -> f32 {
        let i = dx - self.min_dx;
        let j = dy - self.min_dy;
        if i < 0 || j < 0 || i >= self.width as i64 || j >= self.height as i64 {
            0.0
        } else {
            self.data[j as usize * self.width + i as usize]
        }
    }

    /// Largest |offset| in either axis: the padding a convolution needs.
    pub fn reach(&self) -> usize {
        let max_dx = self.min_dx + self.width as i64 - 1;
        let max_dy = self.min_dy + self.height as i64 - 1;
        [
            self.min_dx.abs(),
            self.min_dy.abs(),
            max_dx.abs(),
            max_dy.abs(),
        ]
        .into_iter()
        .max()
        .unwrap_or(0) as usize
    }

    /// Sum of the weights.
    pub fn sum(&self) -> f64 {
        self.data.iter().map(|&v| v as f64).sum()
    }

    /// Centroid `(dx, dy)` in pixels.
    pub fn centroid(&self) -> (f64, f64) {
        let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
        for j in 0..self.height {
            for i in 0..self.width {
                let w = self.data[j * self.width + i] as f64;
                sx += w * (i as i64 + self.min_dx) as f64;
                sy += w * (j as i64 + self.min_dy) as f64;
                s += w;
            }
        }
        (sx / s, sy / s)
    }

    /// Drop all-zero border rows and columns (keeps at least one pixel).
    pub fn trimmed(self) -> Self {
        let (w, h) = (self.width, self.height);
        let nz = |i: usize, j: usize| self.data[j * w + i] != 0.0;
        let rows: Vec<usize> = (0..h).filter(|&j| (0..w).any(|i| nz(i, j))).collect();
        let cols: Vec<usize> = (0..w).filter(|&i| (0..h).any(|j| nz(i, j))).collect();
        if rows.is_empty() || cols.is_empty() {
            return self;
        }
        let (j0, j1) = (rows[0], *rows.last().unwrap());
        let (i0, i1) = (cols[0], *cols.last().unwrap());
        let nw = i1 - i0 + 1;
        let nh = j1 - j0 + 1;
        let mut data = Vec::with_capacity(nw * nh);
        for j in j0..=j1 {
            data.extend_from_slice(&self.data[j * w + i0..j * w + i1 + 1]);
        }
        Kernel {
            width: nw,
            height: nh,
            min_dx: self.min_dx + i0 as i64,
            min_dy: self.min_dy + j0 as i64,
            data,
        }
    }
}

/// A PSF model for the simulator: the sensor-grid kernel for a defocus and a ramp.
///
/// Implementations must be deterministic and cheap to call repeatedly (the simulator caches
/// kernels by their quantised arguments).
pub trait BlurKernel: Send + Sync {
    /// The kernel for signed defocus `defocus_d` (dioptres, `depth - focus`) under a local ramp of
    /// `ramp_cycles_per_px` cycles per SLM pixel, seen through `part` of the pupil.
    fn kernel(&self, defocus_d: f64, ramp_cycles_per_px: f64, part: PupilPart) -> Kernel;

    /// Blur radius in sensor pixels for `defocus_d` (for choosing convolution strategies).
    fn blur_radius_px(&self, defocus_d: f64) -> f64;

    /// Light transmitted at this ramp relative to the rest state (kernels themselves are
    /// energy-normalised). Default: 1.
    fn throughput(&self, _ramp_cycles_per_px: f64) -> f64 {
        1.0
    }
}
