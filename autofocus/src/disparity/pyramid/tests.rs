use super::super::tests::{grid, shifted_pair};
use super::super::{RowSeams, SPAN_OFFSETS};
#[cfg(target_arch = "x86_64")]
use super::costs::{rows_costs_avx2, rows_costs_avx512};
use super::costs::{rows_costs_portable, window_costs};
use super::level::Level;
use super::search::SearchLevel;
use crate::image::GreyImage;
use std::borrow::Cow;

#[test]
fn a_slid_window_holds_the_costs_a_fresh_window_computes_and_a_walk_joins_a_finished_one() {
    // Re-centring slides the window and evaluates only the shifts beyond its old edge.
    // Regions shifted by up to +-14 px, searched from 0 with +-3 windows (so most slide up
    // to 4 times, either way): the costs the search ends with against one fresh pass at
    // its final centres, with and without seams, and the walk reaching each true shift (a
    // texture of 80-px period along x: one basin 40 px wide).
    let (w, h) = (192, 80);
    let tex = GreyImage::from_fn(w, h, |x, y| {
        0.5 + 0.3 * (std::f32::consts::TAU * x as f32 / 80.0 + y as f32 / 7.0).cos()
    });
    // Full-width bands (no neighbour along a row to pull a band's minimum).
    let seg = grid(w, h, w, 8);
    let shifts: Vec<i64> = vec![14, -13, 9, -8, 0, 11, -14, 6, 2, -3];
    let (l, r) = shifted_pair(&tex, &seg, &shifts);
    let focus: Vec<f32> = (0..w * h)
        .map(|i| if i % w < 100 { 1.0 } else { 2.0 })
        .collect();
    let row_seams = RowSeams::of(&GreyImage::from_vec(w, h, focus).unwrap(), 0.15);
    for seamed in [false, true] {
        let lv = Level::new(
            w,
            h,
            Cow::Borrowed(&l.data[..]),
            Cow::Borrowed(&r.data[..]),
            &seg.labels,
            seg.n_labels,
            seamed.then_some((&row_seams, 0.25, h, 1)),
        );
        let nr = seg.n_labels;
        let n_k = lv.n_px.clone();
        let sp = SearchLevel {
            lv: &lv,
            nr,
            hw: 3,
            lim: 20,
            sigma: 0.0,
            n_k: &n_k,
            prior: 0.0,
        };
        let all = vec![true; nr];
        let (centres, best, sum, cnt) = sp.search(vec![0; nr], &all, None);
        let (fs, fc) = window_costs(&lv, nr, &centres, 3, 20, &vec![true; nr]);
        assert_eq!(cnt, fc, "seams {seamed}: counts");
        for (i, (a, b)) in sum.iter().zip(&fs).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * b.abs().max(1e-3),
                "seams {seamed} slot {i}"
            );
        }
        for r in 0..nr {
            let d = centres[r] - 3 + best[r].expect("a minimum");
            assert_eq!(d, shifts[r], "seams {seamed}: region {r}");
        }
        // The second hypothesis's walk from zero joins the finished search once its next
        // shift lies in that search's window: no minimum of its own. A finished search
        // sitting at the true shifts: every band whose minimum lies on the first window's edge
        // or beyond (|s| >= 3) is joined, the others find the shift themselves.
        let truth: Vec<i64> = shifts.clone();
        let (c0, b0, _, _) = sp.search(vec![0; nr], &all, Some(&truth));
        for r in 0..nr {
            if shifts[r].abs() >= 3 {
                assert_eq!(b0[r], None, "seams {seamed}: band {r} joined");
            } else {
                assert_eq!(c0[r] - 3 + b0[r].expect("a minimum"), shifts[r]);
            }
        }
    }
}

#[test]
fn every_cost_pass_build_equals_the_portable_one() {
    // The cost pass over all rows with the AVX-512 and AVX2 SSD kernels (where the probe allows
    // them) against the portable kernels: counts exactly, sums to f32 rounding (the kernels
    // sum a run's lanes in another order). Window shifts (the multi-shift path), the
    // confidence spans (one shift at a time), with and without seams (runs cut at seams,
    // their middles through the multi-shift kernel), regions searched and skipped.
    let (w, h) = (157, 40);
    let tex = crate::scenes::texture(w, h, 11);
    let seg = grid(w, h, 40, 10);
    let nr = seg.n_labels;
    let shifts: Vec<i64> = (0..nr as i64).map(|i| (i * 5 % 17) - 8).collect();
    let (l, r) = shifted_pair(&tex, &seg, &shifts);
    let focus: Vec<f32> = (0..w * h)
        .map(|i| [1.0, 1.6, 2.2][(i % w) * 3 / w])
        .collect();
    let row_seams = RowSeams::of(&GreyImage::from_vec(w, h, focus).unwrap(), 0.15);
    let active: Vec<bool> = (0..nr).map(|r| r % 5 != 3).collect();
    let centres: Vec<i64> = shifts.iter().map(|&s| s + 1).collect();
    let window: Vec<i64> = (-3..=3).collect();
    for seamed in [false, true] {
        let lv = Level::new(
            w,
            h,
            Cow::Borrowed(&l.data[..]),
            Cow::Borrowed(&r.data[..]),
            &seg.labels,
            nr,
            seamed.then_some((&row_seams, 0.25, h, 1)),
        );
        for offsets in [&window[..], &SPAN_OFFSETS[..], &[2][..]] {
            type Pass<'a> = &'a dyn Fn(&mut [f64], &mut [u32], &mut [u32]);
            let nk = offsets.len();
            let run = |f: Pass| {
                let (mut s, mut c, mut i) =
                    (vec![0.0; nr * nk], vec![0; nr * nk], vec![0; nr * nk]);
                f(&mut s, &mut c, &mut i);
                (s, c, i)
            };
            let want = run(&|s, c, i| {
                rows_costs_portable(&lv, 0..h, &centres, offsets, 24, &active, s, c, i)
            });
            assert!(want.1.iter().any(|&c| c > 0));
            let check = |got: (Vec<f64>, Vec<u32>, Vec<u32>), what: &str| {
                assert_eq!(got.1, want.1, "{what}, seams {seamed}, {nk} shifts: counts");
                assert_eq!(
                    got.2, want.2,
                    "{what}, seams {seamed}, {nk} shifts: image counts"
                );
                for (k, (a, b)) in got.0.iter().zip(&want.0).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-5 * b.abs().max(1e-3),
                        "{what}, seams {seamed}, {nk} shifts, slot {k}: {a} vs {b}"
                    );
                }
            };
            #[cfg(target_arch = "x86_64")]
            {
                use svaf_model::simd;
                if simd::avx2() {
                    // SAFETY: the probe reports AVX2 and FMA.
                    check(
                        run(&|s, c, i| unsafe {
                            rows_costs_avx2(&lv, 0..h, &centres, offsets, 24, &active, s, c, i)
                        }),
                        "AVX2",
                    );
                }
                if simd::avx512() {
                    // SAFETY: the probe reports AVX-512F, AVX2 and FMA.
                    check(
                        run(&|s, c, i| unsafe {
                            rows_costs_avx512(&lv, 0..h, &centres, offsets, 24, &active, s, c, i)
                        }),
                        "AVX-512",
                    );
                }
            }
            let _ = &check;
        }
    }
}
