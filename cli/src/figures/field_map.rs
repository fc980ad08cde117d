//! The field map of a dot-grid fit: what each point of the sensor sees, from the fitted static
//! and field (Seidel) terms.
//!
//! Three panels over the sensor, `x` = column to the right, `y` = row down, each with its colour
//! bar and the fitted dot positions marked:
//! - the focus shift of field curvature, `c ((x - cx)^2 + (y - cy)^2)` dioptres with
//!   `c = field_curvature_d_per_px2` (blue-white-red, symmetric about zero);
//! - the astigmatism magnitude `sqrt(z5^2 + z6^2)`, waves;
//! - the coma magnitude `sqrt(z7^2 + z8^2)`, waves;
//!
//! each Zernike the static coefficient plus its field terms at the point
//! ([`svaf_calib::fit::field::dot_zernike`]).

use super::sheet::diverging;
use anyhow::{Context, Result};
use plotters::prelude::*;
use svaf_calib::fit::dotgrid::{DotGridOptions, DotGridResult, PreparedGrid};
use svaf_calib::fit::field::{curvature_d_per_px2, dot_zernike, Seidel};

const PANEL_W: usize = 300;
const MARGIN: usize = 14;
const TITLE_H: usize = 48;
const BAR_H: usize = 56;

/// Sequential colour map (dark blue, teal, green, yellow) at `t` in [0, 1].
pub fn sequential(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 4] = [
        [40.0, 30.0, 110.0],
        [30.0, 140.0, 140.0],
        [110.0, 200.0, 80.0],
        [250.0, 230.0, 40.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mut c = [0u8; 3];
    for k in 0..3 {
        c[k] = (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f).round() as u8;
    }
    c
}

/// The three fields on a `cols x rows` grid of sample points over the image: focus shift (D),
/// astigmatism and coma (waves), row-major.
pub fn sample_fields(
    grid: &PreparedGrid,
    opts: &DotGridOptions,
    res: &DotGridResult,
    cols: usize,
    rows: usize,
) -> [Vec<f64>; 3] {
    let optics = grid.manifest.optics_config();
    let ff = grid.field_frame;
    let (w, h) = grid.image_px;
    let noll = opts.model_noll();
    let curv = curvature_d_per_px2(&optics, res.unpacked.field[0], ff.h_max_px);
    let pick = |z: &[f64], j: usize| noll.iter().position(|&n| n == j).map_or(0.0, |k| z[k]);
    let mut out = [
        vec![0.0; cols * rows],
        vec![0.0; cols * rows],
        vec![0.0; cols * rows],
    ];
    for r in 0..rows {
        for c in 0..cols {
            let xy = [
                (c as f64 + 0.5) / cols as f64 * w as f64 - 0.5,
                (r as f64 + 0.5) / rows as f64 * h as f64 - 0.5,
            ];
            let z = dot_zernike(
                &Seidel,
                &noll,
                &res.unpacked.sys.zernike_waves,
                &res.unpacked.field,
                ff.h(xy),
            );
            let (dx, dy) = (xy[0] - ff.centre_px[0], xy[1] - ff.centre_px[1]);
            let i = r * cols + c;
            out[0][i] = curv * (dx * dx + dy * dy);
            out[1][i] = pick(&z, 5).hypot(pick(&z, 6));
            out[2][i] = pick(&z, 7).hypot(pick(&z, 8));
        }
    }
    out
}

/// The field map as PNG bytes.
pub fn render(grid: &PreparedGrid, opts: &DotGridOptions, res: &DotGridResult) -> Result<Vec<u8>> {
    crate::plot::register_font();
    let (iw, ih) = grid.image_px;
    let pw = PANEL_W;
    let ph = (PANEL_W * ih).div_ceil(iw.max(1)).max(1);
    let fields = sample_fields(grid, opts, res, pw, ph);
    let (w, h) = (MARGIN + 3 * (pw + MARGIN), TITLE_H + ph + BAR_H + MARGIN);
    let mut buf = vec![255u8; w * h * 3];
    let titles = [
        "field curvature: focus shift (D)",
        "astigmatism |z5, z6| (waves)",
        "coma |z7, z8| (waves)",
    ];
    let mut ranges = Vec::new();
    for (p, f) in fields.iter().enumerate() {
        let x0 = MARGIN + p * (pw + MARGIN);
        let lim = f.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12);
        let (lo, hi) = if p == 0 { (-lim, lim) } else { (0.0, lim) };
        ranges.push((lo, hi));
        let colour = |v: f64| {
            if p == 0 {
                diverging(v / lim)
            } else {
                sequential(v / lim)
            }
        };
        let mut put = |x: usize, y: usize, c: [u8; 3]| {
            let i = 3 * (y * w + x);
            buf[i..i + 3].copy_from_slice(&c);
        };
        for r in 0..ph {
            for c in 0..pw {
                put(x0 + c, TITLE_H + r, colour(f[r * pw + c]));
            }
        }
        for c in 0..pw {
            let t = c as f64 / (pw - 1) as f64;
            for y in 0..12 {
                put(x0 + c, TITLE_H + ph + 8 + y, colour(lo + t * (hi - lo)));
            }
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
        let font = |size: i32| ("sans-serif", size).into_font().color(&BLACK);
        root.draw(&Text::new(
            format!(
                "dot-grid field map: {} dots, image {iw}x{ih} px (x right, y down)",
                grid.dots.len()
            ),
            (MARGIN as i32, 6),
            font(16),
        ))?;
        for p in 0..3 {
            let x0 = (MARGIN + p * (pw + MARGIN)) as i32;
            root.draw(&Text::new(titles[p], (x0, 28), font(13)))?;
            for xy in &res.unpacked.dots {
                let px = x0 + (xy[0] / iw as f64 * pw as f64) as i32;
                let py = TITLE_H as i32 + (xy[1] / ih as f64 * ph as f64) as i32;
                root.draw(&Circle::new((px, py), 2, BLACK.stroke_width(1)))?;
            }
            let (lo, hi) = ranges[p];
            let y = (TITLE_H + ph + 24) as i32;
            let fmt = |v: f64| {
                if p == 0 {
                    format!("{v:+.3}")
                } else {
                    format!("{v:.3}")
                }
            };
            root.draw(&Text::new(fmt(lo), (x0, y), font(12)))?;
            root.draw(&Text::new(fmt(hi), (x0 + pw as i32 - 40, y), font(12)))?;
        }
        root.present()?;
    }
    let img = image::RgbImage::from_raw(w as u32, h as u32, buf).context("field map buffer")?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequential_map_runs_from_its_first_to_its_last_stop_monotonically_in_brightness() {
        let luma = |c: [u8; 3]| 0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64;
        let mut last = -1.0;
        for k in 0..=20 {
            let l = luma(sequential(k as f64 / 20.0));
            assert!(l > last, "luma {l} at {k}/20 not above {last}");
            last = l;
        }
        assert_eq!(sequential(f64::NAN), sequential(0.0));
    }
}
