//! Image figures (no text): montages of measured, model and residual frames.

use anyhow::{Context, Result};
use svaf_calib::fit::{FitOptions, FitResult, PreparedStack};
use svaf_model::{PsfModel, PupilPsf, Spectrum};

/// `measured | model | residual` rows for up to three frames (the sharpest, the median and the
/// most defocused), each scaled to its measured peak; residuals mid-grey at zero, +-20 % of the
/// peak at full scale. 8-bit grey PNG bytes.
pub fn residuals(stack: &PreparedStack, res: &FitResult, opts: &FitOptions) -> Result<Vec<u8>> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        // The fit's own sampling (its DFT factor), so the figure shows the fitted model.
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    let active: Vec<usize> = (0..stack.frames.len())
        .filter(|&i| !res.excluded.iter().any(|(f, _)| *f == stack.frames[i].file))
        .collect();
    let mut order = active.clone();
    order.sort_by(|a, b| {
        stack.frames[*b]
            .sharpness
            .total_cmp(&stack.frames[*a].sharpness)
    });
    let picks: Vec<usize> = [0, order.len() / 2, order.len() - 1]
        .iter()
        .map(|&k| order[k])
        .collect();
    let n = stack.crop;
    let gap = 4;
    let w = 3 * n + 2 * gap;
    let h = picks.len() * n + (picks.len() - 1) * gap;
    let mut img = image::GrayImage::from_pixel(w as u32, h as u32, image::Luma([255]));
    for (row, &fi) in picks.iter().enumerate() {
        let f = &stack.frames[fi];
        let a = active.iter().position(|&x| x == fi).unwrap();
        let s = res.unpacked.sources[f.source];
        let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
        // The model at the fitted object-space defocus scale (`StackProblem::model_frame_of`).
        let frame = svaf_model::Frame {
            object_d: f.frame.object_d * res.unpacked.object_defocus_scale,
            ..f.frame
        };
        let psf = model.forward(
            &res.unpacked.model_sys,
            &frame,
            centre,
            &mut Default::default(),
        )?;
        let m: Vec<f64> = psf
            .iter()
            .map(|p| res.unpacked.amp[a] * p + res.unpacked.bg[a])
            .collect();
        let peak = f.counts.iter().cloned().fold(1e-9, f64::max);
        for r in 0..n {
            for c in 0..n {
                let i = r * n + c;
                let y = (row * (n + gap) + r) as u32;
                let v = |x: f64| (x / peak * 255.0).clamp(0.0, 255.0) as u8;
                img.put_pixel(c as u32, y, image::Luma([v(f.counts[i])]));
                img.put_pixel((n + gap + c) as u32, y, image::Luma([v(m[i])]));
                let resid =
                    ((f.counts[i] - m[i]) / (0.2 * peak) * 127.5 + 127.5).clamp(0.0, 255.0) as u8;
                img.put_pixel((2 * (n + gap) + c) as u32, y, image::Luma([resid]));
            }
        }
    }
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .context("encoding the residual figure")?;
    Ok(buf.into_inner())
}
