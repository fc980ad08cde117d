//! `depth_color.png`: the depth map in the turbo colour map (near = red) with a colour bar on
//! the right, labelled in dioptres at its ends and middle (top: the near end of the range).

use svaf_autofocus::GreyImage;

/// 3 x 5 glyphs of the label characters, rows top to bottom, bit 2 the left column.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        'D' => [6, 5, 5, 5, 6],
        _ => [0; 5],
    }
}

/// The label text of a dioptre value.
pub(crate) fn label(d: f64) -> String {
    format!("{d:.2} D")
}

/// Draw `text` with its top-left corner at `(x0, y0)`, glyph pixels `s x s`, in `colour`.
fn draw_text(img: &mut image::RgbImage, text: &str, x0: u32, y0: u32, s: u32, colour: [u8; 3]) {
    for (k, c) in text.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (4 >> col) == 0 {
                    continue;
                }
                for dy in 0..s {
                    for dx in 0..s {
                        let x = x0 + (k as u32 * 4 + col) * s + dx;
                        let y = y0 + row as u32 * s + dy;
                        if x < img.width() && y < img.height() {
                            img.put_pixel(x, y, image::Rgb(colour));
                        }
                    }
                }
            }
        }
    }
}

/// Width of the bar's margin for an image `h` rows high, pixels.
pub(crate) fn margin_px(h: usize, range: (f64, f64)) -> u32 {
    let s = scale(h);
    let chars = [range.0, range.1]
        .iter()
        .map(|&d| label(d).len())
        .max()
        .unwrap_or(6) as u32;
    6 + 8 * s + 3 + chars * 4 * s + 4
}

fn scale(h: usize) -> u32 {
    if h >= 160 {
        2
    } else {
        1
    }
}

/// The coloured depth map (`colour(t)`, `t = (d - lo) / (hi - lo)`) with the bar to its right.
pub(crate) fn render(
    depth: &GreyImage,
    range: (f64, f64),
    colour: fn(f64) -> [u8; 3],
) -> image::RgbImage {
    let (w, h) = depth.size();
    let (lo, hi) = range;
    let s = scale(h);
    let m = margin_px(h, range);
    let mut img = image::RgbImage::from_pixel(w as u32 + m, h as u32, image::Rgb([255; 3]));
    for y in 0..h {
        for x in 0..w {
            let t = (depth.get(x, y) as f64 - lo) / (hi - lo);
            img.put_pixel(x as u32, y as u32, image::Rgb(colour(t)));
        }
    }
    // The bar: rows pad..h - pad, the near end (hi) at the top.
    let pad = (5 * s / 2 + 1).min(h as u32 / 4);
    let (top, bottom) = (pad, (h as u32).saturating_sub(pad + 1).max(pad));
    let (bx0, bw) = (w as u32 + 6, 8 * s);
    for y in top..=bottom {
        let t = 1.0 - (y - top) as f64 / (bottom - top).max(1) as f64;
        for x in bx0..bx0 + bw {
            img.put_pixel(x, y, image::Rgb(colour(t)));
        }
    }
    let tx = bx0 + bw + 3;
    let mid = (top + bottom) / 2;
    for (y, d) in [(top, hi), (mid, 0.5 * (lo + hi)), (bottom, lo)] {
        let y0 = y
            .saturating_sub(5 * s / 2)
            .min((h as u32).saturating_sub(5 * s));
        draw_text(&mut img, &label(d), tx, y0, s, [0; 3]);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(t: f64) -> [u8; 3] {
        let v = (t.clamp(0.0, 1.0) * 255.0).round() as u8;
        [v, v, 0]
    }

    #[test]
    fn the_bar_runs_from_the_near_end_at_the_top_and_carries_labels() {
        let depth = GreyImage::from_fn(40, 200, |x, _| x as f32 / 10.0);
        let range = (0.0, 4.0);
        let img = render(&depth, range, grey);
        let m = margin_px(200, range);
        assert_eq!((img.width(), img.height()), (40 + m, 200));
        // The map itself: column 20 is 2 D, half way.
        assert_eq!(img.get_pixel(20, 7).0, grey(0.5));
        // The bar: top = hi, bottom = lo.
        let bx = 40 + 6 + 2;
        let pad = 6;
        assert_eq!(img.get_pixel(bx, pad).0, grey(1.0));
        assert_eq!(img.get_pixel(bx, 200 - pad - 1).0, grey(0.0));
        // Label text (black) beside the top, middle and bottom of the bar.
        let tx0 = 40 + 6 + 16 + 3;
        for (y0, y1) in [(0, 12), (94, 106), (188, 200)] {
            let black = (tx0..img.width())
                .flat_map(|x| (y0..y1).map(move |y| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0 == [0, 0, 0])
                .count();
            assert!(black > 20, "rows {y0}..{y1}: {black}");
        }
        assert_eq!(label(0.5), "0.50 D");
    }
}
