//! SLIC superpixels (Achanta et al., "SLIC superpixels compared to state-of-the-art superpixel
//! methods", TPAMI 2012).
//!
//! # Parameterisation
//! * `n_segments` K: the grid step is `S = sqrt(N / K)`; centres start on a regular grid of
//!   `round(w / S) x round(h / S)` cells.
//! * `compactness` m: the distance is `d_lab^2 + (m / S)^2 d_xy^2` (CIELAB units, pixels), the
//!   same trade-off as scikit-image's `slic` (larger m: more regular, less adherent).
//! * Each centre searches a `2S x 2S` window (`|x - cx| <= S`, `|y - cy| <= S`); `max_iter`
//!   assignment/update rounds (no early stop, so runs are reproducible).
//! * Connectivity enforcement: 4-connected pieces smaller than `min_size_factor * N / K` pixels
//!   are merged into the neighbouring segment met first in raster order; labels are then made
//!   consecutive.
//!
//! # Implementation
//! CIELAB from 8-bit sRGB: a 256-entry linearisation table, then (in blocks of 64 pixels, so the
//! arithmetic vectorises) the XYZ matrix and the cube root by a division-free inverse-cube-root
//! Newton iteration (relative error < 1e-6, tested; Lab error < 1e-3 against the f64 formula,
//! tested), written straight into the padded rows the assignment reads.
//! Grey images use `L` only (tabulated cube root). The planes live in rows padded to whole
//! 16-lane vectors (`Padded`; an 8-bit image is converted straight into them, a [`LabImage`] is
//! copied once).
//!
//! The assignment is pixel-major: bands of 16 rows run in parallel (per-thread buffers), each
//! cut into tiles of 16 columns with the list of centres whose window meets the tile (in centre
//! order, with the x term `wsp (x - cx)^2` per lane precomputed, `+inf` outside the window).
//! Each tile row keeps its pixels and its running best distance and label in registers while it
//! runs through that list (AVX-512 intrinsics, or portable lane loops compiled for AVX2 or the
//! baseline, as `svaf_model::simd` allows; every build is tested against the baseline one;
//! same arithmetic in the same order as the brute-force twin
//! ([`Slic::assign_brute_force`]), so labels are bit-identical, tested, and the two kernels are
//! tested equal). No distance buffer is read or written. The centre update is fused into the
//! same pass: per tile and candidate, masked lane sums over the band's rows in f32 (at most 16
//! values per lane), a fixed pairwise lane reduction, totals in f64; a test bounds the
//! difference to [`update_centres`] (the f64 per-pixel twin) by 1e-3. No early stop:
//! `max_iter` rounds are always run.
//!
//! Speed: `svaf-calib autofocus bench` times it against scikit-image 0.26 in the same run
//! (K=1000, m=10, 10 iterations, 1224x1024; target 1/20 of scikit-image's time), and
//! its `slic stage` rows (`svaf-calib bench --filter slic`) split the stages. Figures and boundary recall (0.7230 against
//! scikit-image's 0.7353): `docs/benchmarks.md`, "Simulator and SLIC"; the measurements
//! behind the kernel's design: `docs/notes/slic-speed.md`.
//!
//! # Failure behaviour
//! `n_segments` is clamped to `[1, N]`; an empty image gives an empty segmentation.
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `segment.rs` | [`Slic`], [`Centre`], the rounds, [`Slic::assign_brute_force`], [`update_centres`] |
//! | `lab.rs` | [`LabImage`], [`lab_exact`], the sRGB and grey conversion kernels |
//! | `padded.rs` | the Lab planes in rows padded to whole vectors |
//! | `band.rs` | the banded tile assignment with the fused centre sums, and its dispatch |
//! | `tile.rs` | the tile kernels: portable lane loops and AVX-512 intrinsics |
//! | `connectivity.rs` | [`enforce_connectivity`] and its flood-fill twin |

mod band;
mod connectivity;
mod lab;
mod padded;
mod segment;
#[cfg(test)]
mod tests;
mod tile;

pub use connectivity::{enforce_connectivity, enforce_connectivity_naive};
pub use lab::{lab_exact, LabImage};
pub use segment::{update_centres, Centre, Slic};
