//! Mean brightness per region.

use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Mean of `image` over each label.
///
/// Row blocks in parallel, each summing its label runs (f64 lanes per run, no store-to-load
/// chain through the per-label sums), the block sums then added: the same means
/// as one sequential pass up to the f64 rounding of the sums (tested). `image` has the labels'
/// size (panics otherwise).
pub fn mean_per_region(seg: &Segmentation, image: &GreyImage) -> Vec<f64> {
    let [m] = means_of(seg, [image]);
    m
}

/// [`mean_per_region`] of two images in one pass over the labels (the runs are found once).
pub fn means_per_region(seg: &Segmentation, a: &GreyImage, b: &GreyImage) -> (Vec<f64>, Vec<f64>) {
    let [ma, mb] = means_of(seg, [a, b]);
    (ma, mb)
}

/// The means of `K` images over each label (see [`mean_per_region`]). Every image has the
/// labels' size (panics otherwise).
fn means_of<const K: usize>(seg: &Segmentation, images: [&GreyImage; K]) -> [Vec<f64>; K] {
    use rayon::prelude::*;
    assert!(
        images.iter().all(|i| i.data.len() == seg.labels.len()),
        "region means: an image of another size than the labels"
    );
    let n = seg.n_labels;
    let block = seg.width.max(1) * 32;
    let zero = || {
        (
            std::array::from_fn::<_, K, _>(|_| vec![0.0f64; n]),
            vec![0usize; n],
        )
    };
    let (s, c) = seg
        .labels
        .par_chunks(block)
        .enumerate()
        .fold(zero, |(mut s, mut c), (b, labs)| {
            let base = b * block;
            crate::superpixel::for_runs(labs, |l, i0, i1| {
                for (sk, img) in s.iter_mut().zip(&images) {
                    sk[l] += crate::image::sum_lanes(&img.data[base + i0..base + i1]);
                }
                c[l] += i1 - i0;
            });
            (s, c)
        })
        .reduce(zero, |mut x, y| {
            for (a, b) in x.0.iter_mut().zip(&y.0) {
                a.iter_mut().zip(b).for_each(|(p, q)| *p += q);
            }
            x.1.iter_mut().zip(&y.1).for_each(|(p, q)| *p += q);
            x
        });
    s.map(|sk| {
        sk.iter()
            .zip(&c)
            .map(|(v, &k)| v / k.max(1) as f64)
            .collect()
    })
}

/// [`mean_per_region`] in one sequential pass over the pixels (the slow twin).
pub fn mean_per_region_naive(seg: &Segmentation, image: &GreyImage) -> Vec<f64> {
    let mut s = vec![(0.0f64, 0usize); seg.n_labels];
    for (&l, &v) in seg.labels.iter().zip(&image.data) {
        s[l as usize].0 += v as f64;
        s[l as usize].1 += 1;
    }
    s.into_iter().map(|(a, n)| a / n.max(1) as f64).collect()
}
