//! The SLIC parameters and loop: grid initialisation, the fused assignment and update rounds,
//! connectivity; the brute-force assignment and the f64 centre update (the slow twins).

use super::band::{band_dispatch, BandState, BAND};
use super::connectivity::enforce_connectivity;
use super::lab::LabImage;
use super::padded::Padded;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use rayon::prelude::*;

/// SLIC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slic {
    /// Approximate number of superpixels K.
    pub n_segments: usize,
    /// Compactness m (CIELAB units per grid step).
    pub compactness: f32,
    /// Assignment/update rounds.
    pub max_iter: usize,
    /// Merge small disconnected pieces.
    pub enforce_connectivity: bool,
    /// Pieces below `min_size_factor * N / K` pixels are merged.
    pub min_size_factor: f32,
}

impl Default for Slic {
    fn default() -> Self {
        Self {
            n_segments: 400,
            compactness: 10.0,
            max_iter: 10,
            enforce_connectivity: true,
            min_size_factor: 0.5,
        }
    }
}

/// A cluster centre: colour and position (x = col, y = row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Centre {
    /// L*.
    pub l: f32,
    /// a*.
    pub a: f32,
    /// b*.
    pub b: f32,
    /// Column.
    pub x: f32,
    /// Row.
    pub y: f32,
}

#[inline(always)]
pub(super) fn dist(dl: f32, da: f32, db: f32, wdx2: f32, wdy2: f32) -> f32 {
    dl * dl + da * da + db * db + wdx2 + wdy2
}

/// Integer window `[lo, hi)` of positions within `s` of `c`, clipped to `[0, n)`.
#[inline]
fn window(c: f32, s: f32, n: usize) -> (usize, usize) {
    let lo = (c - s).ceil().max(0.0) as usize;
    let hi = ((c + s).floor() + 1.0).clamp(0.0, n as f32) as usize;
    (lo.min(n), hi)
}

impl Slic {
    /// Grid step S in pixels for a `w x h` image.
    pub fn step(&self, w: usize, h: usize) -> f32 {
        let k = self.n_segments.clamp(1, (w * h).max(1));
        ((w * h) as f32 / k as f32).sqrt()
    }

    /// Initial centres on the regular grid.
    pub fn initial_centres(&self, lab: &LabImage) -> Vec<Centre> {
        let w = lab.width;
        self.grid_centres(w, lab.height, |x, y| {
            let p = y * w + x;
            (lab.l[p], lab.a[p], lab.b[p])
        })
    }

    /// Initial centres on the regular grid of a `w x h` image, colours from `px(x, y)`.
    fn grid_centres(
        &self,
        w: usize,
        h: usize,
        px: impl Fn(usize, usize) -> (f32, f32, f32),
    ) -> Vec<Centre> {
        let s = self.step(w, h);
        let nx = ((w as f32 / s).round() as usize).max(1);
        let ny = ((h as f32 / s).round() as usize).max(1);
        let mut c = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let x = (i as f32 + 0.5) * w as f32 / nx as f32;
                let y = (j as f32 + 0.5) * h as f32 / ny as f32;
                let (l, a, b) = px((x as usize).min(w - 1), (y as usize).min(h - 1));
                c.push(Centre { l, a, b, x, y });
            }
        }
        c
    }

    /// Segment an 8-bit sRGB image.
    pub fn segment_rgb8(&self, rgb: &image::RgbImage) -> Segmentation {
        // Lab straight into the padded planes (no unpadded copy).
        self.segment_padded(&Padded::from_rgb8(rgb))
    }

    /// Segment a linear grey image (L* only).
    pub fn segment_grey(&self, img: &GreyImage) -> Segmentation {
        self.segment_lab(&LabImage::from_linear_grey(img))
    }

    /// Segment a CIELAB image.
    pub fn segment_lab(&self, lab: &LabImage) -> Segmentation {
        self.segment_padded(&Padded::new(lab))
    }

    fn segment_padded(&self, p: &Padded) -> Segmentation {
        let (w, h) = (p.width, p.height);
        if w == 0 || h == 0 {
            return Segmentation {
                width: w,
                height: h,
                labels: Vec::new(),
                n_labels: 0,
            };
        }
        let mut centres = self.grid_centres(w, h, |x, y| p.px(x, y));
        let mut labels = vec![0u32; w * h];
        let iters = self.max_iter.max(1);
        for it in 0..iters {
            // The last round's update is not needed (only its labels are).
            centres = self.assign_fused(p, &centres, &mut labels, it + 1 < iters);
        }
        if self.enforce_connectivity {
            let min_size = (self.min_size_factor * (w * h) as f32 / centres.len() as f32) as usize;
            enforce_connectivity(&labels, w, h, min_size.max(1))
        } else {
            Segmentation::compact(labels, w, h)
        }
    }

    /// Spatial weight `(m / S)^2`.
    pub(super) fn spatial_weight(&self, w: usize, h: usize) -> f32 {
        let s = self.step(w, h);
        (self.compactness / s).powi(2)
    }

    /// Per centre: its integer window `[x0, x1, y0, y1]` (columns `x0..x1`, rows `y0..y1`,
    /// within `S` of the centre, clipped to the `w x h` image).
    pub(super) fn windows(&self, centres: &[Centre], w: usize, h: usize) -> Vec<[u32; 4]> {
        let s = self.step(w, h);
        centres
            .iter()
            .map(|c| {
                let (x0, x1) = window(c.x, s, w);
                let (y0, y1) = window(c.y, s, h);
                [x0 as u32, x1 as u32, y0 as u32, y1 as u32]
            })
            .collect()
    }

    /// One assignment step (fast, banded, parallel). Pixels that no window reaches (possible
    /// only when centres drift far) take the nearest centre over all, by the same distance.
    pub fn assign(&self, lab: &LabImage, centres: &[Centre]) -> Vec<u32> {
        let p = Padded::new(lab);
        let mut labels = vec![0u32; lab.width * lab.height];
        self.assign_fused(&p, centres, &mut labels, false);
        labels
    }

    /// One assignment step and the centre update of its result in one pass (the update sums each
    /// band while it is in cache): labels into `labels`, the new centres returned (centres
    /// without pixels keep their old value, as in [`update_centres`]). With `sums == false` the
    /// update is skipped and the old centres are returned.
    pub(super) fn assign_fused(
        &self,
        p: &Padded,
        centres: &[Centre],
        labels: &mut [u32],
        sums: bool,
    ) -> Vec<Centre> {
        self.assign_fused_with(p, centres, labels, sums, false)
    }

    /// [`Slic::assign_fused`]; `generic` turns the AVX-512 tile kernels off (for the tests that
    /// compare them with the portable ones).
    pub(super) fn assign_fused_with(
        &self,
        p: &Padded,
        centres: &[Centre],
        labels: &mut [u32],
        sums: bool,
        generic: bool,
    ) -> Vec<Centre> {
        let (w, h) = (p.width, p.height);
        let wsp = self.spatial_weight(w, h);
        let nk = if sums { centres.len() } else { 0 };
        // Per centre: its integer windows, computed once.
        let wins = self.windows(centres, w, h);
        let acc = labels
            .par_chunks_mut(BAND * w)
            .enumerate()
            .fold(
                || BandState::new(nk),
                |mut st, (bi, out)| {
                    band_dispatch(p, centres, &wins, wsp, bi * BAND, out, &mut st, generic);
                    st
                },
            )
            .map(|st| st.acc)
            .reduce(
                || vec![[0.0f64; 6]; nk],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(&b) {
                        for t in 0..6 {
                            x[t] += y[t];
                        }
                    }
                    a
                },
            );
        if !sums {
            return centres.to_vec();
        }
        acc.iter()
            .zip(centres)
            .map(|(s, o)| {
                if s[5] == 0.0 {
                    *o
                } else {
                    let n = s[5];
                    Centre {
                        l: (s[0] / n) as f32,
                        a: (s[1] / n) as f32,
                        b: (s[2] / n) as f32,
                        x: (s[3] / n) as f32,
                        y: (s[4] / n) as f32,
                    }
                }
            })
            .collect()
    }

    /// Brute-force twin of [`Slic::assign`]: per pixel, the best centre among all whose window
    /// contains it (ties to the lower index), else the nearest of all.
    pub fn assign_brute_force(&self, lab: &LabImage, centres: &[Centre]) -> Vec<u32> {
        let (w, h) = (lab.width, lab.height);
        let s = self.step(w, h);
        let wsp = self.spatial_weight(w, h);
        let mut labels = vec![0u32; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut best = (f32::INFINITY, u32::MAX);
                for (k, c) in centres.iter().enumerate() {
                    let (x0, x1) = window(c.x, s, w);
                    let (y0, y1) = window(c.y, s, h);
                    if x < x0 || x >= x1 || y < y0 || y >= y1 {
                        continue;
                    }
                    let dx = x as f32 - c.x;
                    let dy = y as f32 - c.y;
                    let v = dist(
                        lab.l[i] - c.l,
                        lab.a[i] - c.a,
                        lab.b[i] - c.b,
                        wsp * (dx * dx),
                        wsp * (dy * dy),
                    );
                    if v < best.0 {
                        best = (v, k as u32);
                    }
                }
                labels[i] = if best.1 == u32::MAX {
                    nearest_any(lab, centres, x, y, wsp)
                } else {
                    best.1
                };
            }
        }
        labels
    }
}

fn nearest_any(lab: &LabImage, centres: &[Centre], x: usize, y: usize, wsp: f32) -> u32 {
    let i = y * lab.width + x;
    let mut best = (f32::INFINITY, 0u32);
    for (k, c) in centres.iter().enumerate() {
        let dx = x as f32 - c.x;
        let dy = y as f32 - c.y;
        let v = dist(
            lab.l[i] - c.l,
            lab.a[i] - c.a,
            lab.b[i] - c.b,
            wsp * dx * dx,
            wsp * dy * dy,
        );
        if v < best.0 {
            best = (v, k as u32);
        }
    }
    best.1
}

/// Mean colour and position of each label; labels without pixels keep their centre.
pub fn update_centres(lab: &LabImage, labels: &[u32], old: &[Centre]) -> Vec<Centre> {
    let w = lab.width;
    let k = old.len();
    let rows_per = 32usize;
    let sums = labels
        .par_chunks(rows_per * w)
        .enumerate()
        .fold(
            || vec![[0.0f64; 6]; k],
            |mut acc, (ci, chunk)| {
                for (r, lrow) in chunk.chunks(w).enumerate() {
                    let y = (ci * rows_per + r) as f64;
                    let base = (ci * rows_per + r) * w;
                    let (ll, aa, bb) = (
                        &lab.l[base..base + w],
                        &lab.a[base..base + w],
                        &lab.b[base..base + w],
                    );
                    for (x, &l) in lrow.iter().enumerate() {
                        let s = &mut acc[l as usize];
                        s[0] += ll[x] as f64;
                        s[1] += aa[x] as f64;
                        s[2] += bb[x] as f64;
                        s[3] += x as f64;
                        s[4] += y;
                        s[5] += 1.0;
                    }
                }
                acc
            },
        )
        .reduce(
            || vec![[0.0f64; 6]; k],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    for t in 0..6 {
                        x[t] += y[t];
                    }
                }
                a
            },
        );
    sums.iter()
        .zip(old)
        .map(|(s, o)| {
            if s[5] == 0.0 {
                *o
            } else {
                let n = s[5];
                Centre {
                    l: (s[0] / n) as f32,
                    a: (s[1] / n) as f32,
                    b: (s[2] / n) as f32,
                    x: (s[3] / n) as f32,
                    y: (s[4] / n) as f32,
                }
            }
        })
        .collect()
}
