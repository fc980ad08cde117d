//! Connectivity enforcement: small 4-connected pieces join a neighbour (run-length union-find,
//! with a flood-fill twin).

use crate::superpixel::{run_end, Segmentation};
use rayon::prelude::*;

/// Split labels into 4-connected pieces; pieces under `min_size` pixels join the neighbouring
/// piece met first in raster order (the piece left of their first pixel, or above it when it
/// starts a row). Run-length union-find; [`enforce_connectivity_naive`] is its flood-fill twin.
pub fn enforce_connectivity(labels: &[u32], w: usize, h: usize, min_size: usize) -> Segmentation {
    if w == 0 || h == 0 {
        return Segmentation::compact(labels.to_vec(), w, h);
    }
    // Runs of equal labels per row, (x0, x1, label): blocks of rows in parallel, then joined.
    const ROWS: usize = 64;
    let blocks: Vec<(Vec<(u32, u32, u32)>, Vec<usize>)> = labels
        .par_chunks(ROWS * w)
        .map(|blk| {
            let mut runs = Vec::with_capacity(blk.len() / 16);
            let mut starts = Vec::with_capacity(ROWS);
            for r in blk.chunks(w) {
                starts.push(runs.len());
                let mut x0 = 0usize;
                while x0 < w {
                    let x = run_end(r, x0);
                    runs.push((x0 as u32, x as u32, r[x0]));
                    x0 = x;
                }
            }
            (runs, starts)
        })
        .collect();
    let total: usize = blocks.iter().map(|b| b.0.len()).sum();
    let mut runs: Vec<(u32, u32, u32)> = Vec::with_capacity(total);
    let mut row_start = Vec::with_capacity(h + 1);
    for (r, st) in &blocks {
        let base = runs.len();
        row_start.extend(st.iter().map(|&s| s + base));
        runs.extend_from_slice(r);
    }
    drop(blocks);
    row_start.push(runs.len());
    let n = runs.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut i: u32) -> u32 {
        while p[i as usize] != i {
            p[i as usize] = p[p[i as usize] as usize];
            i = p[i as usize];
        }
        i
    }
    for y in 1..h {
        let (mut i, ie) = (row_start[y], row_start[y + 1]);
        let (mut j, je) = (row_start[y - 1], row_start[y]);
        while i < ie && j < je {
            let (a0, a1, la) = runs[i];
            let (b0, b1, lb) = runs[j];
            if a0 < b1 && b0 < a1 && la == lb {
                let (ra, rb) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                if ra != rb {
                    // Keep the earlier run as root, so a root is its component's first run.
                    let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                    parent[hi as usize] = lo;
                }
            }
            if a1 < b1 {
                i += 1;
            } else {
                j += 1;
            }
        }
    }
    let mut size = vec![0usize; n];
    let mut root = vec![0u32; n];
    for r in 0..n {
        let q = find(&mut parent, r as u32);
        root[r] = q;
        size[q as usize] += (runs[r].1 - runs[r].0) as usize;
    }
    // Final labels, components in raster order of their first run (= their root).
    let mut fin = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut y = 0usize;
    for r in 0..n {
        while r >= row_start[y + 1] {
            y += 1;
        }
        if root[r] as usize != r {
            continue;
        }
        let (x0, _, _) = runs[r];
        let adjacent = if x0 > 0 {
            Some(fin[root[r - 1] as usize])
        } else if y > 0 {
            // The run above covering column 0 is the first run of the previous row.
            Some(fin[root[row_start[y - 1]] as usize])
        } else {
            None
        };
        fin[r] = match adjacent {
            Some(a) if size[r] < min_size => a,
            _ => {
                next += 1;
                next - 1
            }
        };
    }
    let mut out = vec![0u32; w * h];
    out.par_chunks_mut(ROWS * w)
        .enumerate()
        .for_each(|(bi, blk)| {
            for (j, orow) in blk.chunks_mut(w).enumerate() {
                let y = bi * ROWS + j;
                for r in row_start[y]..row_start[y + 1] {
                    let (x0, x1, _) = runs[r];
                    orow[x0 as usize..x1 as usize].fill(fin[root[r] as usize]);
                }
            }
        });
    // Already compact: labels are handed out in raster order of the components' first runs,
    // and a merged piece takes an earlier label, so `next` labels appear in first-appearance
    // order (what `Segmentation::compact` would produce; the flood-fill twin's test checks it).
    Segmentation {
        width: w,
        height: h,
        labels: out,
        n_labels: next as usize,
    }
}

/// Flood-fill twin of [`enforce_connectivity`].
pub fn enforce_connectivity_naive(
    labels: &[u32],
    w: usize,
    h: usize,
    min_size: usize,
) -> Segmentation {
    let n = w * h;
    let mut out = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut stack: Vec<usize> = Vec::new();
    let mut piece: Vec<usize> = Vec::new();
    for start in 0..n {
        if out[start] != u32::MAX {
            continue;
        }
        let l = labels[start];
        // Neighbouring already-final label (left or above), for merging.
        let (sx, sy) = (start % w, start / w);
        let adjacent = if sx > 0 {
            Some(out[start - 1])
        } else if sy > 0 {
            Some(out[start - w])
        } else {
            None
        };
        piece.clear();
        stack.clear();
        stack.push(start);
        out[start] = next;
        while let Some(p) = stack.pop() {
            piece.push(p);
            let (x, y) = (p % w, p / w);
            let mut visit = |q: usize| {
                if out[q] == u32::MAX && labels[q] == l {
                    out[q] = next;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < w {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        match adjacent {
            Some(a) if piece.len() < min_size => {
                for &p in &piece {
                    out[p] = a;
                }
            }
            _ => next += 1,
        }
    }
    Segmentation::compact(out, w, h)
}
