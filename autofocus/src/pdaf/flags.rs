//! Per-pixel flag bits of [`super::Step::flags`] / [`super::PdafOutput::flags`].

/// Confidence below threshold: focus filled from neighbours.
pub const LOW_TEXTURE: u8 = 1;
/// Region largely saturated.
pub const SATURATED: u8 = 2;
/// Disparity on the search limit or step clamped: beyond the linear range.
pub const BEYOND_LINEAR: u8 = 4;
/// The update reversed the previous one without shrinking: step halved.
pub const OSCILLATING: u8 = 8;
/// Unconfident alone; the estimate is its coarse parent region's
/// ([`super::PdafParams::coarse_fallback`]).
pub const COARSE: u8 = 16;
/// Moved to a neighbour's focus by the edge probe ([`super::PdafParams::edge_probe_after`]):
/// the region was sharper there.
pub const EDGE_PROBE: u8 = 32;
/// Unconfident, under a uniform focus, and kept its own step because the fill from its
/// confident neighbours lay too far from it ([`super::PdafParams::edge_fill_guard_d`]).
pub const OWN_STEP: u8 = 64;
