//! One pyramid level: the views and the label runs the cost passes walk, and the 2x2 means
//! and centre samples that build the next level.

use super::super::RowSeams;
use rayon::prelude::*;
use std::borrow::Cow;

/// One pyramid level: the views, and the label image as runs of one label per row (walked by
/// every cost pass, so found once per level).
pub(super) struct Level<'a> {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) l: Cow<'a, [f32]>,
    pub(super) r: Cow<'a, [f32]>,
    /// Runs `(x0, x1, label)` in row order; row `y`'s are `runs[row_start[y]..row_start[y + 1]]`.
    /// With focus seams a run is also cut at every seam.
    pub(super) runs: Vec<(u32, u32, u32)>,
    /// Per run, the interval `[lo, hi)` its pixels' partners must lie in: the row between the
    /// seams around the run (`[0, w)` without seams).
    pub(super) bounds: Vec<(u32, u32)>,
    pub(super) row_start: Vec<usize>,
    /// Pixels per label.
    pub(super) n_px: Vec<usize>,
    /// Seams: a shift keeping fewer than this share of the pixels the image borders alone
    /// would leave is not evaluated (0: no seams, no floor).
    pub(super) min_share: f64,
}

impl<'a> Level<'a> {
    /// `seams`: the full-resolution seams with their support floor ([`Level::min_share`]), the
    /// full-resolution height and this level's block size `b`, when seams cut the support. A
    /// level pixel lies in the full-resolution span that holds its block's centre sample (the
    /// one its label comes from), so a level seam sits at the first level pixel whose centre
    /// is at or past a full-resolution seam of the centre row.
    pub(super) fn new(
        w: usize,
        h: usize,
        l: Cow<'a, [f32]>,
        r: Cow<'a, [f32]>,
        labels: &[u32],
        nr: usize,
        seams: Option<(&RowSeams, f64, usize, usize)>,
    ) -> Self {
        // Rows in parallel blocks, concatenated in row order (the same runs as one pass).
        let block_rows = 64usize;
        // Per block: its runs and their bounds, its rows' starts within them, its pixels per
        // label.
        type Block = (
            Vec<(u32, u32, u32)>,
            Vec<(u32, u32)>,
            Vec<usize>,
            Vec<usize>,
        );
        let parts: Vec<Block> = labels[..w * h]
            .par_chunks((w * block_rows).max(1))
            .enumerate()
            .map(|(bi, blk)| {
                let mut runs = Vec::with_capacity(blk.len() / 16 + 1);
                let mut bounds = Vec::with_capacity(blk.len() / 16 + 1);
                let mut starts = Vec::with_capacity(block_rows);
                let mut n_px = vec![0usize; nr];
                let mut cuts: Vec<u32> = Vec::new();
                for (i, labs) in blk.chunks(w.max(1)).enumerate() {
                    starts.push(runs.len());
                    let y = bi * block_rows + i;
                    if let Some((all, _, h0, b)) = seams {
                        cuts.clear();
                        let ys = (y * b + b / 2).min(h0 - 1);
                        for &c in all.row(ys) {
                            let ck = (c as usize).saturating_sub(b / 2).div_ceil(b) as u32;
                            if ck > 0 && (ck as usize) < w && cuts.last() != Some(&ck) {
                                cuts.push(ck);
                            }
                        }
                    }
                    // The next seam after the current run's start, walked along the row.
                    let mut j = 0usize;
                    crate::superpixel::for_runs(labs, |lab, x0, x1| {
                        n_px[lab] += x1 - x0;
                        let (mut a, x1) = (x0 as u32, x1 as u32);
                        while j < cuts.len() && cuts[j] <= a {
                            j += 1;
                        }
                        let mut lo = if j > 0 { cuts[j - 1] } else { 0 };
                        while j < cuts.len() && cuts[j] < x1 {
                            runs.push((a, cuts[j], lab as u32));
                            bounds.push((lo, cuts[j]));
                            (lo, a) = (cuts[j], cuts[j]);
                            j += 1;
                        }
                        let hi = cuts.get(j).copied().unwrap_or(w as u32);
                        runs.push((a, x1, lab as u32));
                        bounds.push((lo, hi));
                    });
                }
                (runs, bounds, starts, n_px)
            })
            .collect();
        let total: usize = parts.iter().map(|p| p.0.len()).sum();
        let mut runs = Vec::with_capacity(total);
        let mut bounds = Vec::with_capacity(total);
        let mut row_start = Vec::with_capacity(h + 1);
        let mut n_px = vec![0usize; nr];
        for (r, bd, st, np) in parts {
            let base = runs.len();
            row_start.extend(st.iter().map(|s| s + base));
            runs.extend_from_slice(&r);
            bounds.extend_from_slice(&bd);
            n_px.iter_mut().zip(&np).for_each(|(a, b)| *a += b);
        }
        row_start.push(runs.len());
        Level {
            w,
            h,
            l,
            r,
            runs,
            bounds,
            row_start,
            n_px,
            min_share: seams.map_or(0.0, |s| s.1),
        }
    }
}

/// The `w x h` image `src` sampled at the centre of each `b x b` block, `w2 x h2` blocks
/// (a level's labels).
pub(super) fn centre_samples<T: Copy + Default + Send + Sync>(
    src: &[T],
    (w, h): (usize, usize),
    (w2, h2): (usize, usize),
    b: usize,
) -> Vec<T> {
    let mut out = vec![T::default(); w2 * h2];
    out.par_chunks_mut(w2.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let ys = (y * b + b / 2).min(h - 1);
            let src = &src[ys * w..(ys + 1) * w];
            for (x, o) in row.iter_mut().enumerate() {
                *o = src[(x * b + b / 2).min(w - 1)];
            }
        });
    out
}

/// 2x2 block means of a `w x h` image (odd last row/column dropped).
pub(super) fn half(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (w2, h2) = (w / 2, h / 2);
    let mut out = vec![0.0f32; w2 * h2];
    out.par_chunks_mut(w2.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let a = &src[2 * y * w..][..2 * w2];
            let b = &src[(2 * y + 1) * w..][..2 * w2];
            // Pairs by chunks (no index checks; vectorises), the same sums in the same order.
            for ((o, p), q) in row.iter_mut().zip(a.chunks_exact(2)).zip(b.chunks_exact(2)) {
                *o = 0.25 * (p[0] + p[1] + q[0] + q[1]);
            }
        });
    out
}
