//! The range checks of a simulator truth (`Truth::validate`): each returns a message naming the
//! key, the accepted range and the value found.

use crate::budget;
use crate::manifest::Kind;
use crate::simulate::Truth;

/// Most photons (electrons) in a rest-state PSF or a dot: a full well of a large sensor pixel is
/// about 1e5, so 1e12 leaves room for any bench while keeping the Poisson sampler finite.
pub(crate) const MAX_PHOTONS: f64 = 1e12;
/// Most frames of a simulated stack (depths x ramps).
pub(crate) const MAX_FRAMES: usize = 10_000;

fn range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), String> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        return Err(format!(
            "{key}: expected a finite number in [{lo}, {hi}]{unit}, got {v}"
        ));
    }
    Ok(())
}

fn positive(key: &str, v: f64, hi: f64, unit: &str) -> Result<(), String> {
    if !(v.is_finite() && v > 0.0 && v <= hi) {
        return Err(format!(
            "{key}: expected a finite number in (0, {hi}]{unit}, got {v}"
        ));
    }
    Ok(())
}

fn size(e: budget::SizeError) -> String {
    e.to_string()
}

/// See [`Truth::validate`].
pub(crate) fn validate(t: &Truth) -> Result<(), String> {
    if !(1..=16).contains(&t.camera.bit_depth) {
        return Err(format!(
            "camera.bit_depth: expected 1..=16 bits (frames are 16-bit PNG), got {}",
            t.camera.bit_depth
        ));
    }
    t.manifest()
        .optics_config()
        .validate()
        .map_err(|e| format!("[optics], [camera] or [slm]: {e}"))?;
    let full = ((1u64 << t.camera.bit_depth) - 1) as f64;
    let d = &t.detector;
    range(
        "detector.photons",
        d.photons,
        0.0,
        MAX_PHOTONS,
        " electrons",
    )?;
    range(
        "detector.background_photons",
        d.background_photons,
        0.0,
        1e9,
        " electrons per pixel",
    )?;
    range(
        "detector.read_noise_e",
        d.read_noise_e,
        0.0,
        1e4,
        " electrons",
    )?;
    range(
        "detector.dark_offset_adu",
        d.dark_offset_adu,
        0.0,
        full,
        " ADU (the full scale)",
    )?;
    positive(
        "detector.gain_e_per_adu",
        d.gain_e_per_adu,
        1e6,
        " electrons per ADU",
    )?;
    let s = &t.stack;
    budget::check_count("stack.image_size", s.image_size, 8, budget::MAX_CROP_PX).map_err(size)?;
    let pixels = s.image_size * s.image_size;
    if d.hot_pixels > pixels {
        return Err(format!(
            "detector.hot_pixels: expected at most the image's {pixels} pixels, got {}",
            d.hot_pixels
        ));
    }
    for (key, list, lo, hi) in [
        ("stack.depths_d", &s.depths_d, -1000.0, 1000.0),
        ("stack.ramps_cpx", &s.ramps_cpx, -0.5, 0.5),
    ] {
        if list.is_empty() {
            return Err(format!("{key}: expected at least one value, got []"));
        }
        for (i, &v) in list.iter().enumerate() {
            range(&format!("{key}[{i}]"), v, lo, hi, "")?;
        }
    }
    let frames = s.depths_d.len() * s.ramps_cpx.len();
    if frames > MAX_FRAMES {
        return Err(format!(
            "stack: depths_d x ramps_cpx = {frames} frames, expected at most {MAX_FRAMES}"
        ));
    }
    // The frames are held (as 16-bit samples, at most) until the folder is written.
    budget::check_bytes(
        format!("{frames} simulated frames of {0}x{0} pixels", s.image_size),
        budget::bytes_of(&[frames as u64 + 1, pixels as u64, 2]),
    )
    .map_err(|e| e.to_string())?;
    if let Some(xy) = s.source_xy_px {
        for (i, &v) in xy.iter().enumerate() {
            range(&format!("stack.source_xy_px[{i}]"), v, -1e6, 1e6, " px")?;
        }
    }
    let (fft_key, factor, crop) = match (t.kind, &t.grid) {
        (Kind::DotGrid, Some(g)) => (
            "grid.render_fft_factor",
            g.render_fft_factor.unwrap_or(8),
            g.render_crop.unwrap_or(64),
        ),
        _ => (
            "stack.render_fft_factor",
            s.render_fft_factor.unwrap_or(2),
            s.image_size,
        ),
    };
    budget::check_count(fft_key, factor, 2, budget::MAX_FFT_FACTOR).map_err(size)?;
    budget::check_pupil_model(
        ["stack.pupil_n", fft_key, "stack.image_size"],
        s.pupil_n,
        factor * s.pupil_n,
        crop,
    )
    .map_err(size)?;
    if let Some(g) = &t.grid {
        let dots = g.dots[0].saturating_mul(g.dots[1]);
        if dots == 0 || dots > 100_000 {
            return Err(format!(
                "grid.dots: expected 1 to 100000 dots in all, got {}x{}",
                g.dots[0], g.dots[1]
            ));
        }
        positive("grid.spacing_px", g.spacing_px, 1e5, " px")?;
        range("grid.jitter_px", g.jitter_px, 0.0, 1e3, " px")?;
    }
    let p = &t.truth;
    positive("truth.c0_m2", p.c0_m2, 1e3, " m^2")?;
    range(
        "truth.focus_offset_d",
        p.focus_offset_d,
        -1000.0,
        1000.0,
        " D",
    )?;
    range(
        "truth.focus_gain_d_per_cpx",
        p.focus_gain_d_per_cpx,
        -1e4,
        1e4,
        " D per cycle/px",
    )?;
    range(
        "truth.plate_rotation_rad",
        p.plate_rotation_rad,
        -3.2,
        3.2,
        " rad",
    )?;
    positive("truth.cp1_radius_m", p.cp1_radius_m, 1.0, " m")?;
    for (k, &v) in &p.zernike {
        range(&format!("truth.zernike.{k}"), v, -100.0, 100.0, " waves")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> Truth {
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../measurements/psf_stack_truth.toml");
        Truth::load(&p).unwrap()
    }

    #[test]
    fn the_shipped_truths_pass() {
        assert!(validate(&shipped()).is_ok());
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../measurements/dot_grid_truth.toml");
        assert!(Truth::load(&p).is_ok());
    }

    #[test]
    fn each_bad_number_names_its_key() {
        let cases: Vec<(&str, Box<dyn Fn(&mut Truth)>)> = vec![
            (
                "detector.photons",
                Box::new(|t| t.detector.photons = f64::INFINITY),
            ),
            ("detector.photons", Box::new(|t| t.detector.photons = -1e5)),
            ("detector.photons", Box::new(|t| t.detector.photons = 1e300)),
            (
                "detector.read_noise_e",
                Box::new(|t| t.detector.read_noise_e = -5.0),
            ),
            (
                "detector.hot_pixels",
                Box::new(|t| t.detector.hot_pixels = 1_000_000_000),
            ),
            ("stack.pupil_n", Box::new(|t| t.stack.pupil_n = 100_000)),
            (
                "stack.render_fft_factor",
                Box::new(|t| t.stack.render_fft_factor = Some(0)),
            ),
            (
                "stack.depths_d[0]",
                Box::new(|t| t.stack.depths_d[0] = f64::NAN),
            ),
            ("stack.ramps_cpx", Box::new(|t| t.stack.ramps_cpx.clear())),
        ];
        for (key, edit) in cases {
            let mut t = shipped();
            edit(&mut t);
            let e = validate(&t).unwrap_err();
            assert!(e.starts_with(key), "{key}: {e}");
        }
    }
}
