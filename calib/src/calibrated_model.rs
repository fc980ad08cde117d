//! The calibrated model: the system parameters a `calib.json` describes, at a point of the
//! sensor, ready for `svaf_model`'s PSF models.
//!
//! A calibration's parameters are in object dioptres and its `optics` holds the fitted objective
//! (`objective_focal_m` = nominal × sqrt(`object_defocus_scale`)), so the nominal model's
//! `(k D, k offset, k gain)` of the fit is the calibration's optics at `(D, offset, gain)`
//! exactly (`docs/physics.md`, "How the fit carries it"). Field dependence, when the calibration
//! has it: the Seidel Zernike field terms of a dot grid at the source's field position
//! ([`crate::fit::field::dot_zernike`]); otherwise the focus tilt and curvature terms move the
//! focus offset.

use crate::calibration::Calibration;
use crate::fit::field::{dot_zernike, FieldFrame, FieldModel, Seidel};
use svaf_model::{OpticsConfig, SystemParams};

/// Why a calibration cannot give a model.
#[derive(Debug, thiserror::Error)]
pub enum CalibratedModelError {
    /// A parameter the PSF needs is not identified.
    #[error("parameter `{name}` is not identifiable in this calibration; the PSF needs it")]
    NotIdentifiable { name: String },
    /// A Zernike key that is not a Noll index.
    #[error("parameters.zernike: key `{key}` is not a Noll index (expected a whole number >= 1)")]
    BadNoll { key: String },
    /// A source position without the sensor size the field terms refer to.
    #[error("field_terms: a source position needs `sensor_size_px`, which this calibration lacks")]
    NoSensorSize,
}

/// The calibrated optics, system parameters and their Noll list at `source_xy` (sensor pixels,
/// x = column; `None`: the field centre).
pub fn calibrated_system(
    cal: &Calibration,
    source_xy: Option<[f64; 2]>,
) -> Result<(OpticsConfig, SystemParams, Vec<usize>), CalibratedModelError> {
    let p = &cal.parameters;
    let need = |name: &str, e: &crate::calibration::Estimate| {
        e.value()
            .ok_or_else(|| CalibratedModelError::NotIdentifiable { name: name.into() })
    };
    let mut statics: Vec<(usize, f64)> = Vec::new();
    for (k, e) in &p.zernike {
        let j = k
            .parse::<usize>()
            .ok()
            .filter(|j| *j >= 1)
            .ok_or_else(|| CalibratedModelError::BadNoll { key: k.clone() })?;
        statics.push((j, need(&format!("zernike.{k}"), e)?));
    }
    statics.sort_by_key(|(j, _)| *j);
    let ft = &cal.field_terms;
    let field_coef: Option<Vec<f64>> = if ft.zernike_field_waves.is_empty() {
        None
    } else {
        Some(
            Seidel
                .names()
                .iter()
                .map(|n| {
                    ft.zernike_field_waves
                        .get(*n)
                        .and_then(|e| e.value())
                        .unwrap_or(0.0)
                })
                .collect(),
        )
    };
    let mut noll: Vec<usize> = statics.iter().map(|(j, _)| *j).collect();
    if field_coef.is_some() {
        for j in Seidel.noll() {
            if !noll.contains(&j) {
                noll.push(j);
            }
        }
        noll.sort_unstable();
    }
    let waves: Vec<f64> = noll
        .iter()
        .map(|j| {
            statics
                .iter()
                .find(|(s, _)| s == j)
                .map_or(0.0, |(_, v)| *v)
        })
        .collect();
    let mut offset = need("focus_offset_d", &p.focus_offset_d)?;
    let mut zernike_waves = waves.clone();
    if let Some(xy) = source_xy {
        let (cols, rows) = ft
            .sensor_size_px
            .ok_or(CalibratedModelError::NoSensorSize)?;
        let frame = FieldFrame::of_image(cols, rows);
        if let Some(coef) = &field_coef {
            let h_max = ft.field_radius_px.unwrap_or(frame.h_max_px);
            let h = [
                (xy[0] - frame.centre_px[0]) / h_max,
                (xy[1] - frame.centre_px[1]) / h_max,
            ];
            zernike_waves = dot_zernike(&Seidel, &noll, &waves, coef, h);
        } else {
            let (dx, dy) = (xy[0] - frame.centre_px[0], xy[1] - frame.centre_px[1]);
            let v = |e: &Option<crate::calibration::Estimate>| {
                e.as_ref().and_then(|e| e.value()).unwrap_or(0.0)
            };
            offset += v(&ft.focus_tilt_x_d_per_px) * dx
                + v(&ft.focus_tilt_y_d_per_px) * dy
                + v(&ft.field_curvature_d_per_px2) * (dx * dx + dy * dy);
        }
    }
    let sys = SystemParams {
        c0_m2: need("c0_m2", &p.c0_m2)?,
        focus_offset_d: offset,
        focus_gain_d_per_cpx: need("focus_gain_d_per_cpx", &p.focus_gain_d_per_cpx)?,
        plate_rotation_rad: need("plate_rotation_rad", &p.plate_rotation_rad)?,
        cp1_radius_m: need("cp1_radius_m", &p.cp1_radius_m)?,
        zernike_waves,
    };
    Ok((cal.optics, sys, noll))
}
