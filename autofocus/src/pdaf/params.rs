//! The loop's settings ([`PdafParams`]), the focal surface inside a region
//! ([`FocalSurface`]) and the disparity estimator it runs ([`Estimator`]).

use crate::disparity::{self, DisparityEstimator, DisparityParams};
use crate::error::{out_of_range, AfError, Result};
use crate::regions::RegionParams;

#[cfg(doc)]
use super::{flags, track, PdafLoop};
#[cfg(doc)]
use crate::image::GreyImage;

/// Loop settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PdafParams {
    /// Captures at most.
    pub max_captures: usize,
    /// Stop when the RMS focus update over confident pixels is below this, dioptres.
    pub tolerance_d: f64,
    /// Initial uniform focus; `None`: the middle of the working range.
    pub start_focus_d: Option<f64>,
    /// Disparity estimator ([`Estimator`]; named by [`disparity::NAMES`]).
    pub estimator: Estimator,
    /// Estimator settings; `max_disparity_px == 0` sizes the search to the working range.
    pub disparity: DisparityParams,
    /// Regions.
    pub regions: RegionParams,
    /// Regions below this confidence take their focus from neighbours.
    pub confidence_threshold: f64,
    /// Largest focus change per step, dioptres.
    pub max_step_d: f64,
    /// Image value (sum of the views, full scale 1) at or above which a pixel is saturated.
    pub saturation_level: f64,
    /// Saturated share above which a region is flagged.
    pub saturated_fraction: f64,
    /// Tracking: measured RMS update above which a frame counts as not followed, dioptres.
    pub lag_tolerance_d: f64,
    /// Segment every capture anew (else: segment the first capture, merge, and keep those
    /// regions, so every region keeps one focus and its disparity stays a single shift).
    pub resegment: bool,
    /// Coarse first: the first capture (uniform focus, often far from focus) is segmented into
    /// `n_segments / 4` superpixels, whose larger support keeps blurred texture measurable;
    /// the second, sharper capture is segmented at full count and those regions are kept
    /// (with `resegment` off). Measured on a 0.8 | 3.1 D step edge from 2 D: 48 regions
    /// throughout left most of the near side unconfident (under 0.2) after the first capture
    /// (`docs/notes/pdaf-regions.md`).
    pub coarse_first: bool,
    /// Focal surface within a region: one focus, or a plane through the region's focus whose
    /// slope comes from its neighbours or from its quadrants (see [`FocalSurface`]).
    pub surface: FocalSurface,
    /// Planar surface: neighbours farther than this from the fitted plane are left out (another
    /// surface, across a depth edge), dioptres.
    pub surface_tolerance_d: f64,
    /// Coarse fallback: a region below the confidence threshold takes the estimate of the
    /// coarse region (the first capture's `n_segments / 4` superpixels, kept as parents)
    /// holding most of its pixels, measured at half resolution on the same capture, when that
    /// one is confident (flag [`flags::COARSE`]); only the rest are filled from neighbours.
    /// Measured on a 0.8 | 3.1 D step edge from 4 D: without it the far half, 1.9 D out of
    /// focus after the first step, is unconfident at full count and is filled from the near
    /// half's 3.1 D, where it stays (`docs/notes/pdaf-regions.md`). The parents are
    /// kept until [`PdafLoop::reset_regions`] or a probe, so in [`track`] they are the first
    /// frame's: they pool texture by place, not by object, in a moving scene.
    pub coarse_fallback: bool,
    /// Edge probe (off by default): after this many updates (0: never) the next capture is a
    /// contrast probe instead of a PDAF step. Every region bordering one focused at least
    /// `edge_probe_step_d` away is shown at the focus of its most different neighbour; the
    /// probe capture keeps it there when its contrast (gradient energy of 4x4 block means
    /// over the region's interior, less the noise's) grew more than `edge_probe_gain` times
    /// (plus a noise margin), else puts it back, and every other
    /// region takes its usual PDAF step from the probe capture. Why: at a depth edge PDAF
    /// alone cannot tell a region in focus from a badly defocused near object, whose blurred
    /// alpha lets the background through: the background's texture, sharp at that focus,
    /// reads a disparity near 0 too (`docs/notes/pdaf-edge-probe.md`). The probe
    /// capture's own image is not all in focus (the probed regions are shown at a trial
    /// focus). The schedule counts the loop's updates since it was made, so it probes once.
    /// [`track`] never probes. `pdaf_study`'s edge-probe rows measure it (probing after the
    /// 3rd update); the figures with and without it are in `docs/pdaf.md`, "The edge probe",
    /// and `docs/notes/pdaf-edge-probe.md`.
    pub edge_probe_after: usize,
    /// Edge probe: smallest focus difference to a neighbour, dioptres.
    pub edge_probe_step_d: f64,
    /// Edge probe: contrast ratio that moves a region.
    pub edge_probe_gain: f64,
    /// Fill guard under a uniform focus (the first capture, and each after a probe), dioptres
    /// (0: off). An unconfident region is normally filled from its confident neighbours. It
    /// keeps its own step instead (flag [`flags::OWN_STEP`]) when that step is at least this
    /// large and differs from the fill by at least as much. Under one focus, so large a
    /// disagreement means the fill comes from across a depth edge. On the 0.8 | 3.1 D step
    /// from 2 D, a near region 1.1 D out of focus reads +1.0 to +1.2 D at confidence
    /// 0.16-0.29, while its far neighbours, confident, move by -1.1 to -1.3 D. Not applied
    /// under a focus map, where an unconfident reading next to a depth edge is the halo's
    /// (`docs/notes/pdaf-depth-edges.md`), nor to smaller disagreements (then the region's
    /// own, noisy, magnitude would replace the neighbours' on planes). `PDAF_FILL_GUARD=0`
    /// turns it off in `pdaf_study`; the measurements are in `docs/notes/pdaf-fill-guard.md`.
    pub edge_fill_guard_d: f64,
    /// Motion prediction in [`track`] (0: off, the default): each frame's focus is its
    /// estimate plus this fraction of the change since the last frame's estimate, at pixels
    /// whose estimate moved by at least `lag_tolerance_d` (smaller changes are noise or
    /// convergence, and left alone), clamped to the range. A constant-velocity predictor, as in
    /// servo autofocus: a target moving steadily in depth is met where it will be at the next
    /// capture instead of where it was. The step's `depth_d` stays the estimate. Outside
    /// [`track`] or [`PdafLoop::set_tracking`] (repeated captures of one scene) it does
    /// nothing.
    pub motion_prediction_gain: f64,
    /// Focus seams (0: off): a focus step above this between row neighbours of the map a
    /// capture was taken under cuts the disparity cost's support, so a pixel is compared only
    /// with partners under the same focus ([`disparity::FocusSeams`]), dioptres. Why: the shift
    /// model `right(x + d) ~ left(x)` holds only under one focus, and a region far from its
    /// depth, blurred wider than itself, otherwise reads its sharp neighbour across the seam as
    /// a confident disparity it did not measure. `PDAF_SEAM_STEP=0` turns them off in
    /// `pdaf_study`; what they gain and cost is in `docs/notes/pdaf-focus-seams.md`. The
    /// coarse fallback uses the seams of the focus map at its resolution; the whole-image
    /// fallback estimate is taken without seams.
    pub seam_step_d: f64,
    /// Focus seams: a shift whose pixels with a partner between the same seams are fewer than
    /// this share of those with a partner inside the image is not evaluated, in [0, 1].
    pub seam_min_share: f64,
    /// Quadrant slopes ([`FocalSurface::Quadrants`]): their estimate reads the views' means
    /// of this many consecutive rows ([`GreyImage::row_means`]; 1: every row as it is),
    /// `>= 1`. The disparity is horizontal, so averaging rows keeps each row's shift
    /// resolution; on views blurred over a few rows (a lens's) it also keeps every row's
    /// photons, and the plane needs four readings per region (quadrants about 20 rows tall
    /// on the robot), not every row of them. Skipping rows instead would drop photons, which
    /// the noise cases pay for. `PDAF_QUADRANT_ROW_STEP` sets it in `pdaf_study`, and
    /// `pdaf_profile` prints the estimate's minima on 1024x1024 for every row and for means
    /// of 2 and 4 rows; the comparison of row steps is in `docs/notes/pdaf-focal-surface.md`.
    pub quadrant_row_step: usize,
}

/// How the focus varies inside a region ([`PdafParams::surface`]).
///
/// A region gets one focus correction per capture (its disparity is one number), so a
/// slanted surface under a constant focus per region keeps an error of the region's depth
/// spread (measured: 0.08-0.12 D RMS on a 1-3 D tilted plane with 40-px regions). `Planar`
/// tilts the focus inside each region along the plane through its own and its neighbours'
/// focus (weighted least squares over the region centroids, neighbours off the plane by more
/// than `surface_tolerance_d` dropped one at a time, slope 0 with fewer than two neighbours
/// left or a degenerate geometry), clamped to the span of the values used: the region's mean
/// focus is unchanged, so its next disparity still measures its mean defocus.
///
/// `Quadrants` measures each region's slope from its own data instead: the region is cut into
/// four quadrants at its centroid, each quadrant's disparity is estimated alone, near its
/// region's ([`disparity::DisparityEstimator::estimate_near`], about half the cost of a full
/// coarse-to-fine estimate; on the means of 4 rows, [`PdafParams::quadrant_row_step`], 2.7 ms
/// on `pdaf_profile`'s 1024x1024 pair against 5.6 ms on every row, `docs/benchmarks.md`; the
/// cut made once per kept segmentation), and the plane
/// is the least-squares fit through the quadrants' new focus (`F_q + d_q / g`, at their
/// centroids; at least three confident quadrants, else the neighbours' plane), through the
/// region's own new focus at its centroid, clamped to twice the quadrants' span (their
/// centroids lie about half-way to the region's border). A neighbour's plane cannot tell a
/// slope from a depth edge a region away; the quadrants see the region's own focus error: a
/// region tilted towards a neighbour across an edge reads the tilt back as a disparity
/// difference between its halves. While tracking (and on the coarse
/// first segmentation) the extra estimate is skipped and the neighbours' plane is used, so
/// the real-time step costs the same. `--surface planar` and `--surface constant` give the
/// alternatives; their comparison (`svaf-calib evaluate --sections pdaf-study`, the step-edge sweep) is in
/// `docs/notes/pdaf-focal-surface.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocalSurface {
    /// One focus per region.
    Constant,
    /// A plane per region, its slope from the neighbours' focus.
    Planar,
    /// A plane per region, its slope measured on its quadrants (the default).
    #[default]
    Quadrants,
}

impl Default for PdafParams {
    fn default() -> Self {
        Self {
            max_captures: 4,
            tolerance_d: 0.01,
            start_focus_d: None,
            estimator: Estimator::Pyramid,
            disparity: DisparityParams {
                max_disparity_px: 0,
                ..DisparityParams::default()
            },
            regions: RegionParams::default(),
            confidence_threshold: 0.3,
            max_step_d: 2.0,
            saturation_level: 0.99,
            saturated_fraction: 0.2,
            lag_tolerance_d: 0.1,
            resegment: false,
            coarse_first: true,
            surface: FocalSurface::Quadrants,
            surface_tolerance_d: 0.1,
            coarse_fallback: true,
            edge_probe_after: 0,
            edge_probe_step_d: 0.5,
            edge_probe_gain: 2.0,
            edge_fill_guard_d: 1.0,
            motion_prediction_gain: 0.0,
            seam_step_d: 0.15,
            seam_min_share: 0.25,
            quadrant_row_step: 4,
        }
    }
}

/// The disparity estimator the loop runs ([`PdafParams::estimator`]). On the wire (serde) and
/// on the command line it is its name ([`Estimator::name`], the spellings of
/// [`disparity::NAMES`]): `"pyramid"` or `"brute-force"`; any other name is an error naming the
/// field `estimator` and the names expected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Estimator {
    /// Coarse-to-fine search ([`disparity::Pyramid`], the default).
    #[default]
    Pyramid,
    /// Exhaustive search ([`disparity::BruteForce`], the pyramid's twin).
    BruteForce,
}

impl Estimator {
    /// Every estimator, in the order of [`disparity::NAMES`].
    pub const ALL: [Self; 2] = [Self::Pyramid, Self::BruteForce];

    /// Its name: `"pyramid"` or `"brute-force"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Pyramid => "pyramid",
            Self::BruteForce => "brute-force",
        }
    }

    /// The estimator itself.
    pub fn build(self) -> Box<dyn DisparityEstimator> {
        match self {
            Self::Pyramid => Box::new(disparity::Pyramid),
            Self::BruteForce => Box::new(disparity::BruteForce),
        }
    }
}

impl std::fmt::Display for Estimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Estimator {
    type Err = AfError;

    /// By name. Errors: [`AfError::OutOfRange`] naming the field `estimator` and the names
    /// expected.
    fn from_str(s: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|e| e.name() == s)
            .ok_or_else(|| out_of_range("estimator", format!("one of {:?}", disparity::NAMES), s))
    }
}

impl serde::Serialize for Estimator {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

impl<'de> serde::Deserialize<'de> for Estimator {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let name = String::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}
