//! One level's window search: penalised costs, the minimum, and re-centring on a window edge
//! with the window slid.

use super::super::prior;
use super::costs::{offset_costs, window_costs};
use super::level::Level;

/// Penalised mean cost at window slot `k` of region `r`.
pub(super) struct Costs<'a> {
    pub(super) sum: &'a [f64],
    pub(super) cnt: &'a [u32],
    pub(super) nk: usize,
    pub(super) hw: i64,
    pub(super) lim: f64,
    pub(super) sigma: f64,
    pub(super) weight: f64,
}

impl Costs<'_> {
    pub(super) fn at(&self, r: usize, centre: i64, k: i64, n: usize) -> Option<f64> {
        if k < 0 || k >= self.nk as i64 {
            return None;
        }
        let i = r * self.nk + k as usize;
        (self.cnt[i] > 0).then(|| {
            self.sum[i] / self.cnt[i] as f64
                + prior(
                    (centre - self.hw + k) as f64,
                    self.lim,
                    self.sigma,
                    n,
                    self.weight,
                )
        })
    }

    /// Window slot of the minimum (ties to the smaller |d|).
    pub(super) fn argmin(&self, r: usize, centre: i64, n: usize) -> Option<i64> {
        let mut best: Option<(i64, f64)> = None;
        for k in 0..self.nk as i64 {
            if let Some(c) = self.at(r, centre, k, n) {
                let d = centre - self.hw + k;
                let better = match best {
                    None => true,
                    Some((kb, cb)) => {
                        c < cb || (c == cb && d.abs() < (centre - self.hw + kb).abs())
                    }
                };
                if better {
                    best = Some((k, c));
                }
            }
        }
        best.map(|b| b.0)
    }
}

/// One level's search with re-centring (see the module docs).
pub(super) struct SearchLevel<'a> {
    pub(super) lv: &'a Level<'a>,
    pub(super) nr: usize,
    pub(super) hw: i64,
    pub(super) lim: i64,
    pub(super) sigma: f64,
    pub(super) n_k: &'a [usize],
    pub(super) prior: f64,
}

pub(super) type Searched = (Vec<i64>, Vec<Option<i64>>, Vec<f64>, Vec<u32>);

impl SearchLevel<'_> {
    pub(super) fn costs<'b>(&self, sum: &'b [f64], cnt: &'b [u32]) -> Costs<'b> {
        Costs {
            sum,
            cnt,
            nk: (2 * self.hw + 1) as usize,
            hw: self.hw,
            lim: self.lim as f64,
            sigma: self.sigma,
            weight: self.prior,
        }
    }

    /// Windows of `+-hw` around `centres`, re-centred up to 4 times on a window edge.
    /// Only the `active` regions are searched (the others get no minimum).
    ///
    /// `join`: the centres of a finished search (the main one, for the second hypothesis). A
    /// region whose walk would step next into that search's final window has walked into its
    /// basin: it stops with no minimum (the finished search's result stands, and those shifts
    /// are not evaluated twice).
    pub(super) fn search(
        &self,
        mut centres: Vec<i64>,
        active: &[bool],
        join: Option<&[i64]>,
    ) -> Searched {
        let (nr, hw, lim) = (self.nr, self.hw, self.lim);
        let (mut sum, mut cnt) = window_costs(self.lv, nr, &centres, hw, lim, active);
        let nk = (2 * hw + 1) as usize;
        let new_offsets: Vec<i64> = (1..=hw).collect();
        let mut best: Vec<Option<i64>> = vec![None; nr];
        for round in 0..5 {
            let costs = self.costs(&sum, &cnt);
            let mut again = vec![false; nr];
            for r in 0..nr {
                let b = costs.argmin(r, centres[r], self.n_k[r]);
                best[r] = b;
                if let Some(kb) = b {
                    let d = centres[r] - hw + kb;
                    let on_edge = kb == 0 || kb == nk as i64 - 1;
                    if on_edge && d.abs() < lim && round < 4 {
                        // The next shift of the walk inside the finished search's window.
                        let next = d + if kb > 0 { 1 } else { -1 };
                        if join.is_some_and(|j| (next - j[r]).abs() <= hw) {
                            best[r] = None;
                        } else {
                            again[r] = true;
                        }
                    }
                }
            }
            if !again.iter().any(|&a| a) {
                break;
            }
            // Re-centre the regions on their window edge. The new window keeps `hw + 1` shifts
            // of the old one (slid along); only the `hw` beyond the old edge are evaluated,
            // from a base just outside them: `base + 1 ..= base + hw`.
            let mut base = vec![0i64; nr];
            let mut up = vec![false; nr];
            for r in 0..nr {
                if again[r] {
                    let kb = best[r].expect("again implies a minimum");
                    up[r] = kb > 0;
                    centres[r] += kb - hw;
                    base[r] = if up[r] {
                        centres[r]
                    } else {
                        centres[r] - hw - 1
                    };
                }
            }
            let (s2, c2) = offset_costs(self.lv, nr, &base, &new_offsets, lim, &again);
            let h = hw as usize;
            for r in 0..nr {
                if again[r] {
                    let (s, c) = (
                        &mut sum[r * nk..(r + 1) * nk],
                        &mut cnt[r * nk..(r + 1) * nk],
                    );
                    let (ns, nc) = (&s2[r * h..(r + 1) * h], &c2[r * h..(r + 1) * h]);
                    if up[r] {
                        // Old slots hw..nk are the new 0..=hw; the new shifts fill hw+1..nk.
                        s.copy_within(h.., 0);
                        c.copy_within(h.., 0);
                        s[h + 1..].copy_from_slice(ns);
                        c[h + 1..].copy_from_slice(nc);
                    } else {
                        // Old slots 0..=hw are the new hw..nk; the new shifts fill 0..hw.
                        s.copy_within(..=h, h);
                        c.copy_within(..=h, h);
                        s[..h].copy_from_slice(ns);
                        c[..h].copy_from_slice(nc);
                    }
                }
            }
        }
        (centres, best, sum, cnt)
    }
}
