//! The two inner loops of the tile assignment ([`TileKernel`]): portable lane loops and
//! AVX-512 F intrinsics, the same arithmetic in the same order.

use super::band::Cand;
use super::padded::LANES;
use super::segment::dist;

/// The two inner loops of the tile assignment. `l`, `a`, `b`: one tile row (`a`, `b` unread
/// when `grey`).
pub(super) trait TileKernel {
    /// Best candidate of the row `y` among `cs` (in order, strictly lower distance wins): the
    /// distances and labels, `+inf` and `u32::MAX` where no candidate's window reaches.
    ///
    /// # Safety
    /// The CPU must have the kernel's instruction set.
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]);

    /// Add the lanes labelled `k` of one row to the lane sums `s` (`[l, a, b, x, y, n]`).
    ///
    /// # Safety
    /// The CPU must have the kernel's instruction set.
    #[allow(clippy::too_many_arguments)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    );
}

/// Portable lane loops (vectorised by the compiler for whatever the caller is compiled for).
pub(super) struct Portable;

impl TileKernel for Portable {
    #[inline(always)]
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]) {
        let mut bd = [f32::INFINITY; LANES];
        let mut bk = [u32::MAX; LANES];
        for c in cs {
            if (y as u32) < c.y0 || (y as u32) >= c.y1 {
                continue;
            }
            let dy = y as f32 - c.cy;
            let wdy2 = wsp * (dy * dy);
            let (cl, ca, cb, ck) = (c.l, c.a, c.b, c.k);
            let wdx2 = c.wdx2;
            for i in 0..LANES {
                let v = if grey {
                    dist(l[i] - cl, 0.0, 0.0, wdx2[i], wdy2)
                } else {
                    dist(l[i] - cl, a[i] - ca, b[i] - cb, wdx2[i], wdy2)
                };
                let better = v < bd[i];
                bd[i] = if better { v } else { bd[i] };
                bk[i] = if better { ck } else { bk[i] };
            }
        }
        (bd, bk)
    }

    #[inline(always)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    ) {
        for i in 0..LANES {
            let m = labels[i] == k;
            s[0][i] += if m { l[i] } else { 0.0 };
            if !grey {
                s[1][i] += if m { a[i] } else { 0.0 };
                s[2][i] += if m { b[i] } else { 0.0 };
            }
            s[3][i] += if m { xs[i] } else { 0.0 };
            s[4][i] += if m { y } else { 0.0 };
            s[5][i] += if m { 1.0 } else { 0.0 };
        }
    }
}

/// AVX-512 F intrinsics: one 16-lane register per quantity, so the running best distance and
/// label of a tile row never leave registers. Only inlined into `#[target_feature]` callers.
#[cfg(target_arch = "x86_64")]
pub(super) struct Avx512;

#[cfg(target_arch = "x86_64")]
impl TileKernel for Avx512 {
    #[inline(always)]
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]) {
        use std::arch::x86_64::*;
        let lv = _mm512_loadu_ps(l.as_ptr());
        let av = _mm512_loadu_ps(a.as_ptr());
        let bv = _mm512_loadu_ps(b.as_ptr());
        let mut bd = _mm512_set1_ps(f32::INFINITY);
        let mut bk = _mm512_set1_epi32(-1);
        for c in cs {
            if (y as u32) < c.y0 || (y as u32) >= c.y1 {
                continue;
            }
            let dy = y as f32 - c.cy;
            let wdy2 = _mm512_set1_ps(wsp * (dy * dy));
            let dl = _mm512_sub_ps(lv, _mm512_set1_ps(c.l));
            // Same order as `dist`: ((dl^2 + da^2) + db^2) + wdx2 + wdy2; for grey the chroma
            // terms are +0 and adding +0 to a square changes nothing.
            let mut v = _mm512_mul_ps(dl, dl);
            if !grey {
                let da = _mm512_sub_ps(av, _mm512_set1_ps(c.a));
                let db = _mm512_sub_ps(bv, _mm512_set1_ps(c.b));
                v = _mm512_add_ps(v, _mm512_mul_ps(da, da));
                v = _mm512_add_ps(v, _mm512_mul_ps(db, db));
            }
            v = _mm512_add_ps(v, _mm512_loadu_ps(c.wdx2.as_ptr()));
            v = _mm512_add_ps(v, wdy2);
            let m = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, bd);
            bd = _mm512_mask_mov_ps(bd, m, v);
            bk = _mm512_mask_mov_epi32(bk, m, _mm512_set1_epi32(c.k as i32));
        }
        let mut d = [0.0f32; LANES];
        let mut k = [0u32; LANES];
        _mm512_storeu_ps(d.as_mut_ptr(), bd);
        _mm512_storeu_si512(k.as_mut_ptr().cast(), bk);
        (d, k)
    }

    #[inline(always)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    ) {
        use std::arch::x86_64::*;
        let lab = _mm512_loadu_si512(labels.as_ptr().cast());
        let m = _mm512_cmpeq_epi32_mask(lab, _mm512_set1_epi32(k as i32));
        let add = |s: &mut [f32; LANES], v: __m512| {
            let acc = _mm512_loadu_ps(s.as_ptr());
            _mm512_storeu_ps(s.as_mut_ptr(), _mm512_mask_add_ps(acc, m, acc, v));
        };
        add(&mut s[0], _mm512_loadu_ps(l.as_ptr()));
        if !grey {
            add(&mut s[1], _mm512_loadu_ps(a.as_ptr()));
            add(&mut s[2], _mm512_loadu_ps(b.as_ptr()));
        }
        add(&mut s[3], _mm512_loadu_ps(xs.as_ptr()));
        add(&mut s[4], _mm512_set1_ps(y));
        add(&mut s[5], _mm512_set1_ps(1.0));
    }
}

/// Pairwise sum of the lanes (a fixed tree, so every kernel gets the same value; exact for the
/// integer-valued x, y and count lanes, which stay far below 2^24).
#[inline(always)]
pub(super) fn hsum(v: &[f32; LANES]) -> f32 {
    let mut h = *v;
    let mut n = LANES / 2;
    while n > 0 {
        for i in 0..n {
            h[i] += h[i + n];
        }
        n /= 2;
    }
    h[0]
}
