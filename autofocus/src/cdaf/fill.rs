//! The edge-aware fill of unconfident superpixels: a harmonic (least-squares) interpolation over
//! the region-adjacency graph with joint-bilateral edge weights from a guide image.
//!
//! Each pair of touching regions `(l, m)` is joined by the weight
//! `w = b_lm (exp(-(dI / sigma)^2 / 2) + eps) exp(-(dist / s)^2 / 2)`: `b_lm` the shared boundary
//! (pixel edges), `dI = |mu_l - mu_m| / ((mu_l + mu_m) / 2)` the relative difference of the
//! regions' mean guide intensities (relative, so a brightness scale or a smooth fall-off does not
//! change it), `dist` the centroid distance and `s` the mean superpixel spacing
//! `sqrt(pixels / regions)`; `eps` = 1e-3 keeps the graph connected across strong edges. The
//! confident regions keep their values; the others minimise `sum w (d_l - d_m)^2`, i.e. each is
//! the weighted mean of its neighbours (Gauss-Seidel from the median fill,
//! [`super::fill_low_confidence_adjacent`]). A filled value is therefore a convex combination of
//! confident values: never outside their range, and across an intensity edge the fill comes
//! mostly from the side that looks like the region.

use super::labels::fill_low_confidence_adjacent;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use std::collections::HashMap;

/// Floor of the intensity affinity, so that no region is cut off from the confident ones.
const AFFINITY_FLOOR: f64 = 1e-3;

/// Weighted region-adjacency graph: `edges[l]` lists `(neighbour, weight)`.
pub type RegionGraph = Vec<Vec<(u32, f64)>>;

/// The joint-bilateral region graph of `seg` guided by `guide` (same size), with relative
/// intensity scale `sigma_rel` (module docs). One pass over the pixels.
pub fn bilateral_graph(seg: &Segmentation, guide: &GreyImage, sigma_rel: f64) -> RegionGraph {
    let (w, h) = (seg.width, seg.height);
    let n = seg.n_labels;
    let mut sum = vec![(0.0f64, 0.0f64, 0.0f64, 0usize); n];
    let mut boundary: HashMap<(u32, u32), u32> = HashMap::new();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let l = seg.labels[i];
            let e = &mut sum[l as usize];
            e.0 += guide.data[i] as f64;
            e.1 += x as f64;
            e.2 += y as f64;
            e.3 += 1;
            for j in [(x + 1 < w).then(|| i + 1), (y + 1 < h).then(|| i + w)]
                .into_iter()
                .flatten()
            {
                let m = seg.labels[j];
                if m != l {
                    *boundary.entry((l.min(m), l.max(m))).or_insert(0) += 1;
                }
            }
        }
    }
    let stat = |l: usize| {
        let (s, sx, sy, c) = sum[l];
        let c = c.max(1) as f64;
        (s / c, sx / c, sy / c)
    };
    let spacing = ((w * h) as f64 / n.max(1) as f64).sqrt().max(1.0);
    let sigma = sigma_rel.max(1e-12);
    let mut edges: RegionGraph = vec![Vec::new(); n];
    let mut pairs: Vec<_> = boundary.into_iter().collect();
    pairs.sort_unstable();
    for ((l, m), b) in pairs {
        let (mu_l, xl, yl) = stat(l as usize);
        let (mu_m, xm, ym) = stat(m as usize);
        let d_i = (mu_l - mu_m).abs() / (0.5 * (mu_l + mu_m)).abs().max(1e-6);
        let dist2 = ((xl - xm).powi(2) + (yl - ym).powi(2)) / (spacing * spacing);
        let wt = b as f64
            * ((-0.5 * (d_i / sigma).powi(2)).exp() + AFFINITY_FLOOR)
            * (-0.5 * dist2).exp();
        edges[l as usize].push((m, wt));
        edges[m as usize].push((l, wt));
    }
    edges
}

/// Values of the regions not `known` as the weighted means of their neighbours (harmonic
/// interpolation with the known ones fixed), by Gauss-Seidel sweeps from the median fill until
/// no value moves by more than 1e-6 (at most 1000 sweeps). Regions no known one reaches keep
/// their value; with nothing known the values are returned unchanged.
pub fn fill_harmonic(graph: &RegionGraph, values: &[f64], known: &[bool]) -> Vec<f64> {
    if !known.iter().any(|&k| k) {
        return values.to_vec();
    }
    let adj: Vec<Vec<u32>> = graph
        .iter()
        .map(|e| e.iter().map(|&(m, _)| m).collect())
        .collect();
    let conf: Vec<f64> = known.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    let mut d = fill_low_confidence_adjacent(&adj, values, &conf, 0.5);
    let free: Vec<usize> = (0..graph.len())
        .filter(|&l| !known[l] && !graph[l].is_empty())
        .collect();
    for _ in 0..1000 {
        let mut moved = 0.0f64;
        for &l in &free {
            let (mut s, mut ws) = (0.0, 0.0);
            for &(m, wt) in &graph[l] {
                s += wt * d[m as usize];
                ws += wt;
            }
            if ws > 0.0 {
                let v = s / ws;
                moved = moved.max((v - d[l]).abs());
                d[l] = v;
            }
        }
        if moved <= 1e-6 {
            break;
        }
    }
    d
}

/// The edge-aware fill of `values` (per label of `seg`): labels with `conf < threshold` take
/// [`fill_harmonic`] over [`bilateral_graph`]`(seg, guide, sigma_rel)`. Returns the values and
/// which labels were filled (none when no label is confident: the values are then returned
/// unchanged).
pub fn fill_edge_aware(
    seg: &Segmentation,
    guide: &GreyImage,
    values: &[f64],
    conf: &[f64],
    threshold: f64,
    sigma_rel: f64,
) -> (Vec<f64>, Vec<bool>) {
    let known: Vec<bool> = conf.iter().map(|&c| c >= threshold).collect();
    if !known.iter().any(|&k| k) {
        return (values.to_vec(), vec![false; values.len()]);
    }
    let graph = bilateral_graph(seg, guide, sigma_rel);
    let filled = known.iter().map(|&k| !k).collect();
    (fill_harmonic(&graph, values, &known), filled)
}
