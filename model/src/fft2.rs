//! Pruned 2-D DFT between a `pupil_n x pupil_n` pupil zero-padded to `fft_n x fft_n` and a
//! rectangular window of output bins, with its exact adjoint.
//!
//! Plan once ([`PrunedDft::new`]), execute many with a caller-owned [`DftScratch`]. The forward
//! transform runs `pupil_n` row DFTs (the other rows are zero) and then one column DFT per needed
//! output column; the adjoint runs the same counts backwards with the inverse (unnormalised,
//! `e^{+i}`) DFT, which is the conjugate transpose of the forward one. Cost: `pupil_n + n_cols`
//! DFTs of length `fft_n` instead of `2 fft_n`.

use num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// A planned pruned 2-D DFT.
pub struct PrunedDft {
    pub fft_n: usize,
    pub pupil_n: usize,
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    scratch_len: usize,
}

impl std::fmt::Debug for PrunedDft {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PrunedDft({} -> {})", self.pupil_n, self.fft_n)
    }
}

/// Caller-owned buffers for [`PrunedDft`].
#[derive(Default, Clone)]
pub struct DftScratch {
    line: Vec<Complex64>,
    work: Vec<Complex64>,
    mid: Vec<Complex64>,
}

impl PrunedDft {
    /// Plan transforms of length `fft_n` for a pupil of `pupil_n` samples.
    pub fn new(pupil_n: usize, fft_n: usize) -> Self {
        let mut planner = FftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(fft_n);
        let inv = planner.plan_fft_inverse(fft_n);
        let scratch_len = fwd
            .get_inplace_scratch_len()
            .max(inv.get_inplace_scratch_len());
        Self {
            fft_n,
            pupil_n,
            fwd,
            inv,
            scratch_len,
        }
    }

    fn prepare(&self, s: &mut DftScratch, mid_len: usize) {
        s.line.resize(self.fft_n, Complex64::default());
        s.work.resize(self.scratch_len, Complex64::default());
        s.mid.resize(mid_len, Complex64::default());
    }

    /// Forward DFT: `out[r][c] = sum_{iy,ix} pupil[iy][ix] e^{-2 pi i (iy ky_r + ix kx_c)/fft_n}` for
    /// output bins `ky_r = rows[r]`, `kx_c = cols[c]`; `pupil` is row-major `pupil_n^2`, `out` is
    /// row-major `rows.len() x cols.len()`.
    pub fn forward(
        &self,
        pupil: &[Complex64],
        rows: &[usize],
        cols: &[usize],
        out: &mut [Complex64],
        s: &mut DftScratch,
    ) {
        let n = self.pupil_n;
        let nc = cols.len();
        self.prepare(s, n * nc);
        let zero = Complex64::default();
        // Row transforms of the non-zero rows, keeping the needed columns: mid[iy][c].
        for iy in 0..n {
            let src = &pupil[iy * n..(iy + 1) * n];
            if src.iter().all(|z| *z == zero) {
                for c in 0..nc {
                    s.mid[iy * nc + c] = zero;
                }
                continue;
            }
            s.line[..n].copy_from_slice(src);
            s.line[n..].fill(zero);
            self.fwd.process_with_scratch(&mut s.line, &mut s.work);
            for (c, &kx) in cols.iter().enumerate() {
                s.mid[iy * nc + c] = s.line[kx];
            }
        }
        // Column transforms of the needed columns.
        let nr = rows.len();
        for c in 0..nc {
            for iy in 0..n {
                s.line[iy] = s.mid[iy * nc + c];
            }
            s.line[n..].fill(zero);
            self.fwd.process_with_scratch(&mut s.line, &mut s.work);
            for (r, &ky) in rows.iter().enumerate() {
                out[r * nc + c] = s.line[ky];
            }
        }
        debug_assert_eq!(out.len(), nr * nc);
    }

    /// Adjoint of [`PrunedDft::forward`]: `pupil_grad[iy][ix] = sum_{r,c} g[r][c]
    /// e^{+2 pi i (iy ky_r + ix kx_c)/fft_n}`.
    pub fn adjoint(
        &self,
        g: &[Complex64],
        rows: &[usize],
        cols: &[usize],
        pupil_grad: &mut [Complex64],
        s: &mut DftScratch,
    ) {
        let n = self.pupil_n;
        let nc = cols.len();
        self.prepare(s, n * nc);
        let zero = Complex64::default();
        for c in 0..nc {
            s.line.fill(zero);
            for (r, &ky) in rows.iter().enumerate() {
                s.line[ky] += g[r * nc + c];
            }
            self.inv.process_with_scratch(&mut s.line, &mut s.work);
            for iy in 0..n {
                s.mid[iy * nc + c] = s.line[iy];
            }
        }
        for iy in 0..n {
            s.line.fill(zero);
            for (c, &kx) in cols.iter().enumerate() {
                s.line[kx] += s.mid[iy * nc + c];
            }
            self.inv.process_with_scratch(&mut s.line, &mut s.work);
            pupil_grad[iy * n..(iy + 1) * n].copy_from_slice(&s.line[..n]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random(n: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<Complex64> {
        (0..n)
            .map(|_| Complex64::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0)))
            .collect()
    }

    #[test]
    fn forward_equals_naive_dft() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (n, m) = (6, 15);
        let p = random(n * n, &mut rng);
        let rows = vec![0, 3, 14, 7];
        let cols = vec![1, 2, 9];
        let d = PrunedDft::new(n, m);
        let mut out = vec![Complex64::default(); rows.len() * cols.len()];
        d.forward(&p, &rows, &cols, &mut out, &mut DftScratch::default());
        for (r, &ky) in rows.iter().enumerate() {
            for (c, &kx) in cols.iter().enumerate() {
                let mut acc = Complex64::default();
                for iy in 0..n {
                    for ix in 0..n {
                        let ph =
                            -2.0 * std::f64::consts::PI * ((iy * ky + ix * kx) as f64) / m as f64;
                        acc += p[iy * n + ix] * Complex64::from_polar(1.0, ph);
                    }
                }
                assert!((acc - out[r * cols.len() + c]).norm() < 1e-10);
            }
        }
    }

    #[test]
    fn adjoint_dot_product_test() {
        // <F p, g> = <p, F^H g> for random p, g.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (n, m) = (8, 20);
        let rows = vec![19, 0, 1, 5, 10];
        let cols = vec![3, 4, 18];
        let p = random(n * n, &mut rng);
        let g = random(rows.len() * cols.len(), &mut rng);
        let d = PrunedDft::new(n, m);
        let mut s = DftScratch::default();
        let mut fp = vec![Complex64::default(); g.len()];
        d.forward(&p, &rows, &cols, &mut fp, &mut s);
        let mut fhg = vec![Complex64::default(); p.len()];
        d.adjoint(&g, &rows, &cols, &mut fhg, &mut s);
        let lhs: Complex64 = fp.iter().zip(&g).map(|(a, b)| a * b.conj()).sum();
        let rhs: Complex64 = p.iter().zip(&fhg).map(|(a, b)| a * b.conj()).sum();
        assert!(
            (lhs - rhs).norm() < 1e-10 * lhs.norm().max(1.0),
            "{lhs} vs {rhs}"
        );
    }
}
