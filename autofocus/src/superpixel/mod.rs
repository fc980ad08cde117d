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
    pub fn adjacency(&self) -> Vec<Vec<u32>> {
        let mut adj: Vec<Vec<u32>> = vec![Vec::new(); self.n_labels];
        let (w, h) = (self.width, self.height);
        // A boundary repeats the same pair pixel after pixel: skip a pair just pushed.
        let mut link = |a: u32, b: u32| {
            if adj[a as usize].last() != Some(&b) {
                adj[a as usize].push(b);
            }
            if adj[b as usize].last() != Some(&a) {
                adj[b as usize].push(a);
            }
        };
        for y in 0..h {
            let row = &self.labels[y * w..(y + 1) * w];
            for x in 0..w {
                let l = row[x];
                if x + 1 < w && row[x + 1] != l {
                    link(l, row[x + 1]);
                }
                if y + 1 < h {
                    let d = self.labels[(y + 1) * w + x];
                    if d != l {
                        link(l, d);
                    }
                }
            }
        }
        for a in &mut adj {
            a.sort_unstable();
            a.dedup();
        }
        adj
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
