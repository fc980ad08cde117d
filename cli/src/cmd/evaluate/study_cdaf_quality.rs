//! The CDAF study's quality table: per scene and variant, CDAF and the naive
//! superpixel-argmax baseline (`svaf_autofocus::baselines::SuperpixelArgmax`, as many uniform
//! captures as CDAF took, evenly over the working range) by the measures a depth edge cannot
//! dominate (`svaf_autofocus::metrics::quality`), and CDAF's all-in-focus PSNR against the
//! render at the image-optimal focus beside its depth RMSE against the truth.

use super::studies::out;
use anyhow::Result;
use svaf_autofocus::baselines::superpixel_argmax::{even_foci, SuperpixelArgmax};
use svaf_autofocus::cdaf::{CdafOutput, CdafParams};
use svaf_autofocus::metrics::{self, AfQuality};
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::Camera;

/// Stack spacing of the image-optimal focus, dioptres.
const IMAGE_OPTIMAL_STEP_D: f64 = 0.1;
/// Window half-width of the image-optimal focus, pixels.
const IMAGE_OPTIMAL_WINDOW_R: usize = 3;

/// CDAF and the baseline on one scene.
pub(super) struct Quality {
    pub cdaf: AfQuality,
    pub baseline: AfQuality,
    pub baseline_captures: usize,
    /// CDAF's all-in-focus image against the noiseless render at the image-optimal focus, dB.
    pub aif_psnr_vs_image_optimal_db: f64,
}

/// Measure `run` (CDAF with `p` on `scene`) and run the baseline on a fresh camera.
pub(super) fn measure(scene: &Scene, run: &CdafOutput, p: &CdafParams) -> Result<Quality> {
    let (truth, tex) = (&scene.depth_d, &scene.texture);
    let mut cam = super::study_cdaf::camera(scene.clone(), Some(NoiseModel::default()), 7)?;
    let foci = even_foci(cam.working_range_d(), run.captures.max(1));
    let base = SuperpixelArgmax {
        n_segments: p.n_segments,
        compactness: p.compactness,
    }
    .run(&mut cam, &foci)?;
    let opt = metrics::image_optimal_focus(scene, IMAGE_OPTIMAL_WINDOW_R, IMAGE_OPTIMAL_STEP_D)?;
    Ok(Quality {
        cdaf: AfQuality::of(&run.depth_d, truth, tex),
        baseline: AfQuality::of(&base.depth_d, truth, tex),
        baseline_captures: base.captures,
        aif_psnr_vs_image_optimal_db: metrics::psnr(&run.all_in_focus, &opt.render, 1.0),
    })
}

/// The table: one row per scene, variant and method.
pub(super) fn table(o: &mut String, rows: &[(String, &'static str, usize, &Quality)]) {
    out!(o);
    out!(
        o,
        "| scene | variant | method | captures | depth RMSE (D) | RMSE away from depth edges (D) | gross errors (> 0.25 D, textured) | AIF PSNR vs image-optimal (dB) |"
    );
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (scene, variant, captures, q) in rows {
        let line = |m: &str, n: usize, a: &AfQuality, psnr: String| {
            format!(
                "| {scene} | {variant} | {m} | {n} | {:.3} | {:.3} | {:.1} % | {psnr} |",
                a.rmse_d,
                a.rmse_away_from_edges_d,
                100.0 * a.gross_error_share
            )
        };
        let psnr = format!("{:.2}", q.aif_psnr_vs_image_optimal_db);
        out!(o, "{}", line("CDAF", *captures, &q.cdaf, psnr));
        out!(
            o,
            "{}",
            line(
                "superpixel argmax",
                q.baseline_captures,
                &q.baseline,
                "-".into()
            )
        );
    }
}
