//! The warp's nearest-neighbour runs, prepared once per homography and filled per frame.

use super::warp::row_crossings;
use super::SlmGeometry;
use nalgebra::Matrix3;
use rayon::prelude::*;
use svaf_model::slm::RampAxis;

/// The warp's nearest-neighbour structure, prepared once per homography: for every SLM row and
/// column strip, the runs of pixels that share a nearest camera pixel. Per frame only the values
/// change, so the per-frame warp is a fill from these runs.
///
/// **Patches.** With the ramp along rows, a job (one half of the SLM, one column strip) fills its
/// rows in a fixed order (outwards from the anchor) into one buffer that it keeps. Consecutive
/// SLM rows mostly see the same camera pixels: an SLM row changes camera row over about
/// `1 / scale` of its width (scale = SLM pixels per camera pixel, 2.7 for the prototype), and a
/// column boundary moves by one SLM pixel every few hundred rows. So a row is coded as
/// *segments* `[x0, x1)`: the ranges where its camera index differs from the row filled before it
/// in the job (ranges less than [`SEG_GAP`] apart are merged); the first row of a job, and every
/// row with [`RampAxis::Cols`] (rows are independent there), is one segment over the whole strip.
/// On the prototype homography this cuts the filled pixels per frame from 9.9 M to about 3.7 M.
///
/// Runs are delta-coded to keep the per-frame memory stream small (2 bytes per run instead of 6):
/// a run is `(length, delta)` with the camera index advancing by `delta` (a column crossing is
/// +-1); runs longer than 255 px are split, and a camera index that is not within +-127 of the
/// previous one (the first run of a segment, camera-row changes, [`OUTSIDE`]) is an escape
/// (`delta == ESCAPE`) whose absolute index is the next entry of `escapes`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Runs {
    pub(super) strip_w: usize,
    pub(super) nstrips: usize,
    /// Codes of (row, strip) `k = row * nstrips + strip`: segments at `seg_offsets[k]..[k + 1]`,
    /// runs from `offsets[k]`, escapes from `esc_offsets[k]`.
    seg_offsets: Vec<u32>,
    offsets: Vec<u32>,
    esc_offsets: Vec<u32>,
    /// `[x0, x1, number of runs]`, `x` relative to the strip.
    segs: Vec<[u32; 3]>,
    pub(super) lens: Vec<u8>,
    deltas: Vec<i8>,
    pub(super) escapes: Vec<u32>,
}

const ESCAPE: i8 = i8::MIN;

/// Camera index of SLM pixels that see no camera pixel.
pub(super) const OUTSIDE: u32 = u32::MAX;

/// Changed ranges closer than this (SLM pixels) are coded as one segment.
const SEG_GAP: usize = 8;

/// Runs of SLM row `y`, columns `x0..x0 + n`, appended to `ends` / `cams`.
#[allow(clippy::too_many_arguments)]
fn row_runs(
    warp_m: &Matrix3<f64>,
    lines: &[Vec<f64>; 4],
    camera: (usize, usize),
    y: usize,
    x0: usize,
    n: usize,
    bx: &mut Vec<u32>,
    by: &mut Vec<u32>,
    ends: &mut Vec<u16>,
    cams: &mut Vec<u32>,
) {
    let (cw, ch) = (camera.0 as i64, camera.1 as i64);
    let yf = y as f64;
    let (mut col, sc) = row_crossings(warp_m, 0, &lines[0], &lines[1], cw, yf, x0, n, bx);
    let (mut row, sr) = row_crossings(warp_m, 1, &lines[2], &lines[3], ch, yf, x0, n, by);
    let cam = |col: i64, row: i64| -> u32 {
        if col >= 0 && col < cw && row >= 0 && row < ch {
            (row * cw + col) as u32
        } else {
            OUTSIDE
        }
    };
    // Merge the two sorted crossing lists into runs; empty runs are dropped.
    let mut start = 0u32;
    let (mut ix, mut iy) = (0usize, 0usize);
    loop {
        let nx = bx.get(ix).copied().unwrap_or(u32::MAX);
        let ny = by.get(iy).copied().unwrap_or(u32::MAX);
        let end = nx.min(ny).min(n as u32);
        if end > start {
            ends.push(end as u16);
            cams.push(cam(col, row));
            start = end;
        }
        if end >= n as u32 && nx >= n as u32 && ny >= n as u32 {
            break;
        }
        if nx <= ny {
            col += sc;
            ix += 1;
        } else {
            row += sr;
            iy += 1;
        }
    }
}

/// Per-pixel camera indices of SLM row `y`, columns `x0..x0 + n`, into `out` (preparation only).
#[allow(clippy::too_many_arguments)]
fn row_cams(
    warp_m: &Matrix3<f64>,
    lines: &[Vec<f64>; 4],
    camera: (usize, usize),
    y: usize,
    x0: usize,
    n: usize,
    scratch: &mut (Vec<u32>, Vec<u32>, Vec<u16>, Vec<u32>),
    out: &mut Vec<u32>,
) {
    let (bx, by, ends, cams) = scratch;
    ends.clear();
    cams.clear();
    row_runs(warp_m, lines, camera, y, x0, n, bx, by, ends, cams);
    out.clear();
    let mut start = 0usize;
    for (&e, &c) in ends.iter().zip(cams.iter()) {
        out.resize(e as usize, c);
        start = e as usize;
    }
    debug_assert_eq!(start, n);
}

/// The codes of one (row, strip).
#[derive(Default)]
struct RowCode {
    segs: Vec<[u32; 3]>,
    lens: Vec<u8>,
    deltas: Vec<i8>,
    escapes: Vec<u32>,
}

impl RowCode {
    /// Append the segment `[x0, x1)` of the per-pixel camera indices `cur`.
    fn push_segment(&mut self, cur: &[u32], x0: usize, x1: usize) {
        let first = self.lens.len();
        let mut prev: Option<u32> = None;
        let mut x = x0;
        while x < x1 {
            let c = cur[x];
            let mut e = x + 1;
            while e < x1 && cur[e] == c {
                e += 1;
            }
            let mut len = e - x;
            while len > 0 {
                let l = len.min(255);
                len -= l;
                let delta = match prev {
                    Some(p) if p != OUTSIDE && c != OUTSIDE => {
                        let d = c as i64 - p as i64;
                        (-127..=127).contains(&d).then_some(d as i8)
                    }
                    _ => None,
                };
                self.lens.push(l as u8);
                match delta {
                    Some(d) => self.deltas.push(d),
                    None => {
                        self.deltas.push(ESCAPE);
                        self.escapes.push(c);
                    }
                }
                prev = Some(c);
            }
            x = e;
        }
        self.segs
            .push([x0 as u32, x1 as u32, (self.lens.len() - first) as u32]);
    }
}

impl Runs {
    pub(super) fn new(
        m: &Matrix3<f64>,
        lines: &[Vec<f64>; 4],
        camera: (usize, usize),
        geom: &SlmGeometry,
    ) -> Self {
        let (w, h) = (geom.width, geom.height);
        let nstrips = match geom.axis {
            RampAxis::Rows => rayon::current_num_threads().clamp(1, 8),
            RampAxis::Cols => 1,
        };
        let strip_w = w.div_ceil(nstrips).max(64).min(w.max(1));
        let nstrips = w.div_ceil(strip_w);
        // The row filled before row y in its job (see the type's notes), if any.
        let a = geom.anchor.min(h.saturating_sub(1));
        let prev_row = |y: usize| -> Option<usize> {
            match geom.axis {
                RampAxis::Cols => None,
                RampAxis::Rows if y > a + 1 => Some(y - 1),
                RampAxis::Rows if y >= 1 && y < a => Some(y + 1),
                RampAxis::Rows => None,
            }
        };
        let per_row: Vec<(Vec<[u32; 3]>, RowCode)> = (0..h)
            .into_par_iter()
            .map_init(
                || (Default::default(), Vec::new(), Vec::new()),
                |(scratch, cur, prev), y| {
                    let mut code = RowCode::default();
                    let mut counts = Vec::with_capacity(nstrips);
                    for s in 0..nstrips {
                        let x0 = s * strip_w;
                        let n = strip_w.min(w - x0);
                        row_cams(m, lines, camera, y, x0, n, scratch, cur);
                        match prev_row(y) {
                            None => code.push_segment(cur, 0, n),
                            Some(p) => {
                                row_cams(m, lines, camera, p, x0, n, scratch, prev);
                                // Changed ranges, merged across gaps below SEG_GAP.
                                let mut x = 0usize;
                                let mut open: Option<(usize, usize)> = None;
                                while x < n {
                                    if cur[x] != prev[x] {
                                        let mut e = x + 1;
                                        while e < n && cur[e] != prev[e] {
                                            e += 1;
                                        }
                                        open = match open {
                                            Some((s0, s1)) if x - s1 < SEG_GAP => Some((s0, e)),
                                            Some((s0, s1)) => {
                                                code.push_segment(cur, s0, s1);
                                                Some((x, e))
                                            }
                                            None => Some((x, e)),
                                        };
                                        x = e;
                                    } else {
                                        x += 1;
                                    }
                                }
                                if let Some((s0, s1)) = open {
                                    code.push_segment(cur, s0, s1);
                                }
                            }
                        }
                        counts.push([
                            code.segs.len() as u32,
                            code.lens.len() as u32,
                            code.escapes.len() as u32,
                        ]);
                    }
                    (counts, code)
                },
            )
            .collect();
        let mut r = Runs {
            strip_w,
            nstrips,
            seg_offsets: Vec::with_capacity(h * nstrips + 1),
            offsets: Vec::with_capacity(h * nstrips + 1),
            esc_offsets: Vec::with_capacity(h * nstrips + 1),
            segs: Vec::new(),
            lens: Vec::new(),
            deltas: Vec::new(),
            escapes: Vec::new(),
        };
        for (counts, code) in per_row {
            let base = [r.segs.len(), r.lens.len(), r.escapes.len()].map(|v| v as u32);
            let mut prev = [0u32; 3];
            for cnt in counts {
                r.seg_offsets.push(base[0] + prev[0]);
                r.offsets.push(base[1] + prev[1]);
                r.esc_offsets.push(base[2] + prev[2]);
                prev = cnt;
            }
            r.segs.extend_from_slice(&code.segs);
            r.lens.extend_from_slice(&code.lens);
            r.deltas.extend_from_slice(&code.deltas);
            r.escapes.extend_from_slice(&code.escapes);
        }
        r.seg_offsets.push(r.segs.len() as u32);
        r.offsets.push(r.lens.len() as u32);
        r.esc_offsets.push(r.escapes.len() as u32);
        r
    }

    /// SLM pixels written per frame by [`Runs::fill`] (the sum of the segment lengths).
    #[cfg(test)]
    pub(super) fn coded_pixels(&self) -> usize {
        self.segs.iter().map(|s| (s[1] - s[0]) as usize).sum()
    }

    /// Update `buf` (at least strip width + 4 long) to the steps of (row `y`, strip `s`): every
    /// pixel when the row is coded whole, else only its segments, the rest being the row filled
    /// before it in the job (the caller keeps the job's order).
    #[inline(always)]
    pub(super) fn fill(&self, y: usize, s: usize, steps: &[u32], outside: u32, buf: &mut [u32]) {
        let k = y * self.nstrips + s;
        let segs = &self.segs[self.seg_offsets[k] as usize..self.seg_offsets[k + 1] as usize];
        let mut r = self.offsets[k] as usize;
        let mut esc = self.escapes[self.esc_offsets[k] as usize..].iter();
        for &[x0, x1, nr] in segs {
            let (x0, x1, nr) = (x0 as usize, x1 as usize, nr as usize);
            // Runs are short (about the SLM-to-camera scale, ~3 px): whole 4-wide stores that
            // may spill into the next run, which then overwrites them; the spill past the
            // segment's end is undone (`buf` has 4 of padding).
            let keep: [u32; 4] = buf[x1..x1 + 4].try_into().expect("4 of padding");
            let mut x = x0;
            let mut cam = 0u32;
            for (&l, &d) in self.lens[r..r + nr].iter().zip(&self.deltas[r..r + nr]) {
                cam = if d == ESCAPE {
                    *esc.next().expect("escape entry")
                } else {
                    cam.wrapping_add(d as i32 as u32)
                };
                let v = if cam == OUTSIDE {
                    outside
                } else {
                    steps[cam as usize]
                };
                let e = x + l as usize;
                let mut p = x;
                while p < e {
                    buf[p..p + 4].copy_from_slice(&[v; 4]);
                    p += 4;
                }
                x = e;
            }
            buf[x1..x1 + 4].copy_from_slice(&keep);
            r += nr;
        }
    }
}
