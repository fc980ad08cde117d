//! The chart of `--sections cdaf-study` (`cdaf_accuracy.png`): depth RMSE and all-in-focus
//! PSNR against the number of captures, one colour per scene, the 2-capture variant paler.

use super::charts::{png_bytes, register_font};
use super::study_cdaf::Run;
use anyhow::{anyhow, Result};
use plotters::prelude::*;
use svaf_autofocus::cdaf::Variant;

/// Chart size (px).
const W: u32 = 1200;
const H: u32 = 500;

fn style(run: &Run, scenes: &[String]) -> ShapeStyle {
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    let ci = scenes.iter().position(|s| *s == run.scene).unwrap_or(0);
    let col = colours[ci % colours.len()];
    if run.variant == Variant::ThreeCapture {
        col.stroke_width(2)
    } else {
        col.mix(0.5).stroke_width(2)
    }
}

/// PNG bytes of the chart.
pub fn draw(runs: &[Run]) -> Result<Vec<u8>> {
    register_font();
    let mut buf = vec![0u8; (W * H * 3) as usize];
    draw_into(&mut buf, runs).map_err(|e| anyhow!("cdaf chart: {e}"))?;
    png_bytes(buf, W, H)
}

fn draw_into(buf: &mut [u8], runs: &[Run]) -> Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(buf, (W, H)).into_drawing_area();
    root.fill(&WHITE)?;
    let (l, r) = root.split_horizontally(600);
    let max_caps = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.captures))
        .max()
        .unwrap_or(15) as f64
        + 1.0;
    let max_rmse = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.depth_rmse_d))
        .fold(0.0, f64::max)
        * 1.1;
    let mut scenes: Vec<String> = runs.iter().map(|r| r.scene.clone()).collect();
    scenes.dedup();
    let mut c = ChartBuilder::on(&l)
        .caption("depth RMSE vs captures", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_caps, 0.0..max_rmse.max(1e-6))?;
    c.configure_mesh()
        .x_desc("captures")
        .y_desc("RMSE (D)")
        .draw()?;
    for run in runs {
        let st = style(run, &scenes);
        let pts: Vec<(f64, f64)> = run
            .acc
            .iter()
            .map(|a| (a.captures as f64, a.depth_rmse_d))
            .collect();
        let cap = if run.variant == Variant::ThreeCapture {
            "3-cap"
        } else {
            "2-cap"
        };
        c.draw_series(LineSeries::new(pts.clone(), st))?
            .label(format!("{} {cap}", run.scene))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], st));
        c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, st.filled())))?;
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 11))
        .draw()?;
    let (pmin, pmax) = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.aif_psnr_db))
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let mut c = ChartBuilder::on(&r)
        .caption("all-in-focus PSNR vs oracle", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_caps, (pmin - 1.0)..(pmax + 1.0))?;
    c.configure_mesh()
        .x_desc("captures")
        .y_desc("PSNR (dB)")
        .draw()?;
    for run in runs {
        let st = style(run, &scenes);
        let pts: Vec<(f64, f64)> = run
            .acc
            .iter()
            .map(|a| (a.captures as f64, a.aif_psnr_db))
            .collect();
        c.draw_series(LineSeries::new(pts.clone(), st))?;
        c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, st.filled())))?;
    }
    root.present()?;
    Ok(())
}
