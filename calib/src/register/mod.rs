//! Camera-to-SLM registration from a checkerboard with marker dots.
//!
//! # Pipeline
//! 1. **Pattern** (the digital image shown on the SLM): exact inner corners
//!    ([`exact::ExactCheckerDetector`]), grown into a lattice ([`lattice`]), marker dots
//!    ([`markers`]) give a board frame.
//! 2. **Capture** (a photograph through the lens): saddle candidates
//!    ([`corners::SaddleDetector`]), lattice, sub-pixel refinement ([`subpix`]) with a window of 0.3
//!    lattice spacings on the flat-fielded image, marker dots.
//! 3. **Correspondences**: a corner's key is its position in its image's marker frame. The dots'
//!    L is symmetric about its diagonal, so the capture frame has two readings, direct and
//!    mirrored; both are matched and fitted, and the reading with more inliers wins (the board's
//!    extent, e.g. 11 x 8, makes the wrong one lose corners). Equal counts are an
//!    [`RegisterError::AmbiguousOrientation`] unless [`RegisterConfig::mirrored`] decides.
//! 4. **Homography** camera -> SLM ([`homography`]): RANSAC (fixed seed) + normalised DLT + LM on
//!    the forward error in SLM pixels.
//!
//! Coordinates are `(x, y) = (col, row)` with pixel centres at integers, in both images. The
//! homography maps camera pixels to SLM pixels.
//!
//! # Failure behaviour
//! No pattern: [`RegisterError::PatternNotFound`] says how many candidates and lattice points were
//! found, the lattice's bounding box in the image, and what to check. No markers:
//! [`RegisterError::MarkersNotFound`] lists the dots seen. A partly visible board is fine as long as
//! the marker dots and at least [`RegisterConfig::min_points`] corners are visible.

pub mod corners;
pub mod exact;
pub mod gray;
pub mod homography;
pub mod lattice;
pub mod markers;
pub mod subpix;
pub mod synth;

use corners::{CornerDetector, SaddleDetector};
use exact::ExactCheckerDetector;
use gray::GrayF32;
use lattice::Lattice;
use markers::{DotDetector, DotReport, MarkerFrame};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Errors of registration. `image` names the input (a path or a label given by the caller).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegisterError {
    #[error(
        "{image}: checkerboard not found: {candidates} corner candidates, the largest grid holds \
         {grid_points} points (expected at least {expected}) {location}; {hint}"
    )]
    PatternNotFound {
        image: String,
        candidates: usize,
        grid_points: usize,
        expected: usize,
        location: String,
        hint: String,
    },
    #[error(
        "{image}: marker dots not found: expected 3 dots in an L, got {got} ({seen}) in a grid of \
         {grid_points} corners {location}; {hint}"
    )]
    MarkersNotFound {
        image: String,
        got: usize,
        seen: String,
        grid_points: usize,
        location: String,
        hint: String,
    },
    #[error(
        "orientation is ambiguous: the direct and mirrored readings of the markers both give \
         {points} correspondences; show more of the board or set `mirrored`"
    )]
    AmbiguousOrientation { points: usize },
    #[error("too few correspondences: expected at least {expected}, got {got} ({detail})")]
    TooFewPoints {
        expected: usize,
        got: usize,
        detail: String,
    },
}

/// Settings of [`register`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegisterConfig {
    pub detector: SaddleDetector,
    pub dots: DotDetector,
    /// Lattice search radius as a fraction of the local spacing.
    pub lattice_tolerance: f64,
    /// Seeds tried when growing the lattice.
    pub lattice_seeds: usize,
    /// RANSAC inlier threshold in SLM pixels; `None`: a tenth of the pattern's square size (a
    /// mis-indexed corner is off by a whole square, a distorted lens by a few pixels).
    pub ransac_threshold_px: Option<f64>,
    /// Sub-pixel window half-size as a fraction of the lattice spacing.
    pub subpix_window: f64,
    /// Gaussian smoothing (pixels) of the flat-fielded capture before sub-pixel refinement.
    pub subpix_smooth_px: f64,
    pub ransac_iterations: usize,
    pub seed: u64,
    /// Fewest inlier correspondences accepted.
    pub min_points: usize,
    /// Force the reading of the markers (`None`: choose by inlier count).
    pub mirrored: Option<bool>,
}

impl Default for RegisterConfig {
    fn default() -> Self {
        Self {
            detector: SaddleDetector::default(),
            dots: DotDetector::default(),
            lattice_tolerance: 0.3,
            lattice_seeds: 6,
            ransac_threshold_px: None,
            subpix_window: 0.25,
            subpix_smooth_px: 1.5,
            ransac_iterations: 500,
            seed: 0x5eed,
            min_points: 8,
            mirrored: None,
        }
    }
}

/// A board found in one image: refined lattice, marker frame, counts.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardView {
    pub lattice: Lattice,
    pub frame: MarkerFrame,
    pub candidates: usize,
    pub dots: DotReport,
}

/// One camera-SLM correspondence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Correspondence {
    pub camera_x: f64,
    pub camera_y: f64,
    pub slm_x: f64,
    pub slm_y: f64,
    /// Board coordinates in the pattern's marker frame, in half squares.
    pub board_u: i32,
    pub board_v: i32,
    /// `|H(camera) - slm|`, SLM pixels.
    pub residual_px: f64,
    pub inlier: bool,
}

/// The registration result.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// Camera pixel `(x, y) = (col, row)` -> SLM pixel, scaled so `H[2][2] = 1`.
    pub homography: Matrix3<f64>,
    /// RMS reprojection error over the inliers, SLM pixels.
    pub rms_px: f64,
    /// Number of inlier correspondences.
    pub points: usize,
    /// Whether the capture is a mirror image of the pattern (negative orientation).
    pub mirrored: bool,
    pub correspondences: Vec<Correspondence>,
    pub pattern_corners: usize,
    pub capture_corners: usize,
}

fn location(l: &Lattice) -> String {
    if l.nodes.is_empty() {
        return "(no grid)".into();
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for n in &l.nodes {
        x0 = x0.min(n.x);
        x1 = x1.max(n.x);
        y0 = y0.min(n.y);
        y1 = y1.max(n.y);
    }
    let (ni, nj) = l.extent();
    format!("in x {x0:.0}..{x1:.0}, y {y0:.0}..{y1:.0} px ({ni} x {nj} lattice)")
}

/// Find the board in the digital pattern image (values in [0, 1], exact pixels).
pub fn analyse_pattern(img: &GrayF32, name: &str) -> Result<BoardView, RegisterError> {
    let cands = ExactCheckerDetector.detect(img);
    let lattice = lattice::grow(&cands, 0.2, 3);
    finish_view(img, name, cands.len(), lattice, &DotDetector::default(), 12)
}

/// Find the board in a photograph.
pub fn analyse_capture(
    img: &GrayF32,
    name: &str,
    cfg: &RegisterConfig,
    expected: usize,
) -> Result<BoardView, RegisterError> {
    let mut cands = cfg.detector.detect(img);
    let mut coarse = lattice::grow(&cands, cfg.lattice_tolerance, cfg.lattice_seeds);
    let mut det = cfg.detector;
    // Second pass at the scale of the board found (when the caller fixed no scale): smoothing at
    // 5 % of a square, flat-field over about two squares.
    if cfg.detector.sigma_px.is_none()
        && cfg.detector.flat_radius_px.is_none()
        && coarse.nodes.len() >= 4
    {
        let s = coarse.spacing_px;
        let d2 = SaddleDetector {
            sigma_px: Some((0.05 * s).max(2.0)),
            flat_radius_px: Some((s.round() as usize).max(4)),
            ..cfg.detector
        };
        let c2 = d2.detect(img);
        let l2 = lattice::grow(&c2, cfg.lattice_tolerance, cfg.lattice_seeds);
        if l2.nodes.len() > coarse.nodes.len() {
            cands = c2;
            coarse = l2;
            det = d2;
        }
    }
    let spacing = coarse.spacing_px;
    let flat_r = det
        .flat_radius_px
        .unwrap_or_else(|| (img.width.min(img.height) / 10).max(4));
    let flat = img.flat_field(flat_r);
    let smooth = flat.gaussian(cfg.subpix_smooth_px);
    let half = (cfg.subpix_window * spacing).max(3.0);
    let mut lattice = coarse.clone();
    lattice.nodes = coarse
        .nodes
        .iter()
        .filter_map(|n| {
            subpix::refine_corner(&smooth, n.x, n.y, half, 40).map(|(x, y)| lattice::Node {
                x,
                y,
                ..*n
            })
        })
        .collect();
    finish_view(
        &flat,
        name,
        cands.len(),
        lattice,
        &cfg.dots,
        expected.min(12),
    )
}

fn finish_view(
    img: &GrayF32,
    name: &str,
    candidates: usize,
    lattice: Lattice,
    dots: &DotDetector,
    min_grid: usize,
) -> Result<BoardView, RegisterError> {
    if lattice.nodes.len() < min_grid.max(4) {
        return Err(RegisterError::PatternNotFound {
            image: name.into(),
            candidates,
            grid_points: lattice.nodes.len(),
            expected: min_grid.max(4),
            location: location(&lattice),
            hint: "check that the checkerboard is in the picture, in focus within a few pixels, \
                   not saturated, and that its squares span at least ~20 px"
                .into(),
        });
    }
    let (frame, report) = dots.find(img, &lattice);
    match frame {
        Some(frame) => Ok(BoardView {
            lattice,
            frame,
            candidates,
            dots: report,
        }),
        None => Err(RegisterError::MarkersNotFound {
            image: name.into(),
            got: report.dots.len(),
            seen: if report.dots.is_empty() {
                format!("none in {} complete squares", report.cells)
            } else {
                report
                    .dots
                    .iter()
                    .map(|(k, c)| format!("square {k:?} contrast {c:+.2}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            },
            grid_points: lattice.nodes.len(),
            location: location(&lattice),
            hint: "the three dots near the board's centre must be visible and inside complete \
                   squares; the grid's location above shows where the detector looked"
                .into(),
        }),
    }
}

fn keyed(view: &BoardView, swap: bool) -> HashMap<(i32, i32), (f64, f64)> {
    view.lattice
        .nodes
        .iter()
        .map(|n| (view.frame.board_key(n.i, n.j, swap), (n.x, n.y)))
        .collect()
}

/// Register `capture` (a photograph) against `pattern` (the digital SLM image), both in [0, 1].
/// `names` label the two inputs in errors.
pub fn register(
    pattern: &GrayF32,
    capture: &GrayF32,
    cfg: &RegisterConfig,
    names: (&str, &str),
) -> Result<Registration, RegisterError> {
    let pv = analyse_pattern(pattern, names.0)?;
    let cv = analyse_capture(capture, names.1, cfg, pv.lattice.nodes.len())?;
    register_views(&pv, &cv, cfg)
}

/// The correspondence and fitting stage of [`register`], on already analysed views.
pub fn register_views(
    pv: &BoardView,
    cv: &BoardView,
    cfg: &RegisterConfig,
) -> Result<Registration, RegisterError> {
    let slm = keyed(pv, false);
    let mut fits = Vec::new();
    let readings: Vec<bool> = match cfg.mirrored {
        Some(m) => vec![m],
        None => vec![false, true],
    };
    for &swap in &readings {
        let cam = keyed(cv, swap);
        let mut keys: Vec<(i32, i32)> = cam
            .keys()
            .filter(|k| slm.contains_key(k))
            .copied()
            .collect();
        keys.sort();
        let src: Vec<(f64, f64)> = keys.iter().map(|k| cam[k]).collect();
        let dst: Vec<(f64, f64)> = keys.iter().map(|k| slm[k]).collect();
        let fit = homography::estimate_robust(
            &src,
            &dst,
            cfg.ransac_threshold_px
                .unwrap_or(0.1 * pv.lattice.spacing_px),
            cfg.ransac_iterations,
            cfg.seed,
        );
        let n_in = fit
            .as_ref()
            .map_or(0, |f| f.inliers.iter().filter(|&&b| b).count());
        fits.push((swap, n_in, keys, src, dst, fit));
    }
    fits.sort_by_key(|f| std::cmp::Reverse(f.1));
    if fits.len() == 2 && fits[0].1 == fits[1].1 && fits[0].1 > 0 {
        return Err(RegisterError::AmbiguousOrientation { points: fits[0].1 });
    }
    let (swap, n_in, keys, src, dst, fit) = fits.swap_remove(0);
    let Some(fit) = fit.filter(|_| n_in >= cfg.min_points) else {
        return Err(RegisterError::TooFewPoints {
            expected: cfg.min_points,
            got: n_in,
            detail: format!(
                "{} capture corners, {} pattern corners, {} matched by marker frame",
                cv.lattice.nodes.len(),
                pv.lattice.nodes.len(),
                keys.len()
            ),
        });
    };
    let res = homography::residuals(&fit.h, &src, &dst);
    let correspondences = keys
        .iter()
        .enumerate()
        .map(|(k, key)| Correspondence {
            camera_x: src[k].0,
            camera_y: src[k].1,
            slm_x: dst[k].0,
            slm_y: dst[k].1,
            board_u: key.0,
            board_v: key.1,
            residual_px: res[k],
            inlier: fit.inliers[k],
        })
        .collect();
    // The capture is mirrored when the capture frame had to be read with swapped arms, given the
    // pattern frame's own arm order.
    Ok(Registration {
        homography: fit.h,
        rms_px: fit.rms_px,
        points: n_in,
        mirrored: swap,
        correspondences,
        pattern_corners: pv.lattice.nodes.len(),
        capture_corners: cv.lattice.nodes.len(),
    })
}

/// The `homography.json` document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomographyFile {
    pub schema: String,
    pub schema_version: u32,
    /// 3x3, row-major: camera pixel (x, y) = (col, row) -> SLM pixel.
    pub homography: [[f64; 3]; 3],
    pub rms_px: f64,
    pub points: usize,
    pub mirrored: bool,
    /// Camera image size (width, height), pixels.
    pub camera_size_px: (usize, usize),
    /// SLM pattern size (width, height), pixels.
    pub slm_size_px: (usize, usize),
    /// Free-form provenance (input paths and hashes), filled by the caller.
    #[serde(default)]
    pub provenance: serde_json::Value,
}

/// Largest SLM or camera side accepted from a `homography.json`, pixels (SLMs and sensors are a
/// few thousand pixels wide).
pub const MAX_SIDE_PX: usize = 16384;

impl HomographyFile {
    /// Read `path` strictly ([`crate::json`]: `schema` "svaf-homography" and `schema_version` 1
    /// first, unknown keys refused), then check its matrix (finite, invertible scale) and sizes
    /// (each side in `1..=`[`MAX_SIDE_PX`], the SLM pattern within the memory budget).
    pub fn load(path: &std::path::Path) -> Result<Self, crate::json::JsonError> {
        let h: HomographyFile = crate::json::read(path, "svaf-homography", &[1])?;
        let key = |k: &str, e: &str, g: String| crate::json::key_error(path, k, e, g);
        if !h.homography.iter().flatten().all(|v| v.is_finite()) {
            return Err(key(
                "homography",
                "a 3x3 matrix of finite numbers",
                format!("{:?}", h.homography),
            ));
        }
        for (k, (w, hh)) in [
            ("slm_size_px", h.slm_size_px),
            ("camera_size_px", h.camera_size_px),
        ] {
            if !(1..=MAX_SIDE_PX).contains(&w) || !(1..=MAX_SIDE_PX).contains(&hh) {
                return Err(key(
                    k,
                    &format!("[width, height], each in 1..={MAX_SIDE_PX} pixels"),
                    format!("[{w}, {hh}]"),
                ));
            }
        }
        // The generator keeps a pattern byte and a warped coordinate pair (f32) per SLM pixel.
        let (w, hh) = h.slm_size_px;
        crate::budget::check(
            format!("the {w}x{hh} SLM pattern of {}", path.display()),
            &[w as u64, hh as u64],
            9,
        )
        .map_err(|e| {
            key(
                "slm_size_px",
                "a size within the memory budget",
                e.to_string(),
            )
        })?;
        Ok(h)
    }

    /// Document for `reg` with the given image sizes.
    pub fn new(
        reg: &Registration,
        camera_size_px: (usize, usize),
        slm_size_px: (usize, usize),
    ) -> Self {
        let h = reg.homography;
        Self {
            schema: "svaf-homography".into(),
            schema_version: 1,
            homography: [
                [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
                [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
                [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
            ],
            rms_px: reg.rms_px,
            points: reg.points,
            mirrored: reg.mirrored,
            camera_size_px,
            slm_size_px,
            provenance: serde_json::Value::Null,
        }
    }

    /// The homography as a matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        let h = &self.homography;
        Matrix3::new(
            h[0][0], h[0][1], h[0][2], h[1][0], h[1][1], h[1][2], h[2][0], h[2][1], h[2][2],
        )
    }
}

/// CSV of the correspondences (header line, one row per point).
pub fn correspondences_csv(reg: &Registration) -> String {
    let mut s = String::from("camera_x,camera_y,slm_x,slm_y,board_u,board_v,residual_px,inlier\n");
    for c in &reg.correspondences {
        s.push_str(&format!(
            "{:.4},{:.4},{:.4},{:.4},{},{},{:.4},{}\n",
            c.camera_x,
            c.camera_y,
            c.slm_x,
            c.slm_y,
            c.board_u,
            c.board_v,
            c.residual_px,
            c.inlier as u8
        ));
    }
    s
}
