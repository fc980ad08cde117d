//! The three marker dots that fix the board's orientation.
//!
//! The pattern carries three dots in the centres of three squares forming an L: the corner square
//! has the opposite colour to the two arm squares (in the prototype's pattern: a white dot on a
//! grey square with grey dots on white squares above and to the right of it). Colours may be
//! inverted in a photograph (the SLM is a phase modulator seen through polarisers), so the test is
//! relative: a cell holds a dot when its centre differs from its own body towards the colour of
//! the neighbouring squares by more than `min_contrast` of the typical square-to-square contrast;
//! the *odd* dot is the one whose square has the other colour than the other two.
//!
//! Cells are sampled through the bilinear map of their four lattice corners (so perspective is
//! followed), in unit cell coordinates `(s, t)` in `[0, 1]^2`: the centre within radius 0.1, the
//! body on a ring of radius 0.3..0.38 (the dots' radius is about 0.2 of a square).
//!
//! The result is a [`MarkerFrame`]: the odd cell and its two arms, ordered so that the image
//! cross product `arm0 x arm1` is positive. Comparing frames of two images tells whether the view
//! is mirrored (a homography of negative determinant in the board plane), up to the L's own
//! diagonal symmetry, which the board's extent resolves (see `super::register`).

use super::gray::GrayF32;
use super::lattice::Lattice;
use std::collections::HashMap;

/// Orientation frame found from the markers: lattice cell of the odd dot (the index of its
/// top-left corner) and the two unit lattice steps to the other dots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MarkerFrame {
    pub odd_cell: (i32, i32),
    pub arms: [(i32, i32); 2],
}

/// What the dot search saw (for error messages and the CLI).
#[derive(Debug, Clone, PartialEq)]
pub struct DotReport {
    /// Cells holding a dot, with the dot contrast relative to the square contrast (signed).
    pub dots: Vec<((i32, i32), f64)>,
    /// Cells examined.
    pub cells: usize,
}

/// Marker-dot detector settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DotDetector {
    /// Minimum |centre - body| as a fraction of the median square-to-square contrast.
    pub min_contrast: f64,
}

impl Default for DotDetector {
    fn default() -> Self {
        Self { min_contrast: 0.35 }
    }
}

fn cell_point(c: &[(f64, f64); 4], s: f64, t: f64) -> (f64, f64) {
    // c = [(i,j), (i+1,j), (i,j+1), (i+1,j+1)]
    let x = (1.0 - s) * (1.0 - t) * c[0].0
        + s * (1.0 - t) * c[1].0
        + (1.0 - s) * t * c[2].0
        + s * t * c[3].0;
    let y = (1.0 - s) * (1.0 - t) * c[0].1
        + s * (1.0 - t) * c[1].1
        + (1.0 - s) * t * c[2].1
        + s * t * c[3].1;
    (x, y)
}

fn mean_at(img: &GrayF32, c: &[(f64, f64); 4], pts: &[(f64, f64)]) -> f64 {
    pts.iter()
        .map(|&(s, t)| {
            let (x, y) = cell_point(c, s, t);
            img.bilinear(x, y) as f64
        })
        .sum::<f64>()
        / pts.len() as f64
}

impl DotDetector {
    /// Look for dots in every complete cell of `lattice` on `img`. Returns the frame when exactly
    /// the L of three dots is found, and in any case what was seen.
    pub fn find(&self, img: &GrayF32, lattice: &Lattice) -> (Option<MarkerFrame>, DotReport) {
        let map = lattice.index_map();
        let mut centre_pts = vec![(0.5, 0.5)];
        let mut ring_pts = Vec::new();
        for k in 0..16 {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            centre_pts.push((0.5 + 0.07 * a.cos(), 0.5 + 0.07 * a.sin()));
            for r in [0.3, 0.34, 0.38] {
                ring_pts.push((0.5 + r * a.cos(), 0.5 + r * a.sin()));
            }
        }
        let mut body: HashMap<(i32, i32), f64> = HashMap::new();
        let mut centre: HashMap<(i32, i32), f64> = HashMap::new();
        for n in &lattice.nodes {
            let (i, j) = (n.i, n.j);
            let cs = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)];
            if let [Some(a), Some(b), Some(c), Some(d)] = cs.map(|k| map.get(&k).copied()) {
                let corners = [a, b, c, d];
                body.insert((i, j), mean_at(img, &corners, &ring_pts));
                centre.insert((i, j), mean_at(img, &corners, &centre_pts));
            }
        }
        let mut diffs: Vec<f64> = body
            .iter()
            .filter_map(|(&(i, j), &b)| body.get(&(i + 1, j)).map(|&o| (b - o).abs()))
            .collect();
        diffs.sort_by(|a, b| a.total_cmp(b));
        let scale = diffs.get(diffs.len() / 2).copied().unwrap_or(0.0);
        let mut report = DotReport {
            dots: Vec::new(),
            cells: body.len(),
        };
        if scale <= 0.0 {
            return (None, report);
        }
        // Polarity of each cell: + if brighter than its edge neighbours.
        let polarity = |k: (i32, i32)| -> Option<f64> {
            let b = body[&k];
            let nb: Vec<f64> = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                .iter()
                .filter_map(|d| body.get(&(k.0 + d.0, k.1 + d.1)).copied())
                .collect();
            if nb.is_empty() {
                None
            } else {
                Some((b - nb.iter().sum::<f64>() / nb.len() as f64).signum())
            }
        };
        let mut dots: Vec<((i32, i32), f64, f64)> = Vec::new();
        for (&k, &b) in &body {
            let c = (centre[&k] - b) / scale;
            if let Some(p) = polarity(k) {
                if c.abs() > self.min_contrast && c.signum() == -p {
                    dots.push((k, c, p));
                }
            }
        }
        dots.sort_by_key(|d| d.0);
        report.dots = dots.iter().map(|d| (d.0, d.1)).collect();
        if dots.len() != 3 {
            return (None, report);
        }
        let pos = dots.iter().filter(|d| d.2 > 0.0).count();
        let odd_pol = if pos == 1 {
            1.0
        } else if pos == 2 {
            -1.0
        } else {
            return (None, report);
        };
        let odd = dots.iter().find(|d| d.2 == odd_pol).unwrap().0;
        let others: Vec<(i32, i32)> = dots
            .iter()
            .filter(|d| d.2 != odd_pol)
            .map(|d| d.0)
            .collect();
        let a0 = (others[0].0 - odd.0, others[0].1 - odd.1);
        let a1 = (others[1].0 - odd.0, others[1].1 - odd.1);
        let unit = |a: (i32, i32)| a.0.abs() + a.1.abs() == 1;
        if !unit(a0) || !unit(a1) || a0.0 * a1.0 + a0.1 * a1.1 != 0 {
            return (None, report);
        }
        // Order the arms by the image cross product.
        let centre_of = |k: (i32, i32)| -> (f64, f64) {
            let cs = [
                (k.0, k.1),
                (k.0 + 1, k.1),
                (k.0, k.1 + 1),
                (k.0 + 1, k.1 + 1),
            ];
            let c = cs.map(|q| map[&q]);
            cell_point(&c, 0.5, 0.5)
        };
        let o = centre_of(odd);
        let p0 = centre_of(others[0]);
        let p1 = centre_of(others[1]);
        let cross = (p0.0 - o.0) * (p1.1 - o.1) - (p0.1 - o.1) * (p1.0 - o.0);
        let arms = if cross > 0.0 { [a0, a1] } else { [a1, a0] };
        (
            Some(MarkerFrame {
                odd_cell: odd,
                arms,
            }),
            report,
        )
    }
}

impl MarkerFrame {
    /// Board coordinates of lattice corner `(i, j)` in this frame, doubled so they are integers:
    /// `2 * (c . arm0, c . arm1)` with `c` the offset from the odd cell's centre. With `swap`, the
    /// arms are exchanged (the mirrored hypothesis).
    pub fn board_key(&self, i: i32, j: i32, swap: bool) -> (i32, i32) {
        let cx = 2 * (i - self.odd_cell.0) - 1;
        let cy = 2 * (j - self.odd_cell.1) - 1;
        let [a, b] = if swap {
            [self.arms[1], self.arms[0]]
        } else {
            self.arms
        };
        (cx * a.0 + cy * a.1, cx * b.0 + cy * b.1)
    }
}
