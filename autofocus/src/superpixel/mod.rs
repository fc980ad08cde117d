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

/// Label count up to which [`Segmentation::adjacency`] collects pairs in an `n x n` bit matrix
/// per row block (2048 labels: 512 kB per block); above it, in per-label lists.
pub const ADJACENCY_BITMAP_MAX_LABELS: usize = 2048;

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
    /// Row blocks in parallel. Each row is cut into label runs once; a run's right neighbour
    /// is the next run, and its lower neighbours are the runs of the row below that overlap it
    /// (a merge walk over the two rows' runs), so the work is per run, not per pixel. Up to
    /// [`ADJACENCY_BITMAP_MAX_LABELS`] labels, each block sets bits in an `n x n` bit matrix
    /// (at 600 labels, 45 kB: it stays in cache) and the blocks' matrices are OR-ed, so the
    /// lists come out sorted and unique with no sort (about half the time of per-pixel
    /// comparisons into per-label lists on the robot's small labels,
    /// `docs/notes/pdaf-real-time.md`). Above it, per-label lists are
    /// joined, sorted and deduplicated. Either gives the same lists as
    /// one pass over every pixel pair ([`Segmentation::adjacency_naive`], tested on both).
    pub fn adjacency(&self) -> Vec<Vec<u32>> {
        self.adjacency_with(ADJACENCY_BITMAP_MAX_LABELS)
    }

    /// [`Segmentation::adjacency`] with the bit matrix used up to `bitmap_max` labels.
    fn adjacency_with(&self, bitmap_max: usize) -> Vec<Vec<u32>> {
        use rayon::prelude::*;
        let (w, h) = (self.width, self.height);
        let n = self.n_labels;
        let rows_per = 64usize;
        let n_blocks = h.div_ceil(rows_per);
        // Runs of one row as (end column, label); a run starts where the previous one ends.
        let runs_of = |y: usize, out: &mut Vec<(u32, u32)>| {
            out.clear();
            for_runs(&self.labels[y * w..(y + 1) * w], |l, _, x1| {
                out.push((x1 as u32, l as u32))
            });
        };
        // Every neighbouring pair of one row block, to `link` (possibly repeated).
        let pairs = |b: usize, link: &mut dyn FnMut(u32, u32)| {
            let (y0, y1) = (b * rows_per, ((b + 1) * rows_per).min(h));
            let (mut cur, mut below) = (Vec::new(), Vec::new());
            runs_of(y0, &mut cur);
            for y in y0..y1 {
                // Along the row, neighbours differ only where a run ends.
                for pair in cur.windows(2) {
                    link(pair[0].1, pair[1].1);
                }
                if y + 1 < h {
                    runs_of(y + 1, &mut below);
                    // Two runs touch vertically when their column spans overlap; the walk
                    // advances whichever ends first (both when they end together).
                    let (mut i, mut j) = (0, 0);
                    while i < cur.len() && j < below.len() {
                        let ((ea, la), (eb, lb)) = (cur[i], below[j]);
                        if la != lb {
                            link(la, lb);
                        }
                        if ea <= eb {
                            i += 1;
                        }
                        if eb <= ea {
                            j += 1;
                        }
                    }
                    std::mem::swap(&mut cur, &mut below);
                }
            }
        };
        if n <= bitmap_max {
            let words = n.div_ceil(64);
            let bits = (0..n_blocks)
                .into_par_iter()
                .fold(
                    || vec![0u64; n * words],
                    |mut m, b| {
                        pairs(b, &mut |a, c| {
                            let (a, c) = (a as usize, c as usize);
                            m[a * words + c / 64] |= 1 << (c % 64);
                            m[c * words + a / 64] |= 1 << (a % 64);
                        });
                        m
                    },
                )
                .reduce_with(|mut x, y| {
                    x.iter_mut().zip(&y).for_each(|(a, b)| *a |= b);
                    x
                })
                .unwrap_or_else(|| vec![0u64; n * words]);
            return bits
                .chunks(words.max(1))
                .take(n)
                .map(|row| {
                    let mut list = Vec::new();
                    for (k, &word) in row.iter().enumerate() {
                        let mut v = word;
                        while v != 0 {
                            list.push((k * 64) as u32 + v.trailing_zeros());
                            v &= v - 1;
                        }
                    }
                    list
                })
                .collect();
        }
        let blocks: Vec<Vec<Vec<u32>>> = (0..n_blocks)
            .into_par_iter()
            .map(|b| {
                let mut adj: Vec<Vec<u32>> = vec![Vec::new(); n];
                // A boundary repeats the same pair row after row: skip a pair just pushed.
                pairs(b, &mut |a, c| {
                    if adj[a as usize].last() != Some(&c) {
                        adj[a as usize].push(c);
                    }
                    if adj[c as usize].last() != Some(&a) {
                        adj[c as usize].push(a);
                    }
                });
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
            assert_eq!(
                seg.adjacency_with(0),
                seg.adjacency_naive(),
                "{w}x{h} lists"
            );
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
        assert_eq!(seg.adjacency_with(0), seg.adjacency_naive());
        // More labels than the bit matrix takes (4-px squares, 2640 labels, on the list path),
        // and a label count not a multiple of 64 on the bit path.
        let (w, h) = (4 * 66, 4 * 40);
        let squares: Vec<u32> = (0..w * h)
            .map(|i| ((i / w / 4) * (w / 4) + (i % w) / 4) as u32)
            .collect();
        let seg = Segmentation::compact(squares, w, h);
        assert!(seg.n_labels > ADJACENCY_BITMAP_MAX_LABELS);
        assert_eq!(seg.adjacency(), seg.adjacency_naive());
        assert_eq!(seg.adjacency_with(usize::MAX), seg.adjacency_naive());
    }
}
