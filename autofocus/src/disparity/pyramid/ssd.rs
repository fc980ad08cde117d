//! Sum-of-squared-differences kernels of one label run: portable 8-lane code, AVX2, AVX-512,
//! and AVX-512 for several shifts of one run at once.

/// Sum of squared differences of two runs of equal length in 8 independent f32 lanes,
/// pairwise-reduced at the end (the portable kernel): a sequential f32 sum does not vectorise
/// (its order is fixed). The lanes change only the rounding (f32 over one run of at most a row,
/// added to f64 per run; tested against the sequential f64 sum).
#[inline(always)]
pub(crate) fn ssd_lanes(a: &[f32], b: &[f32]) -> f32 {
    const L: usize = 8;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; L];
    let ca = a.chunks_exact(L);
    let cb = b.chunks_exact(L);
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..L {
            let e = x[i] - y[i];
            acc[i] += e * e;
        }
    }
    for (i, (x, y)) in ta.iter().zip(tb).enumerate() {
        let e = x - y;
        acc[i] += e * e;
    }
    let mut m = L;
    while m > 1 {
        m /= 2;
        for i in 0..m {
            acc[i] += acc[i + m];
        }
    }
    acc[0]
}

/// `out[k]` = SSD of `a` against `row[starts[k]..starts[k] + a.len()]`, one shift at a time with
/// `ssd` (the portable and AVX2 paths).
#[inline(always)]
pub(super) fn multi_each(
    a: &[f32],
    row: &[f32],
    starts: &[usize],
    out: &mut [f32],
    ssd: impl Fn(&[f32], &[f32]) -> f32,
) {
    for (o, &s) in out.iter_mut().zip(starts) {
        *o = ssd(a, &row[s..s + a.len()]);
    }
}

/// [`ssd_avx512`] of one run `a` against several runs of `row` (`row[starts[k]..][..a.len()]`
/// into `out[k]`), loading `a` once per 16 lanes: each sum is bit-identical to
/// [`ssd_avx512`] on the same pair (the same loads, subtractions, fused multiply-adds and
/// reduction; tested). At most `MULTI_MAX` shifts (the cost pass's limit).
///
/// # Safety
/// The CPU must support AVX-512F.
///
/// `row[starts[k]..starts[k] + a.len()]` must lie inside `row` for every `k`, and `out` be as
/// long as `starts` (checked in debug builds only: this is the estimator's inner loop, and
/// its one caller derives both from the run's bounds).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn ssd_multi_avx512(a: &[f32], row: &[f32], starts: &[usize], out: &mut [f32]) {
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn fixed<const N: usize>(a: &[f32], row: &[f32], starts: &[usize], out: &mut [f32]) {
        use std::arch::x86_64::*;
        let n = a.len();
        let mut st = [0usize; N];
        st.copy_from_slice(starts);
        let (pa, pb) = (a.as_ptr(), row.as_ptr());
        // SAFETY (all loads below): a[i..i + 16] and row[st[k] + i..][..16] lie within the
        // slices (i + 16 <= n, st[k] + n <= row.len(), checked by the caller), and the masked
        // tail reads only lanes below n.
        let mut acc = [_mm512_setzero_ps(); N];
        let mut i = 0usize;
        while i + 16 <= n {
            let x = unsafe { _mm512_loadu_ps(pa.add(i)) };
            for k in 0..N {
                let e = unsafe { _mm512_sub_ps(x, _mm512_loadu_ps(pb.add(st[k] + i))) };
                acc[k] = _mm512_fmadd_ps(e, e, acc[k]);
            }
            i += 16;
        }
        if i < n {
            let m: __mmask16 = ((1u32 << (n - i)) - 1) as u16;
            let x = unsafe { _mm512_maskz_loadu_ps(m, pa.add(i)) };
            for k in 0..N {
                let e = unsafe { _mm512_sub_ps(x, _mm512_maskz_loadu_ps(m, pb.add(st[k] + i))) };
                acc[k] = _mm512_fmadd_ps(e, e, acc[k]);
            }
        }
        for k in 0..N {
            out[k] = _mm512_reduce_add_ps(acc[k]);
        }
    }
    debug_assert_eq!(starts.len(), out.len(), "one output per shift");
    debug_assert!(
        starts.iter().all(|&s| s + a.len() <= row.len()),
        "every shifted run inside the row"
    );
    // SAFETY: the CPU supports AVX-512F and the runs lie inside `row` (the caller's contract).
    unsafe {
        match starts.len() {
            3 => fixed::<3>(a, row, starts, out),
            6 => fixed::<6>(a, row, starts, out),
            7 => fixed::<7>(a, row, starts, out),
            8 => fixed::<8>(a, row, starts, out),
            _ => multi_each(a, row, starts, out, |x, y| ssd_avx512(x, y)),
        }
    }
}

/// [`ssd_lanes`] in AVX2: 8 lanes with fused multiply-add, the tail as one masked load.
/// Tested against the sequential sum.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) unsafe fn ssd_avx2(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = _mm256_setzero_ps();
    let mut i = 0usize;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n, within both slices.
        let e = unsafe { _mm256_sub_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i))) };
        acc = _mm256_fmadd_ps(e, e, acc);
        i += 8;
    }
    if i < n {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let m = _mm256_cmpgt_epi32(_mm256_set1_epi32((n - i) as i32), lanes);
        // SAFETY: the mask reads only lanes i..n, within both slices.
        let e = unsafe {
            _mm256_sub_ps(
                _mm256_maskload_ps(pa.add(i), m),
                _mm256_maskload_ps(pb.add(i), m),
            )
        };
        acc = _mm256_fmadd_ps(e, e, acc);
    }
    let h = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps::<1>(acc));
    let h = _mm_add_ps(h, _mm_movehl_ps(h, h));
    let h = _mm_add_ss(h, _mm_shuffle_ps::<1>(h, h));
    _mm_cvtss_f32(h)
}

/// [`ssd_lanes`] in AVX-512: 16 lanes with fused multiply-add, the tail as one masked load
/// (no scalar loop; runs are a few tens of pixels, so the tail matters). Tested against the
/// sequential sum.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn ssd_avx512(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = _mm512_setzero_ps();
    let mut i = 0usize;
    while i + 16 <= n {
        // SAFETY: i + 16 <= n, within both slices.
        let e = unsafe { _mm512_sub_ps(_mm512_loadu_ps(pa.add(i)), _mm512_loadu_ps(pb.add(i))) };
        acc = _mm512_fmadd_ps(e, e, acc);
        i += 16;
    }
    if i < n {
        let m: __mmask16 = ((1u32 << (n - i)) - 1) as u16;
        // SAFETY: the mask reads only lanes i..n, within both slices.
        let e = unsafe {
            _mm512_sub_ps(
                _mm512_maskz_loadu_ps(m, pa.add(i)),
                _mm512_maskz_loadu_ps(m, pb.add(i)),
            )
        };
        acc = _mm512_fmadd_ps(e, e, acc);
    }
    _mm512_reduce_add_ps(acc)
}
