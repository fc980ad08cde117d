//! Focus seams per row, and the support floor they set on a shift's pixel count.

use crate::image::GreyImage;

/// The seams of every row of a focus map: each `x` in `1..w` with `|f[x] - f[x - 1]| > step`;
/// row `y`'s are `cuts[start[y]..start[y + 1]]`, increasing.
pub(crate) struct RowSeams {
    cuts: Vec<u32>,
    start: Vec<usize>,
}

impl RowSeams {
    /// The seams of `focus` (rows in parallel blocks).
    pub(crate) fn of(focus: &GreyImage, step: f32) -> Self {
        use rayon::prelude::*;
        let (w, h) = focus.size();
        let block = 64usize;
        let parts: Vec<(Vec<u32>, Vec<usize>)> = focus.data[..w * h]
            .par_chunks((w * block).max(1))
            .map(|blk| {
                let (mut cuts, mut start) = (Vec::new(), Vec::with_capacity(block));
                for row in blk.chunks(w.max(1)) {
                    start.push(cuts.len());
                    for (x, pair) in row.windows(2).enumerate() {
                        if (pair[1] - pair[0]).abs() > step {
                            cuts.push(x as u32 + 1);
                        }
                    }
                }
                (cuts, start)
            })
            .collect();
        let mut cuts = Vec::new();
        let mut start = Vec::with_capacity(h + 1);
        for (c, st) in parts {
            let base = cuts.len();
            start.extend(st.iter().map(|s| s + base));
            cuts.extend_from_slice(&c);
        }
        start.push(cuts.len());
        Self { cuts, start }
    }

    /// Row `y`'s seams.
    pub(crate) fn row(&self, y: usize) -> &[u32] {
        &self.cuts[self.start[y]..self.start[y + 1]]
    }

    /// No seam anywhere.
    pub(crate) fn is_empty(&self) -> bool {
        self.cuts.is_empty()
    }
}

/// Zeroes every (region, shift) count below `min_share` of the count the image borders alone
/// leave (`img`, same layout), so that shift reads as not evaluated.
pub(crate) fn drop_thin_support(cnt: &mut [u32], img: &[u32], min_share: f64) {
    for (c, &i) in cnt.iter_mut().zip(img) {
        if (*c as f64) < min_share * i as f64 {
            *c = 0;
        }
    }
}
