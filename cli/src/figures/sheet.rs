//! A labelled contact sheet of `measured | model | residual` tiles, residuals in σ units.
//!
//! Each tile is one observation (a frame of a stack, a dot of a grid frame): its label (file,
//! object dioptre, ramp, χ²/pixel), then the measured crop and the model (grey, both scaled to the
//! measured peak) and the residual `(measured - model) / σ` on a blue-white-red scale clamped at
//! ±[`SIGMA_RANGE`]; masked pixels are green. Panels are enlarged by whole pixels (nearest
//! neighbour) to at least [`PANEL_MIN_PX`]. Tiles fill rows of a page at least [`MIN_WIDTH_PX`]
//! wide, at most [`ROWS_PER_PAGE`] rows per page, with a title line on top and the colour bar at
//! the bottom of every page.

use anyhow::{Context, Result};
use plotters::prelude::*;

/// The residual colour scale's end, in σ.
pub const SIGMA_RANGE: f64 = 4.0;
/// Smallest panel side, pixels.
pub const PANEL_MIN_PX: usize = 96;
/// Smallest page width, pixels.
pub const MIN_WIDTH_PX: usize = 800;
/// Tile rows per page.
pub const ROWS_PER_PAGE: usize = 8;

const MARGIN: usize = 10;
const PANEL_GAP: usize = 4;
const TILE_GAP: usize = 14;
const LABEL_H: usize = 18;
const HEADER_H: usize = 30;
const FOOTER_H: usize = 64;
const MASKED: [u8; 3] = [40, 170, 60];

/// One observation: an `n x n` crop, row-major.
pub struct Tile {
    pub label: String,
    pub n: usize,
    pub measured: Vec<f64>,
    pub model: Vec<f64>,
    /// Noise σ per pixel (ADU); a pixel whose σ is not finite and positive is masked.
    pub sigma: Vec<f64>,
}

impl Tile {
    /// Mean of `((measured - model) / σ)^2` over the unmasked pixels.
    pub fn chi2_per_px(&self) -> f64 {
        let (mut s, mut k) = (0.0, 0usize);
        for i in 0..self.measured.len() {
            if self.sigma[i].is_finite() && self.sigma[i] > 0.0 {
                let z = (self.measured[i] - self.model[i]) / self.sigma[i];
                s += z * z;
                k += 1;
            }
        }
        if k == 0 {
            f64::NAN
        } else {
            s / k as f64
        }
    }
}

/// Blue (−1) – white (0) – red (+1).
pub fn diverging(t: f64) -> [u8; 3] {
    let t = t.clamp(-1.0, 1.0);
    let f = |x: f64| (255.0 * x).round().clamp(0.0, 255.0) as u8;
    if t < 0.0 {
        [f(1.0 + t), f(1.0 + t), 255]
    } else {
        [255, f(1.0 - t), f(1.0 - t)]
    }
}

struct Layout {
    scale: usize,
    panel: usize,
    tile_w: usize,
    tile_h: usize,
    cols: usize,
    width: usize,
}

fn layout(n: usize) -> Layout {
    let scale = PANEL_MIN_PX.div_ceil(n.max(1));
    let panel = n * scale;
    let tile_w = 3 * panel + 2 * PANEL_GAP;
    let tile_h = LABEL_H + panel;
    let inner = MIN_WIDTH_PX - 2 * MARGIN;
    let cols = inner.div_ceil(tile_w + TILE_GAP).max(1);
    let width = (2 * MARGIN + cols * tile_w + (cols - 1) * TILE_GAP).max(MIN_WIDTH_PX);
    Layout {
        scale,
        panel,
        tile_w,
        tile_h,
        cols,
        width,
    }
}

/// The pages of the sheet as PNG bytes; `title` heads every page (with the page number when
/// there is more than one). Every tile must have the same `n`.
pub fn render(title: &str, tiles: &[Tile]) -> Result<Vec<Vec<u8>>> {
    let n = tiles.first().map_or(1, |t| t.n);
    anyhow::ensure!(
        tiles.iter().all(|t| t.n == n
            && t.measured.len() == n * n
            && t.model.len() == n * n
            && t.sigma.len() == n * n),
        "contact sheet: every tile must be {n}x{n}"
    );
    let l = layout(n);
    let per_page = l.cols * ROWS_PER_PAGE;
    let chunks: Vec<&[Tile]> = if tiles.is_empty() {
        vec![&[]]
    } else {
        tiles.chunks(per_page).collect()
    };
    let pages = chunks.len();
    chunks
        .iter()
        .enumerate()
        .map(|(p, chunk)| {
            let head = if pages > 1 {
                format!("{title} (page {} of {pages})", p + 1)
            } else {
                title.to_string()
            };
            page(&head, chunk, &l)
        })
        .collect()
}

fn page(title: &str, tiles: &[Tile], l: &Layout) -> Result<Vec<u8>> {
    crate::plot::register_font();
    let rows = tiles.len().div_ceil(l.cols).max(1);
    let (w, h) = (
        l.width,
        HEADER_H + rows * l.tile_h + (rows - 1) * TILE_GAP + FOOTER_H + MARGIN,
    );
    let mut buf = vec![255u8; w * h * 3];
    let mut put = |x: usize, y: usize, c: [u8; 3]| {
        let i = 3 * (y * w + x);
        buf[i..i + 3].copy_from_slice(&c);
    };
    let origin = |k: usize| {
        let (r, c) = (k / l.cols, k % l.cols);
        (
            MARGIN + c * (l.tile_w + TILE_GAP),
            HEADER_H + r * (l.tile_h + TILE_GAP),
        )
    };
    for (k, t) in tiles.iter().enumerate() {
        let (x0, y0) = origin(k);
        let peak = t.measured.iter().cloned().fold(1e-9, f64::max);
        let grey = |v: f64| {
            let g = (v / peak * 255.0).round().clamp(0.0, 255.0) as u8;
            [g, g, g]
        };
        for r in 0..t.n {
            for c in 0..t.n {
                let i = r * t.n + c;
                let s = t.sigma[i];
                let resid = if s.is_finite() && s > 0.0 {
                    diverging((t.measured[i] - t.model[i]) / s / SIGMA_RANGE)
                } else {
                    MASKED
                };
                let px = [grey(t.measured[i]), grey(t.model[i]), resid];
                for (panel, colour) in px.iter().enumerate() {
                    let xp = x0 + panel * (l.panel + PANEL_GAP) + c * l.scale;
                    let yp = y0 + LABEL_H + r * l.scale;
                    for dy in 0..l.scale {
                        for dx in 0..l.scale {
                            put(xp + dx, yp + dy, *colour);
                        }
                    }
                }
            }
        }
    }
    // Colour bar, bottom left.
    let (bar_x, bar_y, bar_w, bar_h) = (MARGIN + 150, h - MARGIN - 30, 300usize, 12usize);
    for x in 0..bar_w {
        let c = diverging(2.0 * x as f64 / (bar_w - 1) as f64 - 1.0);
        for y in 0..bar_h {
            put(bar_x + x, bar_y + y, c);
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
        let font = |size: i32| ("sans-serif", size).into_font().color(&BLACK);
        root.draw(&Text::new(title.to_string(), (MARGIN as i32, 6), font(16)))?;
        for (k, t) in tiles.iter().enumerate() {
            let (x0, y0) = origin(k);
            let label = fit_label(
                &format!("{}  χ²/px {:.2}", t.label, t.chi2_per_px()),
                l.tile_w,
            );
            root.draw(&Text::new(label, (x0 as i32, y0 as i32 + 2), font(12)))?;
        }
        root.draw(&Text::new(
            "residual / σ",
            (MARGIN as i32, bar_y as i32 - 1),
            font(13),
        ))?;
        let ticks = [
            -SIGMA_RANGE,
            -SIGMA_RANGE / 2.0,
            0.0,
            SIGMA_RANGE / 2.0,
            SIGMA_RANGE,
        ];
        for v in ticks {
            let x = bar_x as f64 + (v / SIGMA_RANGE + 1.0) / 2.0 * (bar_w - 1) as f64;
            root.draw(&Text::new(
                format!("{v:+.0}"),
                (x as i32 - 8, (bar_y + bar_h + 2) as i32),
                font(12),
            ))?;
        }
        root.draw(&Text::new(
            "columns: measured | model | residual; grey scaled to the measured peak; green: masked",
            (MARGIN as i32, bar_y as i32 - 20),
            font(12),
        ))?;
        root.present()?;
    }
    let img = image::RgbImage::from_raw(w as u32, h as u32, buf).context("sheet buffer size")?;
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png)?;
    Ok(out.into_inner())
}

/// `label` cut to about the characters a 12-px font fits in `width_px`.
fn fit_label(label: &str, width_px: usize) -> String {
    let max = width_px / 6;
    if label.chars().count() <= max {
        return label.to_string();
    }
    let keep: String = label.chars().take(max.saturating_sub(1)).collect();
    format!("{keep}…")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tile(n: usize, resid_sigma: f64) -> Tile {
        Tile {
            label: "f.png".into(),
            n,
            measured: vec![10.0 + resid_sigma * 2.0; n * n],
            model: vec![10.0; n * n],
            sigma: vec![2.0; n * n],
        }
    }

    #[test]
    fn pages_are_wide_enough_and_split_at_the_row_limit() {
        let tiles: Vec<Tile> = (0..30).map(|_| tile(16, 1.0)).collect();
        let pages = render("t", &tiles).unwrap();
        let l = layout(16);
        assert_eq!(pages.len(), 30usize.div_ceil(l.cols * ROWS_PER_PAGE));
        let img = image::load_from_memory(&pages[0]).unwrap().to_rgb8();
        assert!(img.width() as usize >= MIN_WIDTH_PX);
        assert!(l.panel >= PANEL_MIN_PX);
    }

    #[test]
    fn residual_colours_follow_the_sign_and_size_in_sigma() {
        // +1 σ everywhere: χ² per pixel 1, the residual panel a quarter-way red.
        let t = tile(8, 1.0);
        assert!((t.chi2_per_px() - 1.0).abs() < 1e-12);
        let page = render("t", &[t]).unwrap();
        let img = image::load_from_memory(&page[0]).unwrap().to_rgb8();
        let l = layout(8);
        let (x, y) = (
            MARGIN + 2 * (l.panel + PANEL_GAP) + l.panel / 2,
            HEADER_H + LABEL_H + l.panel / 2,
        );
        let c = img.get_pixel(x as u32, y as u32).0;
        assert_eq!(c, diverging(0.25));
        assert!(c[0] == 255 && c[1] == c[2] && c[1] > diverging(0.5)[1] && c[1] < 255);
        let blue = diverging(-0.25);
        assert!(blue[2] == 255 && blue[0] == blue[1] && blue[0] == c[1]);
        let mut m = tile(8, 0.0);
        m.sigma[0] = 0.0;
        let page = render("t", &[m]).unwrap();
        let img = image::load_from_memory(&page[0]).unwrap().to_rgb8();
        let (x, y) = (MARGIN + 2 * (l.panel + PANEL_GAP), HEADER_H + LABEL_H);
        assert_eq!(img.get_pixel(x as u32, y as u32).0, MASKED);
    }
}
