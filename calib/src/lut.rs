//! Calibrated look-up tables: dioptre <-> ramp, and grey level <-> phase.
//!
//! # Dioptre <-> ramp
//! The calibration's map `D = focus_offset_d(x, y) + focus_gain_d_per_cpx * nu`
//! (`docs/physics.md#object-depth-and-the-ramp-to-dioptre-map`;
//! `nu` in cycles per SLM pixel; field terms, when the calibration has them, shift the offset with
//! the sensor position `(x, y) = (col, row)` relative to the image centre). It is affine, so the
//! inverse is exact. The *usable* range is where the pupil throughput
//! (`docs/physics.md#aperture-and-throughput`: the stop
//! disk of radius R2 intersected with CP1's image of radius R1 shifted by `s = lambda f0 nu`,
//! [`overlap_throughput`]) stays at or above a floor, and `|nu|` stays within the finest ramp the
//! SLM shows well (`max_ramp_cpx`, 0.25 = 4-pixel periods by default).
//!
//! # Grey <-> phase
//! A phase-only SLM shows phase `phi(g)` at grey `g`. From a measurement (CSV `grey,phase_rad` at a
//! stated wavelength) or a linear model (`2 pi` at grey `G` at the design wavelength). The phase
//! of a fixed optical path scales as `1 / lambda`, so for another wavelength `phi_l(g) =
//! phi_m(g) * lambda_m / lambda`. The response must be non-decreasing and reach `2 pi`; the table
//! maps each of `2^12` phase bins to the grey whose (linearly interpolated) response is nearest,
//! among greys up to the first that reaches `2 pi` (a virtual grey 256, one extrapolated step past 255, counts:
//! the linear model with `2 pi` at grey 256 covers the whole cycle).
//!
//! # Provenance
//! Every output names its calibration by the SHA-256 of the calibration file's bytes (or
//! `"nominal"`), the wavelength and the ranges: a header in CSV (`# key=value` lines), fields in
//! JSON, and a sidecar `<file>.json` next to a `.npy` (the `.npy` header cannot carry extra keys).
//! I/O lives in the CLI; this module only builds the tables and their text/byte forms.

use crate::calibration::Calibration;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use svaf_model::slm::PhaseLut;
use svaf_model::OpticsConfig;

/// Errors of the LUT builders, naming the offending input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LutError {
    #[error("calibration `{field}` is not identified: expected a value to build the dioptre map")]
    NotIdentified { field: String },
    #[error("{source_name}: line {line}: {what}: expected {expected}, got `{got}`")]
    Parse {
        source_name: String,
        line: usize,
        what: String,
        expected: String,
        got: String,
    },
    #[error(
        "{source_name}: phase response is not monotone: grey {grey} has {got:.4} rad after \
         {prev:.4} rad; expected a non-decreasing response"
    )]
    NotMonotone {
        source_name: String,
        grey: f64,
        got: f64,
        prev: f64,
    },
    #[error(
        "{source_name}: phase response reaches only {got:.4} rad at {wavelength_m:e} m; expected \
         at least 2 pi = 6.2832 rad"
    )]
    Short2Pi {
        source_name: String,
        got: f64,
        wavelength_m: f64,
    },
    #[error("parameter `{name}` = {got} is out of range: expected {expected}")]
    OutOfRange {
        name: String,
        got: f64,
        expected: String,
    },
    #[error("no usable range: throughput at rest is {got:.3}, below the floor {floor:.3}")]
    NoUsableRange { got: f64, floor: f64 },
}

/// SHA-256 of `bytes` as lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

pub use svaf_model::aperture::disk_intersection_area as disk_overlap_area;

/// Pupil throughput at ramp `nu_cpx` (cycles per SLM pixel) and `wavelength_m`: the area of the
/// stop disk (R2) intersected with CP1's image (R1) shifted by `|s| = lambda f0 |nu| / pitch`,
/// relative to the same at `nu = 0` (`docs/physics.md#aperture-and-throughput`). Uses
/// `cp1_radius_m` for R1 when given.
pub fn overlap_throughput(
    optics: &OpticsConfig,
    cp1_radius_m: Option<f64>,
    nu_cpx: f64,
    wavelength_m: f64,
) -> f64 {
    let r1 = cp1_radius_m.unwrap_or(optics.plate_aperture_radius_m);
    let r2 = optics.stop_radius_m;
    let s = optics.shift_m(nu_cpx, wavelength_m).abs();
    disk_overlap_area(r1, r2, s) / disk_overlap_area(r1, r2, 0.0)
}

/// The affine dioptre <-> ramp map with its field terms.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DioptreMap {
    pub focus_offset_d: f64,
    pub focus_gain_d_per_cpx: f64,
    /// Field terms of the offset (0 when the calibration has none): dioptres per pixel along x,
    /// along y, per pixel^2 of radius; relative to `centre_px`.
    pub tilt_x_d_per_px: f64,
    pub tilt_y_d_per_px: f64,
    pub curvature_d_per_px2: f64,
    pub centre_px: (f64, f64),
}

impl DioptreMap {
    /// From a calibration. Errors when offset or gain is not identified.
    pub fn from_calibration(c: &Calibration) -> Result<Self, LutError> {
        let ni = |f: &str| LutError::NotIdentified { field: f.into() };
        let ft = &c.field_terms;
        let v = |e: &Option<crate::calibration::Estimate>| e.and_then(|e| e.value()).unwrap_or(0.0);
        let centre_px = ft
            .sensor_size_px
            .map(|(w, h)| ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0))
            .unwrap_or((0.0, 0.0));
        let m = Self {
            focus_offset_d: c
                .parameters
                .focus_offset_d
                .value()
                .ok_or_else(|| ni("parameters.focus_offset_d"))?,
            focus_gain_d_per_cpx: c
                .parameters
                .focus_gain_d_per_cpx
                .value()
                .ok_or_else(|| ni("parameters.focus_gain_d_per_cpx"))?,
            tilt_x_d_per_px: v(&ft.focus_tilt_x_d_per_px),
            tilt_y_d_per_px: v(&ft.focus_tilt_y_d_per_px),
            curvature_d_per_px2: v(&ft.field_curvature_d_per_px2),
            centre_px,
        };
        if !(m.focus_gain_d_per_cpx.is_finite() && m.focus_gain_d_per_cpx != 0.0) {
            return Err(LutError::OutOfRange {
                name: "parameters.focus_gain_d_per_cpx".into(),
                got: m.focus_gain_d_per_cpx,
                expected: "a finite non-zero gain".into(),
            });
        }
        Ok(m)
    }

    /// Whether the map has field terms.
    pub fn has_field_terms(&self) -> bool {
        self.tilt_x_d_per_px != 0.0
            || self.tilt_y_d_per_px != 0.0
            || self.curvature_d_per_px2 != 0.0
    }

    /// Focus offset (dioptres) at sensor pixel `(x, y)`.
    pub fn offset_at(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.centre_px.0, y - self.centre_px.1);
        self.focus_offset_d
            + self.tilt_x_d_per_px * dx
            + self.tilt_y_d_per_px * dy
            + self.curvature_d_per_px2 * (dx * dx + dy * dy)
    }

    /// Ramp (cycles per SLM pixel) focusing at `d` dioptres at the image centre.
    pub fn ramp(&self, d: f64) -> f64 {
        (d - self.focus_offset_d) / self.focus_gain_d_per_cpx
    }

    /// Ramp focusing at `d` dioptres at sensor pixel `(x, y)`.
    pub fn ramp_at(&self, d: f64, x: f64, y: f64) -> f64 {
        (d - self.offset_at(x, y)) / self.focus_gain_d_per_cpx
    }

    /// Focus (dioptres) of ramp `nu` at the image centre.
    pub fn focus(&self, nu: f64) -> f64 {
        self.focus_offset_d + self.focus_gain_d_per_cpx * nu
    }

    /// The pattern generator's centre map.
    pub fn ramp_map(&self) -> crate::pattern::RampMap {
        crate::pattern::RampMap {
            offset_d: self.focus_offset_d,
            gain_d_per_cpx: self.focus_gain_d_per_cpx,
            field: self
                .has_field_terms()
                .then_some(crate::pattern::FieldOffset {
                    tilt_x_d_per_px: self.tilt_x_d_per_px,
                    tilt_y_d_per_px: self.tilt_y_d_per_px,
                    curvature_d_per_px2: self.curvature_d_per_px2,
                    centre_px: self.centre_px,
                }),
        }
    }
}

/// Usable ramp range: `|nu| <= nu_max` where throughput >= `floor` and `|nu| <= max_ramp_cpx`.
pub fn usable_ramp_max(
    optics: &OpticsConfig,
    cp1_radius_m: Option<f64>,
    wavelength_m: f64,
    floor: f64,
    max_ramp_cpx: f64,
) -> Result<f64, LutError> {
    if !(0.0..1.0).contains(&floor) {
        return Err(LutError::OutOfRange {
            name: "throughput floor".into(),
            got: floor,
            expected: "a fraction in [0, 1)".into(),
        });
    }
    if !(max_ramp_cpx > 0.0 && max_ramp_cpx <= 0.5) {
        return Err(LutError::OutOfRange {
            name: "max_ramp_cpx".into(),
            got: max_ramp_cpx,
            expected: "(0, 0.5] cycles per pixel".into(),
        });
    }
    let t = |nu: f64| overlap_throughput(optics, cp1_radius_m, nu, wavelength_m);
    if t(max_ramp_cpx) >= floor {
        return Ok(max_ramp_cpx);
    }
    // Throughput falls monotonically with |nu|: bisection.
    let (mut lo, mut hi) = (0.0, max_ramp_cpx);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if t(mid) >= floor {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(lo)
}

/// Provenance carried by every LUT output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// SHA-256 of the calibration file, or `"nominal"`.
    pub calibration_sha256: String,
    /// Path of the calibration file as given (informational).
    pub calibration_path: Option<String>,
    pub wavelength_m: f64,
    pub tool: String,
}

/// One row of the dioptre table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DioptreRow {
    pub dioptre_d: f64,
    pub ramp_cycles_per_px: f64,
    /// `1 / |nu|` (infinite at rest).
    pub period_px: f64,
    pub throughput: f64,
}

/// The dioptre <-> ramp table over the usable range.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DioptreLut {
    pub schema: String,
    pub provenance: Provenance,
    pub map: DioptreMap,
    pub throughput_floor: f64,
    pub max_ramp_cpx: f64,
    /// Usable ramp range (cycles per SLM pixel), low to high.
    pub usable_ramp_cpx: (f64, f64),
    /// Usable focus range (dioptres), low to high.
    pub usable_range_d: (f64, f64),
    pub rows: Vec<DioptreRow>,
}

impl DioptreLut {
    /// Build with `samples >= 2` rows evenly spaced in dioptres over the usable range.
    pub fn build(
        cal: &Calibration,
        provenance: Provenance,
        throughput_floor: f64,
        max_ramp_cpx: f64,
        samples: usize,
    ) -> Result<Self, LutError> {
        let map = DioptreMap::from_calibration(cal)?;
        let r1 = cal.parameters.cp1_radius_m.value();
        let wl = provenance.wavelength_m;
        let t0 = overlap_throughput(&cal.optics, r1, 0.0, wl);
        if t0 < throughput_floor {
            return Err(LutError::NoUsableRange {
                got: t0,
                floor: throughput_floor,
            });
        }
        let nu_max = usable_ramp_max(&cal.optics, r1, wl, throughput_floor, max_ramp_cpx)?;
        let (d_a, d_b) = (map.focus(-nu_max), map.focus(nu_max));
        let (d_lo, d_hi) = (d_a.min(d_b), d_a.max(d_b));
        let n = samples.max(2);
        let rows = (0..n)
            .map(|k| {
                let d = d_lo + (d_hi - d_lo) * k as f64 / (n - 1) as f64;
                let nu = map.ramp(d);
                DioptreRow {
                    dioptre_d: d,
                    ramp_cycles_per_px: nu,
                    period_px: if nu == 0.0 {
                        f64::INFINITY
                    } else {
                        1.0 / nu.abs()
                    },
                    throughput: overlap_throughput(&cal.optics, r1, nu, wl),
                }
            })
            .collect();
        Ok(Self {
            schema: "svaf-dioptre-lut".into(),
            provenance,
            map,
            throughput_floor,
            max_ramp_cpx,
            usable_ramp_cpx: (-nu_max, nu_max),
            usable_range_d: (d_lo, d_hi),
            rows,
        })
    }

    /// CSV with a `# key=value` provenance header.
    pub fn to_csv(&self) -> String {
        let mut s = provenance_header(&self.provenance);
        s.push_str(&format!(
            "# throughput_floor={}\n# usable_range_d={},{}\n# usable_ramp_cpx={},{}\n",
            self.throughput_floor,
            self.usable_range_d.0,
            self.usable_range_d.1,
            self.usable_ramp_cpx.0,
            self.usable_ramp_cpx.1
        ));
        s.push_str("dioptre_d,ramp_cycles_per_px,period_px,throughput\n");
        for r in &self.rows {
            s.push_str(&format!(
                "{:.6},{:.9},{:.6},{:.6}\n",
                r.dioptre_d, r.ramp_cycles_per_px, r.period_px, r.throughput
            ));
        }
        s
    }

    /// Rows as an `n x 4` array (columns as in the CSV).
    pub fn to_array(&self) -> ndarray::Array2<f64> {
        ndarray::Array2::from_shape_fn((self.rows.len(), 4), |(i, j)| {
            let r = &self.rows[i];
            [r.dioptre_d, r.ramp_cycles_per_px, r.period_px, r.throughput][j]
        })
    }
}

fn provenance_header(p: &Provenance) -> String {
    format!(
        "# calibration_sha256={}\n# calibration_path={}\n# wavelength_m={:e}\n# tool={}\n",
        p.calibration_sha256,
        p.calibration_path.as_deref().unwrap_or("-"),
        p.wavelength_m,
        p.tool
    )
}

/// A grey-level phase response.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhaseResponse {
    /// Grey levels (increasing) and phases (radians) at `wavelength_m`.
    pub grey: Vec<f64>,
    pub phase_rad: Vec<f64>,
    pub wavelength_m: f64,
    /// Where it came from (a file name, or `"linear"`).
    pub source_name: String,
}

impl PhaseResponse {
    /// Linear model: phase `2 pi * g / two_pi_grey` at `wavelength_m`.
    pub fn linear(two_pi_grey: f64, wavelength_m: f64) -> Result<Self, LutError> {
        if !(two_pi_grey > 1.0 && two_pi_grey <= 256.0) {
            return Err(LutError::OutOfRange {
                name: "two_pi_grey".into(),
                got: two_pi_grey,
                expected: "a grey level in (1, 256]".into(),
            });
        }
        let grey: Vec<f64> = (0..256).map(|g| g as f64).collect();
        let phase_rad = grey
            .iter()
            .map(|g| std::f64::consts::TAU * g / two_pi_grey)
            .collect();
        Ok(Self {
            grey,
            phase_rad,
            wavelength_m,
            source_name: "linear".into(),
        })
    }

    /// Parse a CSV of `grey,phase_rad` (a header line and `#` comments allowed), measured at
    /// `wavelength_m`. Checks monotonicity.
    pub fn from_csv(text: &str, source_name: &str, wavelength_m: f64) -> Result<Self, LutError> {
        let mut grey = Vec::new();
        let mut phase = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let l = line.trim();
            if l.is_empty() || l.starts_with('#') {
                continue;
            }
            let f: Vec<&str> = l.split(',').map(|s| s.trim()).collect();
            let parse = |s: &str, what: &str| -> Result<f64, LutError> {
                s.parse::<f64>().map_err(|_| LutError::Parse {
                    source_name: source_name.into(),
                    line: i + 1,
                    what: what.into(),
                    expected: "a number".into(),
                    got: s.into(),
                })
            };
            if f.len() != 2 {
                return Err(LutError::Parse {
                    source_name: source_name.into(),
                    line: i + 1,
                    what: "columns".into(),
                    expected: "2 columns `grey,phase_rad`".into(),
                    got: l.into(),
                });
            }
            if grey.is_empty() && phase.is_empty() && f[0].parse::<f64>().is_err() {
                continue; // header
            }
            let g = parse(f[0], "grey")?;
            let p = parse(f[1], "phase_rad")?;
            if !(0.0..=255.0).contains(&g) {
                return Err(LutError::Parse {
                    source_name: source_name.into(),
                    line: i + 1,
                    what: "grey".into(),
                    expected: "a grey level in 0..=255".into(),
                    got: f[0].into(),
                });
            }
            grey.push(g);
            phase.push(p);
        }
        if grey.len() < 2 {
            return Err(LutError::Parse {
                source_name: source_name.into(),
                line: text.lines().count(),
                what: "rows".into(),
                expected: "at least 2 data rows".into(),
                got: grey.len().to_string(),
            });
        }
        let r = Self {
            grey,
            phase_rad: phase,
            wavelength_m,
            source_name: source_name.into(),
        };
        r.check_monotone()?;
        Ok(r)
    }

    fn check_monotone(&self) -> Result<(), LutError> {
        for k in 1..self.grey.len() {
            if self.grey[k] <= self.grey[k - 1] {
                return Err(LutError::NotMonotone {
                    source_name: self.source_name.clone(),
                    grey: self.grey[k],
                    got: self.phase_rad[k],
                    prev: self.phase_rad[k - 1],
                });
            }
            if self.phase_rad[k] < self.phase_rad[k - 1] {
                return Err(LutError::NotMonotone {
                    source_name: self.source_name.clone(),
                    grey: self.grey[k],
                    got: self.phase_rad[k],
                    prev: self.phase_rad[k - 1],
                });
            }
        }
        Ok(())
    }

    /// Phase (radians) at grey `g` (linear interpolation, clamped) for `wavelength_m`.
    pub fn phase_at(&self, g: f64, wavelength_m: f64) -> f64 {
        let scale = self.wavelength_m / wavelength_m;
        let n = self.grey.len();
        let p = if g <= self.grey[0] {
            self.phase_rad[0]
        } else if g >= self.grey[n - 1] {
            self.phase_rad[n - 1]
        } else {
            let k = self.grey.partition_point(|&x| x <= g);
            let (g0, g1) = (self.grey[k - 1], self.grey[k]);
            let (p0, p1) = (self.phase_rad[k - 1], self.phase_rad[k]);
            p0 + (p1 - p0) * (g - g0) / (g1 - g0)
        };
        p * scale
    }

    /// The 12-bit phase -> grey table at `wavelength_m` (see the module notes).
    pub fn to_phase_lut(&self, wavelength_m: f64) -> Result<PhaseLut, LutError> {
        self.check_monotone()?;
        // Greys 0..=255 and a virtual grey 256, one step past the last (extrapolated): a
        // response that would reach 2 pi there covers the whole cycle (2 pi wraps to 0).
        let mut resp: Vec<f64> = (0..256)
            .map(|g| self.phase_at(g as f64, wavelength_m))
            .collect();
        resp.push(2.0 * resp[255] - resp[254]);
        let base = resp[0];
        let rel: Vec<f64> = resp.iter().map(|p| p - base).collect();
        let tau = std::f64::consts::TAU;
        let last = rel
            .iter()
            .position(|&p| p >= tau - 1e-9)
            .ok_or(LutError::Short2Pi {
                source_name: self.source_name.clone(),
                got: rel[255],
                wavelength_m,
            })?;
        // Greys 0..last cover [0, 2 pi); grey `last` is 2 pi = 0 again, so nearest-to-2pi wraps to 0.
        let usable = &rel[..=last];
        PhaseLut::from_fn(12, |c| {
            let target = c * tau;
            let k = usable.partition_point(|&p| p < target);
            let cand = [k.saturating_sub(1), k.min(last)];
            let best = cand
                .iter()
                .copied()
                .min_by(|&a, &b| {
                    (usable[a] - target)
                        .abs()
                        .total_cmp(&(usable[b] - target).abs())
                })
                .unwrap_or(0);
            if best == last {
                0
            } else {
                best as u8
            }
        })
        .map_err(|e| LutError::OutOfRange {
            name: "phase lut".into(),
            got: f64::NAN,
            expected: e.to_string(),
        })
    }
}

/// The grey <-> phase table document (JSON) and its CSV form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GreyLut {
    pub schema: String,
    pub provenance: Provenance,
    pub response_source: String,
    pub response_wavelength_m: f64,
    /// Grey 0..=255 and its phase (radians) at the provenance wavelength.
    pub phase_rad: Vec<f64>,
    /// Phase bin `k` of `2^12` (centre `(k + 0.5) / 4096` cycles) -> grey.
    pub phase_to_grey: Vec<u8>,
}

impl GreyLut {
    /// Read `path` strictly ([`crate::json`]: `schema` "svaf-grey-lut" first, unknown keys
    /// refused) and check the table's length (`2^12` entries).
    pub fn load(path: &std::path::Path) -> Result<Self, crate::json::JsonError> {
        let g: GreyLut = crate::json::read(path, "svaf-grey-lut", &[])?;
        if g.phase_to_grey.len() != 1 << 12 {
            return Err(crate::json::key_error(
                path,
                "phase_to_grey",
                "4096 entries",
                format!("{} entries", g.phase_to_grey.len()),
            ));
        }
        Ok(g)
    }

    pub fn build(resp: &PhaseResponse, provenance: Provenance) -> Result<Self, LutError> {
        let wl = provenance.wavelength_m;
        let lut = resp.to_phase_lut(wl)?;
        Ok(Self {
            schema: "svaf-grey-lut".into(),
            response_source: resp.source_name.clone(),
            response_wavelength_m: resp.wavelength_m,
            phase_rad: (0..256).map(|g| resp.phase_at(g as f64, wl)).collect(),
            phase_to_grey: lut.table().to_vec(),
            provenance,
        })
    }

    /// The table for the pattern generator.
    pub fn phase_lut(&self) -> Result<PhaseLut, LutError> {
        PhaseLut::new(12, self.phase_to_grey.clone()).map_err(|e| LutError::OutOfRange {
            name: "phase_to_grey".into(),
            got: self.phase_to_grey.len() as f64,
            expected: e.to_string(),
        })
    }

    /// CSV `grey,phase_rad` with the provenance header.
    pub fn to_csv(&self) -> String {
        let mut s = provenance_header(&self.provenance);
        s.push_str(&format!(
            "# response_source={}\n# response_wavelength_m={:e}\n",
            self.response_source, self.response_wavelength_m
        ));
        s.push_str("grey,phase_rad\n");
        for (g, p) in self.phase_rad.iter().enumerate() {
            s.push_str(&format!("{g},{p:.6}\n"));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prov() -> Provenance {
        Provenance {
            calibration_sha256: "nominal".into(),
            calibration_path: None,
            wavelength_m: 530e-9,
            tool: "test".into(),
        }
    }

    #[test]
    fn overlap_matches_equal_radius_formula_and_brute_force() {
        let r = 1.0;
        for d in [0.0, 0.3, 0.9, 1.5, 2.0, 2.5] {
            let x: f64 = d / (2.0 * r);
            let f = if x >= 1.0 {
                0.0
            } else {
                (2.0 / std::f64::consts::PI) * (x.acos() - x * (1.0 - x * x).sqrt())
            };
            let a = disk_overlap_area(r, r, d) / (std::f64::consts::PI * r * r);
            assert!((a - f).abs() < 1e-12, "d={d}: {a} vs {f}");
        }
        // Unequal radii against a grid count.
        let (r1, r2, d) = (1.0, 0.7, 0.8);
        let n = 1000;
        let mut hits = 0usize;
        for i in 0..n {
            for j in 0..n {
                let x = -1.0 + 2.0 * (i as f64 + 0.5) / n as f64;
                let y = -1.0 + 2.0 * (j as f64 + 0.5) / n as f64;
                if x * x + y * y <= r1 * r1 && (x - d).powi(2) + y * y <= r2 * r2 {
                    hits += 1;
                }
            }
        }
        let brute = hits as f64 * 4.0 / (n * n) as f64;
        assert!((disk_overlap_area(r1, r2, d) - brute).abs() < 2e-3);
    }

    #[test]
    fn dioptre_lut_round_trips_and_respects_the_floor() {
        let cal = Calibration::nominal(OpticsConfig::prototype(), 2.0);
        let lut = DioptreLut::build(&cal, prov(), 0.76, 0.25, 41).unwrap();
        for r in &lut.rows {
            assert!(r.throughput >= 0.76 - 1e-9);
            assert!((lut.map.focus(r.ramp_cycles_per_px) - r.dioptre_d).abs() < 1e-12);
        }
        let (lo, hi) = lut.usable_ramp_cpx;
        assert!(lo < 0.0 && hi > 0.0 && hi <= 0.25);
        let t_edge = overlap_throughput(&cal.optics, None, hi, 530e-9);
        assert!(t_edge >= 0.76 - 1e-9);
        if hi < 0.25 {
            assert!((t_edge - 0.76).abs() < 1e-6, "{t_edge}");
        }
        let csv = lut.to_csv();
        assert!(csv.starts_with("# calibration_sha256=nominal"));
        assert_eq!(csv.lines().filter(|l| !l.starts_with('#')).count(), 42);
        assert_eq!(lut.to_array().dim(), (41, 4));
    }

    #[test]
    fn grey_lut_from_linear_and_csv() {
        let r = PhaseResponse::linear(256.0, 530e-9).unwrap();
        let lut = r.to_phase_lut(530e-9).unwrap();
        // Bin k (centre (k+0.5)/4096 cycles) -> grey nearest 256 * c.
        for k in (0..4096).step_by(97) {
            let c = (k as f64 + 0.5) / 4096.0;
            let want = ((c * 256.0).round() as i64 % 256) as u8;
            assert_eq!(lut.table()[k], want, "bin {k}");
        }
        // A measured, non-linear response reaching 2 pi at 600 nm; used at 530 nm.
        let csv: String = std::iter::once("grey,phase_rad\n".to_string())
            .chain((0..=255).step_by(5).map(|g| {
                let x = g as f64 / 255.0;
                format!("{g},{}\n", 7.0 * x.powf(1.3))
            }))
            .collect();
        let m = PhaseResponse::from_csv(&csv, "resp.csv", 600e-9).unwrap();
        let lut = m.to_phase_lut(530e-9).unwrap();
        // Each bin's grey reproduces the wanted phase to within one grey step of the response.
        for k in (0..4096).step_by(61) {
            let want = (k as f64 + 0.5) / 4096.0 * std::f64::consts::TAU;
            let g = lut.table()[k] as f64;
            let got = m.phase_at(g, 530e-9);
            let step = m.phase_at(g + 1.0, 530e-9) - m.phase_at((g - 1.0).max(0.0), 530e-9);
            let d = (got - want)
                .abs()
                .min((got - want + std::f64::consts::TAU).abs());
            assert!(
                d <= step.max(0.05),
                "bin {k}: grey {g} phase {got} want {want}"
            );
        }
        // Too short at a longer wavelength (phase scales as 1/lambda): 7 rad * 600/800 < 2 pi.
        assert!(matches!(
            m.to_phase_lut(800e-9),
            Err(LutError::Short2Pi { .. })
        ));
        let bad = "0,0\n10,1\n20,0.5\n";
        assert!(matches!(
            PhaseResponse::from_csv(bad, "bad.csv", 530e-9),
            Err(LutError::NotMonotone { .. })
        ));
        assert!(matches!(
            PhaseResponse::from_csv("0,0\nx,1\n", "p.csv", 530e-9),
            Err(LutError::Parse { line: 2, .. })
        ));
    }

    #[test]
    fn sha_is_hex() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
