//! Rendering: per layer, far to near, each group blurred (direct scatter, FFT, or at reduced
//! resolution), kept at its window's pixels of its bin, and composited over what lies behind.

use super::camera::SimulatedCamera;
use super::coarse::block_kernel;
use super::groups::{Dest, Group};
use crate::conv::{convolve_direct, Patch};
use crate::error::Result;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use rayon::prelude::*;

impl<K: BlurKernel> SimulatedCamera<K> {
    /// Render the (padded) working scene with a focus map of its size.
    pub(super) fn render_work(
        &self,
        focus_map_d: &GreyImage,
        part: PupilPart,
    ) -> Result<GreyImage> {
        let (w, h) = self.work.texture.size();
        let (groups, kernels, bins) = self.gather_groups(focus_map_d, part);
        let mut out = vec![0.0f32; w * h];
        // Layer accumulators (kept zeroed between layers) and the accumulated coverage, for
        // normalising away the light missing behind occluders; reused across captures.
        let (mut cl, mut al, mut cov) = self
            .scratch
            .lock()
            .expect("scratch poisoned")
            .take()
            .filter(|(c, _, _)| c.len() == w * h)
            .unwrap_or_else(|| {
                (
                    vec![0.0f32; w * h],
                    vec![0.0f32; w * h],
                    vec![0.0f32; w * h],
                )
            });
        cov.iter_mut().for_each(|v| *v = 0.0);
        let mut start = 0;
        while start < groups.len() {
            let layer = groups[start].layer;
            let mut end = start;
            while end < groups.len() && groups[end].layer == layer {
                end += 1;
            }
            let results: Vec<Blurred> = groups[start..end]
                .par_iter()
                .zip(&kernels[start..end])
                .map(|(g, k)| self.blur_group(g, k))
                .collect();
            let mut patches: Vec<(Patch, Dest)> = Vec::new();
            let mut scatters: Vec<(&Group, Kernel)> = Vec::new();
            for (g, r) in groups[start..end].iter().zip(results) {
                match r {
                    Blurred::Patch(p) => patches.push((p, g.dest)),
                    Blurred::Scatter(k) => {
                        // Its footprint, as an (empty) patch, for the layer's bounding box.
                        patches.push((
                            Patch {
                                x0: g.x0 as i64 + k.min_dx,
                                y0: g.y0 as i64 + k.min_dy,
                                width: g.x1 - g.x0 + k.width,
                                height: g.y1 - g.y0 + k.height,
                                a: Vec::new(),
                                b: Vec::new(),
                            },
                            g.dest,
                        ));
                        scatters.push((g, k));
                    }
                }
            }
            self.scatter_direct(&scatters, &bins, &mut cl, &mut al);
            // Accumulate the layer (rows in parallel) at each patch's destination pixels only,
            // then composite it over what lies behind.
            let (mut bx0, mut by0, mut bx1, mut by1) = (w as i64, h as i64, 0i64, 0i64);
            for (p, d) in &patches {
                let x0 = p.x0.max(0).max(d.x0 as i64);
                let y0 = p.y0.max(0).max(d.y0 as i64);
                let x1 = (p.x0 + p.width as i64).min(w as i64).min(d.x1 as i64 + 1);
                let y1 = (p.y0 + p.height as i64).min(h as i64).min(d.y1 as i64 + 1);
                if x0 < x1 && y0 < y1 {
                    bx0 = bx0.min(x0);
                    by0 = by0.min(y0);
                    bx1 = bx1.max(x1);
                    by1 = by1.max(y1);
                }
            }
            cl.par_chunks_mut(w)
                .zip(al.par_chunks_mut(w))
                .zip(bins.par_chunks(w))
                .enumerate()
                .for_each(|(y, ((crow, arow), brow))| {
                    let yi = y as i64;
                    for (p, d) in &patches {
                        if p.a.is_empty()
                            || yi < p.y0
                            || yi >= p.y0 + p.height as i64
                            || y < d.y0
                            || y > d.y1
                        {
                            continue;
                        }
                        let x0 = p.x0.max(0).max(d.x0 as i64);
                        let x1 = (p.x0 + p.width as i64).min(w as i64).min(d.x1 as i64 + 1);
                        if x0 >= x1 {
                            continue;
                        }
                        let pr = ((yi - p.y0) as usize) * p.width;
                        let s0 = pr + (x0 - p.x0) as usize;
                        let n = (x1 - x0) as usize;
                        let (x0, x1) = (x0 as usize, x1 as usize);
                        for ((((c, a), &pa), &pb), &b) in crow[x0..x1]
                            .iter_mut()
                            .zip(arow[x0..x1].iter_mut())
                            .zip(&p.a[s0..s0 + n])
                            .zip(&p.b[s0..s0 + n])
                            .zip(&brow[x0..x1])
                        {
                            if b == d.bin {
                                *c += pa;
                                *a += pb;
                            }
                        }
                    }
                });
            if bx0 < bx1 {
                let (bx0, bx1) = (bx0 as usize, bx1 as usize);
                let rows = by0 as usize * w..by1 as usize * w;
                out[rows.clone()]
                    .par_chunks_mut(w)
                    .zip(cov[rows.clone()].par_chunks_mut(w))
                    .zip(cl[rows.clone()].par_chunks_mut(w))
                    .zip(al[rows].par_chunks_mut(w))
                    .for_each(|(((o, t), c), a)| {
                        for x in bx0..bx1 {
                            let ax = a[x].min(1.0);
                            o[x] = o[x] * (1.0 - ax) + c[x];
                            t[x] = t[x] * (1.0 - ax) + ax;
                            c[x] = 0.0;
                            a[x] = 0.0;
                        }
                    });
            }
            start = end;
        }
        if self.config.normalize_coverage {
            out.par_iter_mut().zip(&cov).for_each(|(o, &t)| {
                if t > 1e-6 {
                    *o /= t;
                }
            });
        }
        if part != PupilPart::Full {
            // Each half of the (x-symmetric) aperture passes half of the light.
            out.par_iter_mut().for_each(|o| *o *= 0.5);
        }
        *self.scratch.lock().expect("scratch poisoned") = Some((cl, al, cov));
        GreyImage::from_vec(w, h, out)
    }

    /// A pair's kernel and, when its blur is large, its block-to-block kernel at 1/f
    /// resolution (shared by the pair's windows).
    pub(super) fn prepare(&self, kernel: Kernel, defocus_d: f64) -> Prepared {
        let radius = self.kernel.blur_radius_px(defocus_d);
        let mut coarse = None;
        if let Some(r0) = self.config.multires_radius_px {
            if radius > r0 {
                let mut f = 1usize;
                while radius / (2 * f) as f64 > r0 / 2.0 && f < 64 {
                    f *= 2;
                }
                if f > 1 {
                    coarse = Some((f, block_kernel(&kernel, f)));
                }
            }
        }
        Prepared { kernel, coarse }
    }

    fn blur_group(&self, g: &Group, prep: &Prepared) -> Blurred {
        let (w, _) = self.work.texture.size();
        let n = g.pixels.len() as f64;
        let focus = g.sum_focus / n;
        let gain = self.gain(focus);
        let tex = &self.work.texture.data;
        if let Some((f, lk)) = &prep.coarse {
            return Blurred::Patch(self.blur_coarse(g, lk, *f));
        }
        let kernel = &prep.kernel;
        let pw = g.x1 - g.x0 + 1;
        let ph = g.y1 - g.y0 + 1;
        if !self.use_fft(g.pixels.len(), pw, ph, kernel) {
            return Blurred::Scatter(kernel.clone());
        }
        let mut a = vec![0.0f32; pw * ph];
        let mut b = vec![0.0f32; pw * ph];
        for &i in &g.pixels {
            let (x, y) = (i as usize % w, i as usize / w);
            let o = (y - g.y0) * pw + (x - g.x0);
            a[o] = tex[i as usize] * gain;
            b[o] = 1.0;
        }
        Blurred::Patch(
            self.fft
                .convolve(&a, &b, pw, ph, g.x0 as i64, g.y0 as i64, kernel),
        )
    }

    /// Direct scatter of sparse groups into the layer buffers, output rows in parallel bands.
    fn scatter_direct(
        &self,
        scatters: &[(&Group, Kernel)],
        bins: &[u32],
        cl: &mut [f32],
        al: &mut [f32],
    ) {
        if scatters.is_empty() {
            return;
        }
        let (w, h) = self.work.texture.size();
        let tex = &self.work.texture.data;
        const BAND: usize = 16;
        cl.par_chunks_mut(BAND * w)
            .zip(al.par_chunks_mut(BAND * w))
            .enumerate()
            .for_each(|(bi, (cb, ab))| {
                let r0 = (bi * BAND) as i64;
                let r1 = (r0 + (cb.len() / w) as i64).min(h as i64);
                for (g, k) in scatters {
                    let max_dy = k.min_dy + k.height as i64 - 1;
                    // Source rows whose footprint meets [r0, r1).
                    let s0 = (r0 - max_dy).max(0) as usize;
                    let s1 = (r1 - k.min_dy).clamp(0, h as i64) as usize;
                    if s0 >= s1 {
                        continue;
                    }
                    let gain = self.gain(g.sum_focus / g.pixels.len() as f64);
                    let i0 = g.pixels.partition_point(|&p| (p as usize) < s0 * w);
                    let i1 = g.pixels.partition_point(|&p| (p as usize) < s1 * w);
                    for &p in &g.pixels[i0..i1] {
                        let (x, y) = ((p as usize % w) as i64, (p as usize / w) as i64);
                        let t = tex[p as usize] * gain;
                        let d = &g.dest;
                        for j in 0..k.height {
                            let ty = y + k.min_dy + j as i64;
                            if ty < r0 || ty >= r1 || ty < d.y0 as i64 || ty > d.y1 as i64 {
                                continue;
                            }
                            let tx0 = x + k.min_dx;
                            let i_lo = (d.x0 as i64 - tx0).max(0) as usize;
                            let i_hi =
                                ((d.x1 as i64 + 1 - tx0).min(k.width as i64)).max(0) as usize;
                            if i_lo >= i_hi {
                                continue;
                            }
                            let krow = &k.data[j * k.width + i_lo..j * k.width + i_hi];
                            let o = (ty - r0) as usize * w + (tx0 + i_lo as i64) as usize;
                            let n = i_hi - i_lo;
                            let go = ty as usize * w + (tx0 + i_lo as i64) as usize;
                            for (((c, a), &kv), &b) in cb[o..o + n]
                                .iter_mut()
                                .zip(ab[o..o + n].iter_mut())
                                .zip(krow)
                                .zip(&bins[go..go + n])
                            {
                                if b == d.bin {
                                    *c += t * kv;
                                    *a += kv;
                                }
                            }
                        }
                    }
                }
            });
    }

    /// Brightness factor of a group under focus `focus_d` (throughput, when applied).
    pub(super) fn gain(&self, focus_d: f64) -> f32 {
        if self.config.apply_throughput {
            self.kernel.throughput(self.ramp_for_focus(focus_d)) as f32
        } else {
            1.0
        }
    }

    /// Whether an FFT beats a direct sum over `nonzero` source pixels.
    fn use_fft(&self, nonzero: usize, pw: usize, ph: usize, k: &Kernel) -> bool {
        let direct_cost = nonzero as f64 * (k.width * k.height) as f64;
        let nx = crate::conv::fft_size(pw + k.width - 1) as f64;
        let ny = crate::conv::fft_size(ph + k.height - 1) as f64;
        let fft_cost = 6.0 * nx * ny * (nx * ny).log2().max(1.0);
        direct_cost >= fft_cost
    }

    #[allow(clippy::too_many_arguments)]
    pub(super) fn blur_patch(
        &self,
        a: &[f32],
        b: &[f32],
        pw: usize,
        ph: usize,
        x0: i64,
        y0: i64,
        k: &Kernel,
        nonzero: usize,
    ) -> Patch {
        if !self.use_fft(nonzero, pw, ph, k) {
            convolve_direct(a, b, pw, ph, x0, y0, k)
        } else {
            self.fft.convolve(a, b, pw, ph, x0, y0, k)
        }
    }
}

/// A (layer, bin) pair's kernels, shared by its windows.
pub(super) struct Prepared {
    kernel: Kernel,
    /// Reduction factor and block-to-block kernel, for large blurs.
    coarse: Option<(usize, Kernel)>,
}

enum Blurred {
    /// A convolved patch to add to the layer.
    Patch(Patch),
    /// Scatter the group's pixels directly with this kernel.
    Scatter(Kernel),
}
