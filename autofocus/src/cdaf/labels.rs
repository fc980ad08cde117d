//! Per-superpixel state: focus maps painted from labels, label means and modes, the
//! re-segmentation rule ([`split_by_state`]), the low-confidence fill, and the box blur that sets
//! the measure's scale.

use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use std::collections::HashMap;

/// Box blur of radius `r` (window `2r + 1`), separable running sums, replicated borders.
pub fn box_blur(img: &GreyImage, r: usize) -> GreyImage {
    if r == 0 {
        return img.clone();
    }
    let (w, h) = img.size();
    let pass = |src: &[f32], n: usize, stride: usize, count: usize, step: usize| -> Vec<f32> {
        // Blur `count` lines of length `n`; element j of line i is src[i * step + j * stride].
        let mut out = vec![0.0f32; src.len()];
        let norm = 1.0 / (2 * r + 1) as f32;
        for i in 0..count {
            let at = |j: i64| src[i * step + (j.clamp(0, n as i64 - 1) as usize) * stride];
            let mut acc: f32 = (-(r as i64)..=r as i64).map(at).sum();
            for j in 0..n {
                out[i * step + j * stride] = acc * norm;
                acc += at(j as i64 + r as i64 + 1) - at(j as i64 - r as i64);
            }
        }
        out
    };
    let rows = pass(&img.data, w, 1, h, w);
    let cols = pass(&rows, h, w, w, 1);
    GreyImage {
        width: w,
        height: h,
        data: cols,
    }
}

/// A focus map painting each label's focus.
pub fn focus_map(seg: &Segmentation, focus: &[f64]) -> GreyImage {
    let f32s: Vec<f32> = focus.iter().map(|&f| f as f32).collect();
    GreyImage {
        width: seg.width,
        height: seg.height,
        data: seg.paint(&f32s),
    }
}

/// [`focus_map`] of any per-label value.
pub(super) fn paint(seg: &Segmentation, v: &[f64]) -> GreyImage {
    focus_map(seg, v)
}

/// Mean of `v` over each label (0 for an empty label).
pub(super) fn mean_per_label(seg: &Segmentation, v: &[f32]) -> Vec<f64> {
    let mut s = vec![(0.0f64, 0usize); seg.n_labels];
    for (&l, &x) in seg.labels.iter().zip(v) {
        s[l as usize].0 += x as f64;
        s[l as usize].1 += 1;
    }
    s.iter().map(|&(a, n)| a / n.max(1) as f64).collect()
}

/// Most common value of `v` over each label (values compared after rounding to `1/scale`;
/// ties go to the smaller value).
pub fn mode_per_label(seg: &Segmentation, v: &[f64], scale: f64) -> Vec<f64> {
    let mut counts: Vec<HashMap<i64, usize>> = vec![HashMap::new(); seg.n_labels];
    for (&l, &x) in seg.labels.iter().zip(v) {
        *counts[l as usize]
            .entry((x * scale).round() as i64)
            .or_insert(0) += 1;
    }
    counts
        .iter()
        .map(|c| {
            let (k, _) = c
                .iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
                .map(|(k, n)| (*k, *n))
                .unwrap_or((0, 0));
            k as f64 / scale
        })
        .collect()
}

/// Re-label `seg` by the current per-pixel focus `v`: within each label, the pixels sharing a
/// focus value (compared after rounding to `1/scale`) form a label of their own when they are at
/// least `min_frac` of the label and at least 16 px; the rest take the label's most common value
/// ([`mode_per_label`]). Returns the new segmentation (labels compacted in raster order; a
/// label need not be connected) and each label's focus. `min_frac > 1` reproduces
/// [`mode_per_label`] on the unchanged labels.
pub fn split_by_state(
    seg: &Segmentation,
    v: &[f64],
    scale: f64,
    min_frac: f64,
) -> (Segmentation, Vec<f64>) {
    let mode = mode_per_label(seg, v, scale);
    if min_frac > 1.0 {
        return (seg.clone(), mode);
    }
    let sizes = seg.sizes();
    let mut counts: HashMap<(u32, i64), usize> = HashMap::new();
    for (&l, &x) in seg.labels.iter().zip(v) {
        *counts.entry((l, (x * scale).round() as i64)).or_insert(0) += 1;
    }
    let key_of = |l: u32, x: f64| -> (u32, i64) {
        let k = (x * scale).round() as i64;
        let n = counts[&(l, k)];
        if n >= 16 && n as f64 >= min_frac * sizes[l as usize] as f64 {
            (l, k)
        } else {
            (l, (mode[l as usize] * scale).round() as i64)
        }
    };
    let mut ids: HashMap<(u32, i64), u32> = HashMap::new();
    let mut focus = Vec::new();
    let labels: Vec<u32> = seg
        .labels
        .iter()
        .zip(v)
        .map(|(&l, &x)| {
            let key = key_of(l, x);
            *ids.entry(key).or_insert_with(|| {
                focus.push(key.1 as f64 / scale);
                (focus.len() - 1) as u32
            })
        })
        .collect();
    let n_labels = focus.len();
    (
        Segmentation {
            width: seg.width,
            height: seg.height,
            labels,
            n_labels,
        },
        focus,
    )
}

/// Replace the depth of labels with `conf < threshold` by the median depth of their confident
/// (or already filled) neighbours, in rounds outwards from the confident ones.
pub fn fill_low_confidence(
    seg: &Segmentation,
    depth: &[f64],
    conf: &[f64],
    threshold: f64,
) -> Vec<f64> {
    if !conf.iter().any(|&c| c >= threshold) {
        return depth.to_vec();
    }
    fill_low_confidence_adjacent(&seg.adjacency(), depth, conf, threshold)
}

/// [`fill_low_confidence`] on a precomputed [`Segmentation::adjacency`] (`adj[l]`: the labels
/// next to `l`).
pub fn fill_low_confidence_adjacent(
    adj: &[Vec<u32>],
    depth: &[f64],
    conf: &[f64],
    threshold: f64,
) -> Vec<f64> {
    let mut d = depth.to_vec();
    let mut known: Vec<bool> = conf.iter().map(|&c| c >= threshold).collect();
    if !known.iter().any(|&k| k) {
        return d;
    }
    loop {
        let mut updates = Vec::new();
        for l in 0..adj.len() {
            if known[l] {
                continue;
            }
            let mut v: Vec<f64> = adj[l]
                .iter()
                .filter(|&&q| known[q as usize])
                .map(|&q| d[q as usize])
                .collect();
            if v.is_empty() {
                continue;
            }
            v.sort_by(|a, b| a.total_cmp(b));
            updates.push((l, v[(v.len() - 1) / 2]));
        }
        if updates.is_empty() {
            break;
        }
        for (l, v) in updates {
            d[l] = v;
            known[l] = true;
        }
    }
    d
}
