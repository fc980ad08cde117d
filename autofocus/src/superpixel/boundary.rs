//! Boundary recall: the fraction of ground-truth boundary pixels that lie within `tolerance_px`
//! (Chebyshev distance) of a superpixel boundary. A pixel is on a segmentation boundary when its
//! right or lower neighbour has another label (both pixels of the pair are marked).

use super::Segmentation;

/// Mask of segmentation boundary pixels.
pub fn boundary_mask(seg: &Segmentation) -> Vec<bool> {
    let (w, h) = (seg.width, seg.height);
    let mut m = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let l = seg.labels[y * w + x];
            if x + 1 < w && seg.labels[y * w + x + 1] != l {
                m[y * w + x] = true;
                m[y * w + x + 1] = true;
            }
            if y + 1 < h && seg.labels[(y + 1) * w + x] != l {
                m[y * w + x] = true;
                m[(y + 1) * w + x] = true;
            }
        }
    }
    m
}

/// Boundary recall of `seg` against `truth` (true = boundary), with a separable dilation.
///
/// Returns `None` when `truth` has no boundary pixel. Panics if sizes differ.
pub fn boundary_recall(seg: &Segmentation, truth: &[bool], tolerance_px: usize) -> Option<f64> {
    let (w, h) = (seg.width, seg.height);
    assert_eq!(truth.len(), w * h, "truth mask size");
    let b = boundary_mask(seg);
    let t = tolerance_px;
    // Dilate along rows, then columns.
    let mut rows = vec![false; w * h];
    for y in 0..h {
        // Running count of boundary pixels in [x - t, x + t].
        let r = &b[y * w..(y + 1) * w];
        let mut count: usize = r[..t.min(w)].iter().map(|&v| v as usize).sum();
        for x in 0..w {
            if x + t < w {
                count += r[x + t] as usize;
            }
            if x > t {
                count -= r[x - t - 1] as usize;
            }
            rows[y * w + x] = count > 0;
        }
    }
    let mut dil = vec![false; w * h];
    for x in 0..w {
        let mut count = 0usize;
        for y in 0..(t.min(h)) {
            count += rows[y * w + x] as usize;
        }
        for y in 0..h {
            if y + t < h {
                count += rows[(y + t) * w + x] as usize;
            }
            if y > t {
                count -= rows[(y - t - 1) * w + x] as usize;
            }
            dil[y * w + x] = count > 0;
        }
    }
    let total = truth.iter().filter(|&&v| v).count();
    if total == 0 {
        return None;
    }
    let hit = truth.iter().zip(&dil).filter(|(&t, &d)| t && d).count();
    Some(hit as f64 / total as f64)
}

/// Brute-force twin of [`boundary_recall`]: searches the window of every truth pixel.
pub fn boundary_recall_naive(
    seg: &Segmentation,
    truth: &[bool],
    tolerance_px: usize,
) -> Option<f64> {
    let (w, h) = (seg.width, seg.height);
    let b = boundary_mask(seg);
    let t = tolerance_px as i64;
    let (mut total, mut hit) = (0usize, 0usize);
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            if !truth[(y * w as i64 + x) as usize] {
                continue;
            }
            total += 1;
            let mut found = false;
            for yy in (y - t).max(0)..=(y + t).min(h as i64 - 1) {
                for xx in (x - t).max(0)..=(x + t).min(w as i64 - 1) {
                    found |= b[(yy * w as i64 + xx) as usize];
                }
            }
            hit += found as usize;
        }
    }
    (total > 0).then(|| hit as f64 / total as f64)
}

/// Ground-truth boundaries of a label-like map: pixels where `map` jumps by more than
/// `threshold` to the right or lower neighbour (both pixels marked).
pub fn jumps(map: &[f32], width: usize, height: usize, threshold: f32) -> Vec<bool> {
    let mut m = vec![false; width * height];
    for y in 0..height {
        for x in 0..width {
            let v = map[y * width + x];
            if x + 1 < width && (map[y * width + x + 1] - v).abs() > threshold {
                m[y * width + x] = true;
                m[y * width + x + 1] = true;
            }
            if y + 1 < height && (map[(y + 1) * width + x] - v).abs() > threshold {
                m[y * width + x] = true;
                m[(y + 1) * width + x] = true;
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn fast_recall_equals_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (w, h) = (37, 29);
        for t in 0..4 {
            let labels: Vec<u32> = (0..w * h)
                .map(|i| ((i % w) / 7 + (i / w) / 5 * 10 + rng.gen_range(0..2)) as u32)
                .collect();
            let seg = Segmentation::compact(labels, w, h);
            let truth: Vec<bool> = (0..w * h).map(|_| rng.gen_bool(0.1)).collect();
            let a = boundary_recall(&seg, &truth, t).unwrap();
            let b = boundary_recall_naive(&seg, &truth, t).unwrap();
            assert!((a - b).abs() < 1e-12, "t={t}: {a} vs {b}");
        }
    }
}
