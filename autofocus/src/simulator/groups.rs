//! Splitting a render into groups: destination pixels binned by focus and covered by windows,
//! scene pixels grouped into depth layers, and one group per (layer, bin, window) within reach.

use super::camera::SimulatedCamera;
use super::render::Prepared;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, PupilPart};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Side of the tiles that cover a sparse destination bin, pixels.
pub(super) const TILE: usize = 64;

/// Where a group's blurred light is kept: pixels of destination bin `bin` inside the window
/// `x0..=x1, y0..=y1` (working-image pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Dest {
    pub(super) bin: u32,
    pub(super) x0: usize,
    pub(super) y0: usize,
    pub(super) x1: usize,
    pub(super) y1: usize,
}

/// The pixels of one depth layer that can reach one window of one bin, with their sums and
/// bounding box.
pub(super) struct Group {
    pub(super) layer: i64,
    pub(super) dest: Dest,
    pub(super) pixels: Vec<u32>,
    pub(super) sum_depth: f64,
    pub(super) sum_focus: f64,
    pub(super) x0: usize,
    pub(super) y0: usize,
    pub(super) x1: usize,
    pub(super) y1: usize,
}

impl Group {
    fn new(layer: i64, dest: Dest) -> Self {
        Self {
            layer,
            dest,
            pixels: Vec::new(),
            sum_depth: 0.0,
            sum_focus: 0.0,
            x0: usize::MAX,
            y0: usize::MAX,
            x1: 0,
            y1: 0,
        }
    }
    fn push(&mut self, i: usize, w: usize, d: f64, f: f64) {
        let (x, y) = (i % w, i / w);
        self.pixels.push(i as u32);
        self.sum_depth += d;
        self.sum_focus += f;
        self.x0 = self.x0.min(x);
        self.y0 = self.y0.min(y);
        self.x1 = self.x1.max(x);
        self.y1 = self.y1.max(y);
    }
}

/// Destination pixels of one focus bin: focus sum, count, bounding box and occupied tiles.
struct Bin {
    sum_f: f64,
    n: usize,
    bbox: (usize, usize, usize, usize),
    tiles: Vec<bool>,
}

/// Scene pixels of one depth layer (pixel indices ascending, so row ranges are slices).
struct Layer {
    key: i64,
    pixels: Vec<u32>,
    sum_d: f64,
    bbox: (usize, usize, usize, usize),
}

/// Bin the `w x h` focus map by `fs` dioptres: every pixel's bin and the bins, sorted by focus.
fn focus_bins(
    focus: &GreyImage,
    fs: f64,
    (w, h): (usize, usize),
    (ntx, nty): (usize, usize),
) -> (Vec<u32>, Vec<Bin>) {
    // Bins in order of first appearance, then sorted by focus. Focus maps are piecewise
    // constant: a bin is searched for only where the focus changes.
    let mut seen: Vec<(i64, Bin)> = Vec::new();
    let mut raw = vec![0u32; w * h];
    let mut last: Option<(i64, usize)> = None;
    for (i, &f) in focus.data.iter().enumerate() {
        let key = (f as f64 / fs).round() as i64;
        let id = match last {
            Some((k, id)) if k == key => id,
            _ => {
                let id = seen.iter().position(|(k, _)| *k == key).unwrap_or_else(|| {
                    seen.push((
                        key,
                        Bin {
                            sum_f: 0.0,
                            n: 0,
                            bbox: (usize::MAX, usize::MAX, 0, 0),
                            tiles: vec![false; ntx * nty],
                        },
                    ));
                    seen.len() - 1
                });
                last = Some((key, id));
                id
            }
        };
        raw[i] = id as u32;
        let b = &mut seen[id].1;
        let (x, y) = (i % w, i / w);
        b.sum_f += f as f64;
        b.n += 1;
        b.bbox = (
            b.bbox.0.min(x),
            b.bbox.1.min(y),
            b.bbox.2.max(x),
            b.bbox.3.max(y),
        );
        b.tiles[(y / TILE) * ntx + x / TILE] = true;
    }
    let mut order: Vec<usize> = (0..seen.len()).collect();
    order.sort_by_key(|&i| seen[i].0);
    let mut renumber = vec![0u32; seen.len()];
    for (new, &old) in order.iter().enumerate() {
        renumber[old] = new as u32;
    }
    let bins: Vec<u32> = raw.iter().map(|&id| renumber[id as usize]).collect();
    drop(raw);
    let mut slots: Vec<Option<Bin>> = seen.into_iter().map(|(_, b)| Some(b)).collect();
    let keys: Vec<Bin> = order
        .iter()
        .map(|&i| slots[i].take().expect("each bin once"))
        .collect();
    (bins, keys)
}

/// The windows covering bin `b` (number `bin`): its bounding box when at least half of the
/// tiles it spans are occupied, else the runs of occupied tiles along each tile row.
fn bin_windows(b: &Bin, bin: u32, ntx: usize) -> Vec<Dest> {
    let (x0, y0, x1, y1) = b.bbox;
    let (tx0, ty0, tx1, ty1) = (x0 / TILE, y0 / TILE, x1 / TILE, y1 / TILE);
    let occupied = b.tiles.iter().filter(|&&t| t).count();
    let span = (tx1 - tx0 + 1) * (ty1 - ty0 + 1);
    let mut ws = Vec::new();
    if 2 * occupied >= span {
        ws.push(Dest {
            bin,
            x0,
            y0,
            x1,
            y1,
        });
    } else {
        for ty in ty0..=ty1 {
            let mut tx = tx0;
            while tx <= tx1 {
                if !b.tiles[ty * ntx + tx] {
                    tx += 1;
                    continue;
                }
                let run0 = tx;
                while tx <= tx1 && b.tiles[ty * ntx + tx] {
                    tx += 1;
                }
                ws.push(Dest {
                    bin,
                    x0: (run0 * TILE).max(x0),
                    y0: (ty * TILE).max(y0),
                    x1: (tx * TILE - 1).min(x1),
                    y1: ((ty + 1) * TILE - 1).min(y1),
                });
            }
        }
    }
    ws
}

/// The depth layers of a `w`-wide depth map, `ds` dioptres thick, keyed far to near.
fn depth_layers(depth_d: &GreyImage, ds: f64, w: usize) -> BTreeMap<i64, Layer> {
    let mut layers: BTreeMap<i64, Layer> = BTreeMap::new();
    for (i, &d) in depth_d.data.iter().enumerate() {
        let key = (d as f64 / ds).round() as i64;
        let l = layers.entry(key).or_insert_with(|| Layer {
            key,
            pixels: Vec::new(),
            sum_d: 0.0,
            bbox: (usize::MAX, usize::MAX, 0, 0),
        });
        let (x, y) = (i % w, i / w);
        l.pixels.push(i as u32);
        l.sum_d += d as f64;
        l.bbox = (
            l.bbox.0.min(x),
            l.bbox.1.min(y),
            l.bbox.2.max(x),
            l.bbox.3.max(y),
        );
    }
    layers
}

impl<K: BlurKernel> SimulatedCamera<K> {
    /// Gather groups, sorted far to near, with their kernels, and the destination bin of every
    /// working pixel.
    ///
    /// The SLM is conjugate to the sensor (`docs/physics.md#the-optical-layout`): the focus that
    /// blurs the light
    /// arriving at pixel `q` is the focus map at `q`, whatever pixel it came from. Destination
    /// pixels are binned by focus (`focus_step_d`); each bin is covered by windows (its bounding
    /// box, or runs of [`TILE`]-pixel tiles where it is sparse). A group is (depth layer, bin,
    /// window): the layer's pixels that the kernel for (layer depth, bin focus) can carry into
    /// the window, blurred with that kernel and kept only at the window's pixels of that bin.
    pub(super) fn gather_groups(
        &self,
        focus: &GreyImage,
        part: PupilPart,
    ) -> (Vec<Group>, Vec<Arc<Prepared>>, Vec<u32>) {
        let (w, h) = self.work.texture.size();
        let ds = self.config.depth_step_d;
        let fs = self.config.focus_step_d;
        let (ntx, nty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        // Destination bins.
        let (bins, keys) = focus_bins(focus, fs, (w, h), (ntx, nty));
        // Windows per bin.
        let mut bin_focus = Vec::new();
        let mut windows: Vec<Vec<Dest>> = Vec::new();
        for (bi, b) in keys.iter().enumerate() {
            bin_focus.push(b.sum_f / b.n as f64);
            windows.push(bin_windows(b, bi as u32, ntx));
        }
        // Depth layers (pixel indices ascending, so row ranges are slices).
        let layers = depth_layers(&self.work.depth_d, ds, w);
        // Per-bin offset of an in-focus kernel (the tilt), to bound a kernel's reach cheaply.
        let tilt_reach: Vec<f64> = bin_focus
            .iter()
            .map(|&f| {
                self.kernel
                    .kernel(0.0, self.ramp_for_focus(f), PupilPart::Full)
                    .reach() as f64
            })
            .collect();
        let bin_bbox: Vec<(usize, usize, usize, usize)> = keys.iter().map(|b| b.bbox).collect();
        let pairs: Vec<(&Layer, usize)> = layers
            .values()
            .flat_map(|l| (0..bin_focus.len()).map(move |b| (l, b)))
            .filter(|&(l, b)| {
                let depth = l.sum_d / l.pixels.len() as f64;
                let r = (self.kernel.blur_radius_px(depth - bin_focus[b]) + tilt_reach[b] + 3.0)
                    .ceil() as usize;
                let (bx0, by0, bx1, by1) = bin_bbox[b];
                let (lx0, ly0, lx1, ly1) = l.bbox;
                lx0 <= bx1 + r && bx0 <= lx1 + r && ly0 <= by1 + r && by0 <= ly1 + r
            })
            .collect();
        let made: Vec<Vec<(Group, Arc<Prepared>)>> = pairs
            .par_iter()
            .map(|&(l, b)| self.pair_groups(l, bin_focus[b], &windows[b], part))
            .collect();
        let (groups, kernels) = made.into_iter().flatten().unzip();
        (groups, kernels, bins)
    }

    /// The groups of layer `l` under bin focus `f_b`: one per window of `windows` that some of
    /// the layer's pixels can reach, all sharing the pair's kernel.
    fn pair_groups(
        &self,
        l: &Layer,
        f_b: f64,
        windows: &[Dest],
        part: PupilPart,
    ) -> Vec<(Group, Arc<Prepared>)> {
        let (w, _) = self.work.texture.size();
        let n = l.pixels.len() as f64;
        let depth = l.sum_d / n;
        let mut k = self
            .kernel
            .kernel(depth - f_b, self.ramp_for_focus(f_b), part);
        if part != PupilPart::Full {
            // A half-pupil view: occlusion is the fraction of *its* rays an occluder
            // blocks, so the layer's alpha is blurred by the half kernel at unit sum;
            // the view's half of the light is applied once at the end of `render_work`.
            let sum: f32 = k.data.iter().sum();
            if sum > 0.0 {
                k.data.iter_mut().for_each(|v| *v /= sum);
            }
        }
        let max_dx = k.min_dx + k.width as i64 - 1;
        let max_dy = k.min_dy + k.height as i64 - 1;
        let (min_dx, min_dy) = (k.min_dx, k.min_dy);
        let prep = Arc::new(self.prepare(k, depth - f_b));
        let mut out = Vec::new();
        for d in windows {
            // Sources that can reach the window.
            let sx0 = (d.x0 as i64 - max_dx).max(l.bbox.0 as i64);
            let sx1 = (d.x1 as i64 - min_dx).min(l.bbox.2 as i64);
            let sy0 = (d.y0 as i64 - max_dy).max(l.bbox.1 as i64);
            let sy1 = (d.y1 as i64 - min_dy).min(l.bbox.3 as i64);
            if sx0 > sx1 || sy0 > sy1 {
                continue;
            }
            let i0 = l
                .pixels
                .partition_point(|&p| (p as usize) < sy0 as usize * w);
            let i1 = l
                .pixels
                .partition_point(|&p| (p as usize) < (sy1 as usize + 1) * w);
            let mut g = Group::new(l.key, *d);
            for &p in &l.pixels[i0..i1] {
                let x = (p as usize % w) as i64;
                if x >= sx0 && x <= sx1 {
                    g.push(p as usize, w, depth, f_b);
                }
            }
            if !g.pixels.is_empty() {
                out.push((g, prep.clone()));
            }
        }
        out
    }
}
