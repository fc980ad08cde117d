//! Grouping corner candidates into a lattice with integer indices `(i, j)`.
//!
//! A perspective view of a checkerboard is locally an affine lattice. Growth from a seed: the
//! seed's nearest neighbours give two lattice vectors; every assigned node predicts its four
//! neighbours from the local vectors (the difference to an already assigned neighbour where there
//! is one, so perspective is followed step by step) and takes the nearest candidate within
//! `tolerance` lattice spacings of the prediction. Candidates that fit no prediction (noise,
//! marker edges, board-border L-corners) stay out. Several seeds (the strongest candidates near the
//! centre) are tried and the largest lattice wins. Indices are shifted so the smallest are 0; the
//! axes `i` and `j` are the two seed vectors, in no particular relation to the image axes (the
//! markers fix orientation later).

use super::corners::Candidate;
use std::collections::{HashMap, VecDeque};

/// One lattice node: integer indices and the image position of its candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Node {
    pub i: i32,
    pub j: i32,
    pub x: f64,
    pub y: f64,
}

/// A grown lattice.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Lattice {
    pub nodes: Vec<Node>,
    /// Median spacing of neighbouring nodes, pixels.
    pub spacing_px: f64,
}

impl Lattice {
    /// Index extent `(ni, nj)` (max index + 1; indices start at 0).
    pub fn extent(&self) -> (usize, usize) {
        let ni = self.nodes.iter().map(|n| n.i).max().map_or(0, |m| m + 1);
        let nj = self.nodes.iter().map(|n| n.j).max().map_or(0, |m| m + 1);
        (ni as usize, nj as usize)
    }

    /// Map from indices to position.
    pub fn index_map(&self) -> HashMap<(i32, i32), (f64, f64)> {
        self.nodes
            .iter()
            .map(|n| ((n.i, n.j), (n.x, n.y)))
            .collect()
    }
}

struct Grid {
    cell: f64,
    bins: HashMap<(i64, i64), Vec<usize>>,
}

impl Grid {
    fn new(c: &[Candidate], cell: f64) -> Self {
        let mut bins: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (k, p) in c.iter().enumerate() {
            bins.entry(((p.x / cell).floor() as i64, (p.y / cell).floor() as i64))
                .or_default()
                .push(k);
        }
        Self { cell, bins }
    }
    fn nearest(&self, c: &[Candidate], x: f64, y: f64, radius: f64, skip: usize) -> Option<usize> {
        let (bx, by) = (
            (x / self.cell).floor() as i64,
            (y / self.cell).floor() as i64,
        );
        let nb = (radius / self.cell).ceil() as i64;
        let mut best: Option<(f64, usize)> = None;
        for gy in by - nb..=by + nb {
            for gx in bx - nb..=bx + nb {
                if let Some(v) = self.bins.get(&(gx, gy)) {
                    for &k in v {
                        if k == skip {
                            continue;
                        }
                        let d = (c[k].x - x).hypot(c[k].y - y);
                        if d <= radius && best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, k));
                        }
                    }
                }
            }
        }
        best.map(|(_, k)| k)
    }
}

/// Grow the largest lattice from `cands`. `tolerance` is the search radius as a fraction of the
/// local lattice vector length (0.3 is a good value); `seeds` how many seeds to try.
pub fn grow(cands: &[Candidate], tolerance: f64, seeds: usize) -> Lattice {
    if cands.len() < 4 {
        return Lattice::default();
    }
    // Typical spacing: median nearest-neighbour distance of the candidates.
    let mut nn: Vec<f64> = Vec::with_capacity(cands.len());
    let (minx, maxx) = cands
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, c| {
            (a.0.min(c.x), a.1.max(c.x))
        });
    let (miny, maxy) = cands
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, c| {
            (a.0.min(c.y), a.1.max(c.y))
        });
    let extent = (maxx - minx).max(maxy - miny).max(1.0);
    // Only the strongest 40 % vote: clutter (marker rims, border junctions) is weaker and denser.
    let mut by_strength: Vec<usize> = (0..cands.len()).collect();
    by_strength.sort_by(|&a, &b| cands[b].strength.total_cmp(&cands[a].strength));
    by_strength.truncate((cands.len() * 2 / 5).max(4));
    let strong: Vec<Candidate> = by_strength.iter().map(|&k| cands[k]).collect();
    let coarse = Grid::new(&strong, extent / (strong.len() as f64).sqrt().max(1.0));
    for (k, c) in strong.iter().enumerate() {
        if let Some(m) = coarse.nearest(&strong, c.x, c.y, extent, k) {
            nn.push((strong[m].x - c.x).hypot(strong[m].y - c.y));
        }
    }
    nn.sort_by(|a, b| a.total_cmp(b));
    let d0 = nn[nn.len() / 2].max(1e-6);
    let grid = Grid::new(cands, d0);

    // Seed order: strongest first, among those near the candidates' centroid.
    let (cx, cy) = (
        cands.iter().map(|c| c.x).sum::<f64>() / cands.len() as f64,
        cands.iter().map(|c| c.y).sum::<f64>() / cands.len() as f64,
    );
    // A good seed has no clutter closer than a lattice step (clutter clusters round marker dots).
    let mut order: Vec<usize> = (0..cands.len())
        .filter(|&k| {
            grid.nearest(cands, cands[k].x, cands[k].y, 0.75 * d0, k)
                .is_none()
        })
        .collect();
    order.sort_by(|&a, &b| {
        let da = (cands[a].x - cx).hypot(cands[a].y - cy);
        let db = (cands[b].x - cx).hypot(cands[b].y - cy);
        da.total_cmp(&db)
    });
    order.truncate((order.len() / 4).max(seeds * 3).min(order.len()));
    order.sort_by(|&a, &b| cands[b].strength.total_cmp(&cands[a].strength));

    let mut best = Lattice::default();
    for &seed in order.iter().take(seeds) {
        if let Some(l) = grow_from(cands, &grid, seed, d0, tolerance) {
            if l.nodes.len() > best.nodes.len() {
                best = l;
            }
        }
    }
    best
}

fn grow_from(cands: &[Candidate], grid: &Grid, seed: usize, d0: f64, tol: f64) -> Option<Lattice> {
    let s = cands[seed];
    // Neighbours of the seed within [0.5, 1.6] d0, nearest first.
    let mut nbrs: Vec<(f64, f64, f64)> = Vec::new();
    let r = 1.5 * d0;
    for (k, c) in cands.iter().enumerate() {
        if k == seed {
            continue;
        }
        let (dx, dy) = (c.x - s.x, c.y - s.y);
        let d = dx.hypot(dy);
        if d >= 0.75 * d0 && d <= r {
            nbrs.push((d, dx, dy));
        }
    }
    nbrs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let &(d1, ax, ay) = nbrs.first()?;
    let (bx, by) = nbrs.iter().skip(1).find_map(|&(d, dx, dy)| {
        let cos = (dx * ax + dy * ay) / (d * d1);
        (cos.abs() < 0.5).then_some((dx, dy))
    })?;
    // Make (a, b) a consistent orientation is not needed: markers decide later.
    let mut at: HashMap<(i32, i32), usize> = HashMap::new();
    let mut used: HashMap<usize, (i32, i32)> = HashMap::new();
    // Per node: local vectors along i and j.
    let mut vecs: HashMap<(i32, i32), [(f64, f64); 2]> = HashMap::new();
    at.insert((0, 0), seed);
    used.insert(seed, (0, 0));
    vecs.insert((0, 0), [(ax, ay), (bx, by)]);
    let mut queue = VecDeque::from([(0i32, 0i32)]);
    while let Some((i, j)) = queue.pop_front() {
        let p = cands[at[&(i, j)]];
        let v = vecs[&(i, j)];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let key = (i + di, j + dj);
            if at.contains_key(&key) {
                continue;
            }
            // Local step: prefer the continuation of an existing step on the other side.
            let back = (i - di, j - dj);
            let step = match at.get(&back) {
                Some(&kb) => (p.x - cands[kb].x, p.y - cands[kb].y),
                None => {
                    let e = if di != 0 { v[0] } else { v[1] };
                    let sgn = (di + dj) as f64;
                    (sgn * e.0, sgn * e.1)
                }
            };
            let len = step.0.hypot(step.1);
            let (px, py) = (p.x + step.0, p.y + step.1);
            if let Some(k) = grid.nearest(cands, px, py, tol * len, usize::MAX) {
                if used.contains_key(&k) {
                    continue;
                }
                let q = cands[k];
                let mut nv = v;
                let d = (
                    (q.x - p.x) * (di + dj) as f64,
                    (q.y - p.y) * (di + dj) as f64,
                );
                if di != 0 {
                    nv[0] = d;
                } else {
                    nv[1] = d;
                }
                at.insert(key, k);
                used.insert(k, key);
                vecs.insert(key, nv);
                queue.push_back(key);
            }
        }
    }
    let mini = at.keys().map(|k| k.0).min()?;
    let minj = at.keys().map(|k| k.1).min()?;
    let mut nodes: Vec<Node> = at
        .iter()
        .map(|(&(i, j), &k)| Node {
            i: i - mini,
            j: j - minj,
            x: cands[k].x,
            y: cands[k].y,
        })
        .collect();
    nodes.sort_by_key(|n| (n.j, n.i));
    let map: HashMap<(i32, i32), (f64, f64)> =
        nodes.iter().map(|n| ((n.i, n.j), (n.x, n.y))).collect();
    let mut d: Vec<f64> = Vec::new();
    for n in &nodes {
        for key in [(n.i + 1, n.j), (n.i, n.j + 1)] {
            if let Some(&(x, y)) = map.get(&key) {
                d.push((x - n.x).hypot(y - n.y));
            }
        }
    }
    d.sort_by(|a, b| a.total_cmp(b));
    let spacing_px = d.get(d.len() / 2).copied().unwrap_or(d0);
    Some(Lattice { nodes, spacing_px })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grows_a_perspective_grid_and_rejects_clutter() {
        let mut c = Vec::new();
        for j in 0..6 {
            for i in 0..9 {
                let (u, v) = (i as f64, j as f64);
                let w = 1.0 + 0.03 * u + 0.02 * v;
                c.push(Candidate {
                    x: (100.0 + 40.0 * u + 5.0 * v) / w,
                    y: (50.0 - 3.0 * u + 38.0 * v) / w,
                    strength: 1.0,
                });
            }
        }
        // Clutter: points halfway between nodes and far away.
        c.push(Candidate {
            x: 120.0,
            y: 69.0,
            strength: 5.0,
        });
        c.push(Candidate {
            x: 900.0,
            y: 900.0,
            strength: 5.0,
        });
        let l = grow(&c, 0.3, 5);
        assert_eq!(l.nodes.len(), 54);
        let (ni, nj) = l.extent();
        assert!((ni, nj) == (9, 6) || (ni, nj) == (6, 9), "{ni} {nj}");
    }
}
