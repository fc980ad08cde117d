//! Superpixels: over-segmentations the contrast search scores region by region.
//!
//! * [`slic`]: SLIC (Achanta et al. 2012), k-means in CIELAB + xy with a grid-limited window.
//! * [`boundary`]: boundary recall against a ground-truth boundary map.
//!
//! A [`Segmentation`] is a label per pixel, `0..n_labels`, row-major, `(x, y) = (col, row)`.

pub mod boundary;
pub mod slic;

pub use boundary::{boundary_recall, boundary_recall_naive};
pub use slic::Slic;

/// End of the run of values equal to `r[x0]` that starts at `x0` (blocks of 8 compared at once:
/// runs are tens of pixels long).
#[inline(always)]
pub fn run_end(r: &[u32], x0: usize) -> usize {
    let v = r[x0];
    let mut x = x0 + 1;
    while x + 8 <= r.len() && r[x..x + 8].iter().fold(true, |a, &q| a & (q == v)) {
        x += 8;
    }
    while x < r.len() && r[x] == v {
        x += 1;
    }
    x
}

/// `f(label, i0, i1)` for every maximal run `labels[i0..i1]` of one label, in order (the
/// per-pixel passes over a segmentation walk runs: a label's sums stay in registers along a
/// run instead of waiting on the last store to the same label).
#[inline(always)]
pub fn for_runs(labels: &[u32], mut f: impl FnMut(usize, usize, usize)) {
    let mut i0 = 0;
    while i0 < labels.len() {
        let i1 = run_end(labels, i0);
        f(labels[i0] as usize, i0, i1);
        i0 = i1;
    }
}

/// A label per pixel, labels `0..n_labels`, every label used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Segmentation {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `labels[y * width + x]` in `0..n_labels`.
    pub labels: Vec<u32>,
    /// Number of distinct labels.
    pub n_labels: usize,
}

impl Segmentation {
    /// Pixel count of every label.
    pub fn sizes(&self) -> Vec<usize> {
        let mut s = vec![0usize; self.n_labels];
        for &l in &self.labels {
            s[l as usize] += 1;
        }
        s
    }

    /// Every pixel's value from its label, `values[label]`, row-major.
    ///
    /// Panics if `values` has fewer than `n_labels` entries.
    pub fn paint<T: Copy>(&self, values: &[T]) -> Vec<T> {
        self.labels.iter().map(|&l| values[l as usize]).collect()
    }

    /// Sorted, deduplicated lists of 4-connected neighbouring labels.
    ///
    /// Row blocks in parallel, each linking its rows to their right and lower neighbours
    /// (the lower row may belong to the next block), lists joined, sorted and deduplicated:
    /// the same lists as one pass ([`Segmentation::adjacency_naive`], tested).
    pub fn adjacency(&self) -> Vec<Vec<u32>> {
        use rayon::prelude::*;
        let (w, h) = (self.width, self.height);
        let n = self.n_labels;
        let rows_per = 64usize;
        let blocks: Vec<Vec<Vec<u32>>> = (0..h.div_ceil(rows_per))
            .into_par_iter()
            .map(|b| {
                let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
                // A boundary repeats the same pair pixel after pixel: skip a pair just pushed.
                let mut link = |a: u32, b: u32| {
                    if adj[a as usize].last() != Some(&b) {
                        adj[a as usize].push(b);
                    }
                    if adj[b as usize].last() != Some(&a) {
                        adj[b as usize].push(a);
                    }
                };
                for y in b * rows_per..((b + 1) * rows_per).min(h) {
                    let row = &self.labels[y * w..(y + 1) * w];
                    // Along the row, neighbours differ only where a run ends.
                    for_runs(row, |l, _, x1| {
                        if x1 < w {
                            link(l as u32, row[x1]);
                        }
                    });
                    if y + 1 < h {
                        let below = &self.labels[(y + 1) * w..(y + 2) * w];
                        // Blocks of 8 equal to the row below (most of them) are skipped at once.
                        let mut it = row.chunks_exact(8).zip(below.chunks_exact(8));
                        let mut x = 0;
                        for (a, d) in &mut it {
                            if a.iter().zip(d).fold(false, |m, (p, q)| m | (p != q)) {
                                for (&l, &d) in a.iter().zip(d) {
                                    if d != l {
                                        link(l, d);
                                    }
                                }
                            }
                            x += 8;
                        }
                        for (&l, &d) in row[x..].iter().zip(&below[x..]) {
                            if d != l {
                                link(l, d);
                            }
                        }
                    }
                }
                adj
            })
            .collect();
        let mut it = blocks.into_iter();
        let mut adj = it.next().unwrap_or_else(|| vec![Vec::new(); n]);
        for blk in it {
            for (a, b) in adj.iter_mut().zip(blk) {
                a.extend_from_slice(&b);
            }
        }
        adj.par_iter_mut().for_each(|a| {
            a.sort_unstable();
            a.dedup();
        });
        adj
    }

    /// [`Segmentation::adjacency`] in one pass over every pixel pair (the slow twin).
    pub fn adjacency_naive(&self) -> Vec<Vec<u32>> {
        let mut adj: Vec<std::collections::BTreeSet<u32>> = vec![Default::default(); self.n_labels];
        let (w, h) = (self.width, self.height);
        for y in 0..h {
            for x in 0..w {
                let l = self.labels[y * w + x];
                for (xx, yy) in [(x + 1, y), (x, y + 1)] {
                    if xx < w && yy < h {
                        let d = self.labels[yy * w + xx];
                        if d != l {
                            adj[l as usize].insert(d);
                            adj[d as usize].insert(l);
                        }
                    }
                }
            }
        }
        adj.into_iter().map(|s| s.into_iter().collect()).collect()
    }

    /// Relabel so labels are `0..n` in order of first appearance (raster order).
    pub fn compact(labels: Vec<u32>, width: usize, height: usize) -> Self {
        let max = labels.iter().copied().max().map_or(0, |m| m as usize + 1);
        let mut map = vec![u32::MAX; max];
        let mut next = 0u32;
        let labels: Vec<u32> = labels
            .into_iter()
            .map(|l| {
                let m = &mut map[l as usize];
                if *m == u32::MAX {
                    *m = next;
                    next += 1;
                }
                *m
            })
            .collect();
        Self {
            width,
            height,
            labels,
            n_labels: next as usize,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parallel_adjacency_matches_the_one_pass_twin() {
        // SLIC superpixels over several row blocks (heights not a multiple of the 64-row
        // block, one shorter than a block), and random labels (every pixel its own boundary),
        // fixed seeds.
        for (w, h, k) in [(200, 150, 60), (97, 131, 25), (64, 40, 8)] {
            let tex = crate::scenes::texture(w, h, 4);
            let seg = Slic {
                n_segments: k,
                ..Slic::default()
            }
            .segment_grey(&tex);
            assert_eq!(seg.adjacency(), seg.adjacency_naive(), "{w}x{h}");
        }
        let mut state = 99u64;
        let labels: Vec<u32> = (0..130 * 70)
            .map(|_| {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((state >> 33) % 9) as u32
            })
            .collect();
        let seg = Segmentation::compact(labels, 130, 70);
        assert_eq!(seg.adjacency(), seg.adjacency_naive());
    }
}
