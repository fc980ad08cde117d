//! The banded tile assignment: per band of rows, the candidate centres of each tile, the
//! running best distance and label per tile row, and the fused centre sums; dispatched to the
//! AVX-512 tile kernels, an AVX2 build of the portable ones, or the baseline build.

use super::padded::{Padded, LANES};
use super::segment::{dist, Centre};
#[cfg(target_arch = "x86_64")]
use super::tile::Avx512;
use super::tile::{hsum, Portable, TileKernel};
use svaf_model::simd;

/// Rows per band of the parallel assignment.
pub(super) const BAND: usize = 16;

/// One candidate centre of one tile (a [`LANES`]-pixel column span of a band): its index, the
/// rows of its window, its colour and row, and its spatial x term on the tile's lanes.
#[derive(Debug, Clone, Copy)]
pub(super) struct Cand {
    pub(super) k: u32,
    /// Window rows `[y0, y1)` (image rows).
    pub(super) y0: u32,
    pub(super) y1: u32,
    pub(super) l: f32,
    pub(super) a: f32,
    pub(super) b: f32,
    /// Centre row.
    pub(super) cy: f32,
    /// `wsp * (x - cx)^2` for the tile's lanes inside the window, `+inf` outside it.
    pub(super) wdx2: [f32; LANES],
}

/// Per-thread scratch of the banded assignment: the candidate lists of the band's tiles and the
/// running centre sums `[l, a, b, x, y, n]` (empty when the update is not wanted).
pub(super) struct BandState {
    /// Candidates, tile after tile (`start[t]..start[t + 1]`), each tile's in centre order.
    cands: Vec<Cand>,
    start: Vec<usize>,
    cursor: Vec<usize>,
    pub(super) acc: Vec<[f64; 6]>,
    /// The band's labels, rows of whole tiles.
    tl: Vec<u32>,
    /// Columns of the current row that no window reached.
    fallback: Vec<usize>,
}

impl BandState {
    /// Scratch for `k` centre sums (0: no update).
    pub(super) fn new(k: usize) -> Self {
        Self {
            cands: Vec::new(),
            start: Vec::new(),
            cursor: Vec::new(),
            acc: vec![[0.0; 6]; k],
            tl: Vec::new(),
            fallback: Vec::new(),
        }
    }
}

/// [`band`] with the AVX-512 tile kernels when [`simd::avx512`], else compiled for AVX2 when
/// [`simd::avx2`], else the baseline build; `generic` turns the AVX-512 kernels off (tests).
/// Every variant does the same arithmetic in the same order, so results are bit-identical.
#[allow(clippy::too_many_arguments)]
pub(super) fn band_dispatch(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
    generic: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if !generic && simd::avx512() {
            // SAFETY: the probe reports AVX-512 F (with AVX2).
            return unsafe { band_avx512(p, centres, wins, wsp, r0, out, st) };
        }
        if simd::avx2() {
            // SAFETY: the probe reports AVX2.
            return unsafe { band_avx2(p, centres, wins, wsp, r0, out, st) };
        }
    }
    let _ = generic;
    band::<Portable>(p, centres, wins, wsp, r0, out, st)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
pub(super) unsafe fn band_avx512(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    band::<Avx512>(p, centres, wins, wsp, r0, out, st)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn band_avx2(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    band::<Portable>(p, centres, wins, wsp, r0, out, st)
}

/// Fill `st.cands` / `st.start` with the candidates of every tile of the band `r0..r1`: the
/// centres whose window meets the tile, in centre order.
#[inline(always)]
fn band_candidates(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    r1: usize,
    st: &mut BandState,
) {
    let ntile = p.width.div_ceil(LANES);
    st.start.clear();
    st.start.resize(ntile + 1, 0);
    let meets =
        |win: &[u32; 4]| (win[2] as usize) < r1 && (win[3] as usize) > r0 && win[0] < win[1];
    for win in wins.iter().filter(|w| meets(w)) {
        for t in win[0] as usize / LANES..=(win[1] as usize - 1) / LANES {
            st.start[t + 1] += 1;
        }
    }
    for t in 0..ntile {
        st.start[t + 1] += st.start[t];
    }
    st.cursor.clear();
    st.cursor.extend_from_slice(&st.start[..ntile]);
    let blank = Cand {
        k: 0,
        y0: 0,
        y1: 0,
        l: 0.0,
        a: 0.0,
        b: 0.0,
        cy: 0.0,
        wdx2: [0.0; LANES],
    };
    st.cands.clear();
    st.cands.resize(st.start[ntile], blank);
    for (k, (c, win)) in centres.iter().zip(wins).enumerate() {
        if !meets(win) {
            continue;
        }
        let (x0, x1) = (win[0] as usize, win[1] as usize);
        for t in x0 / LANES..=(x1 - 1) / LANES {
            let xs: &[f32; LANES] = p.xs[t * LANES..(t + 1) * LANES].try_into().expect("lanes");
            let (x0f, x1f) = (x0 as f32, x1 as f32);
            let mut wdx2 = [0.0f32; LANES];
            for i in 0..LANES {
                // Same expression as the brute force: `wsp * (dx * dx)`.
                let dx = xs[i] - c.x;
                let v = wsp * (dx * dx);
                wdx2[i] = if xs[i] >= x0f && xs[i] < x1f {
                    v
                } else {
                    f32::INFINITY
                };
            }
            st.cands[st.cursor[t]] = Cand {
                k: k as u32,
                y0: win[2],
                y1: win[3],
                l: c.l,
                a: c.a,
                b: c.b,
                cy: c.y,
                wdx2,
            };
            st.cursor[t] += 1;
        }
    }
}

/// Assign the rows `r0..` of one band (`out`: their labels, `width` per row), then add the
/// band's pixels to the centre sums when `st.acc` is not empty.
///
/// Pixel-major: the band is cut into tiles of [`LANES`] columns; every row of a tile keeps its
/// pixels and its best distance and label in registers while it runs through the tile's
/// candidates (in centre order, strictly lower distance wins: the brute force's tie rule), so
/// no distance buffer is read or written. The sums then run candidate by candidate over the
/// tile's rows (masked lane sums in f32, at most `BAND` values per lane, reduced to f64).
#[inline(always)]
pub(super) fn band<K: TileKernel>(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    let (w, stride, grey) = (p.width, p.stride, p.grey);
    let nrows = out.len() / w;
    let r1 = r0 + nrows;
    band_candidates(p, centres, wins, wsp, r0, r1, st);
    let ntile = w.div_ceil(LANES);
    let ts = ntile * LANES;
    let sums = !st.acc.is_empty();
    let BandState {
        cands,
        start,
        acc,
        tl,
        fallback,
        ..
    } = st;
    // The band's labels for the sums, rows of `ts`: u32::MAX where no window reached (those
    // pixels are summed on their own) and past the image.
    tl.resize(BAND * ts, u32::MAX);
    let zeros = [0.0f32; LANES];
    // The (l, a, b) lanes of row `y` from column `x0` (zeros for `a`, `b` when grey).
    let row = |y: usize, x0: usize| -> (&[f32; LANES], &[f32; LANES], &[f32; LANES]) {
        let src = y * stride + x0;
        let l = p.l[src..src + LANES].try_into().expect("lanes");
        if grey {
            (l, &zeros, &zeros)
        } else {
            (
                l,
                p.a[src..src + LANES].try_into().expect("lanes"),
                p.b[src..src + LANES].try_into().expect("lanes"),
            )
        }
    };
    // Assignment row by row (the planes are read in order, which the prefetchers follow).
    for r in 0..nrows {
        let y = r0 + r;
        let trow = &mut tl[r * ts..(r + 1) * ts];
        fallback.clear();
        for t in 0..ntile {
            let cs = &cands[start[t]..start[t + 1]];
            let x0 = t * LANES;
            let (l, a, b) = row(y, x0);
            // SAFETY: `K`'s instruction set is available (the dispatcher checked it).
            let (bd, bk) = unsafe { K::best(l, a, b, cs, y, wsp, grey) };
            let o: &mut [u32; LANES] = (&mut trow[x0..x0 + LANES]).try_into().expect("lanes");
            *o = bk;
            if bd.iter().fold(false, |q, &d| q | (d == f32::INFINITY)) {
                let n = LANES.min(w - x0);
                fallback.extend((0..n).filter(|&i| bd[i] == f32::INFINITY).map(|i| x0 + i));
            }
        }
        let orow = &mut out[r * w..(r + 1) * w];
        orow.copy_from_slice(&trow[..w]);
        for &x in fallback.iter() {
            let k = nearest_any_padded(p, centres, x, y, wsp);
            orow[x] = k;
            if sums {
                let j = y * stride + x;
                let (pa, pb) = if grey { (0.0, 0.0) } else { (p.a[j], p.b[j]) };
                let s = &mut acc[k as usize];
                s[0] += p.l[j] as f64;
                s[1] += pa as f64;
                s[2] += pb as f64;
                s[3] += x as f64;
                s[4] += y as f64;
                s[5] += 1.0;
            }
        }
    }
    if !sums {
        return;
    }
    // Sums tile by tile, candidate by candidate (the band's planes are in cache by now).
    for t in 0..ntile {
        let cs = &cands[start[t]..start[t + 1]];
        let x0 = t * LANES;
        let xs: &[f32; LANES] = p.xs[x0..x0 + LANES].try_into().expect("lanes");
        for c in cs {
            let (ya, yb) = ((c.y0 as usize).max(r0), (c.y1 as usize).min(r1));
            let mut s = [[0.0f32; LANES]; 6];
            for y in ya..yb {
                let (l, a, b) = row(y, x0);
                let o = (y - r0) * ts + x0;
                let lab: &[u32; LANES] = tl[o..o + LANES].try_into().expect("lanes");
                // SAFETY: as above.
                unsafe { K::sum_row(&mut s, lab, c.k, l, a, b, xs, y as f32, grey) };
            }
            let n = hsum(&s[5]);
            if n == 0.0 {
                continue;
            }
            let d = &mut acc[c.k as usize];
            for (q, v) in d[..5].iter_mut().zip(&s) {
                *q += hsum(v) as f64;
            }
            d[5] += n as f64;
        }
    }
}

fn nearest_any_padded(p: &Padded, centres: &[Centre], x: usize, y: usize, wsp: f32) -> u32 {
    let i = y * p.stride + x;
    let (a, b) = if p.grey { (0.0, 0.0) } else { (p.a[i], p.b[i]) };
    let mut best = (f32::INFINITY, 0u32);
    for (k, c) in centres.iter().enumerate() {
        let dx = x as f32 - c.x;
        let dy = y as f32 - c.y;
        let v = dist(p.l[i] - c.l, a - c.a, b - c.b, wsp * dx * dx, wsp * dy * dy);
        if v < best.0 {
            best = (v, k as u32);
        }
    }
    best.1
}
