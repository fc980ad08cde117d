//! Synthetic test scenes (texture in linear intensity, depth in dioptres) and the robot loader.
//!
//! Textures are seeded value noise over octaves from 3 to 96 px with equal weight per octave (a
//! roughly 1/f amplitude spectrum, like natural images) plus fine white noise, in [0.1, 0.9]:
//! contrast survives at every blur scale, so a focus measure stays informative over the whole
//! working range (a texture with only fine detail is at the noise floor a few tenths of a
//! dioptre from focus). Reproducible from the seed.

use crate::error::Result;
use crate::image::GreyImage;
use crate::simulator::Scene;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// Multi-scale value-noise texture in [0.1, 0.9].
pub fn texture(w: usize, h: usize, seed: u64) -> GreyImage {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let scales = [3usize, 6, 12, 24, 48, 96];
    let grids: Vec<(usize, usize, Vec<f32>)> = scales
        .iter()
        .map(|&s| {
            let gw = w / s + 2;
            let gh = h / s + 2;
            (s, gw, (0..gw * gh).map(|_| rng.gen::<f32>()).collect())
        })
        .collect();
    let fine: Vec<f32> = (0..w * h).map(|_| rng.gen::<f32>()).collect();
    GreyImage::from_fn(w, h, |x, y| {
        let mut v = 0.16 * fine[y * w + x];
        for (s, gw, g) in &grids {
            let fx = x as f32 / *s as f32;
            let fy = y as f32 / *s as f32;
            let (ix, iy) = (fx as usize, fy as usize);
            let (tx, ty) = (fx - ix as f32, fy - iy as f32);
            let at = |i: usize, j: usize| g[j * gw + i];
            let top = at(ix, iy) * (1.0 - tx) + at(ix + 1, iy) * tx;
            let bot = at(ix, iy + 1) * (1.0 - tx) + at(ix + 1, iy + 1) * tx;
            v += 0.14 * (top * (1.0 - ty) + bot * ty);
        }
        0.1 + 0.8 * v
    })
}

/// A textured plane whose depth goes linearly from `d_left` (column 0) to `d_right` (last column).
pub fn tilted_plane(w: usize, h: usize, d_left: f32, d_right: f32, seed: u64) -> Scene {
    let depth = GreyImage::from_fn(w, h, |x, _| {
        d_left + (d_right - d_left) * x as f32 / (w.max(2) - 1) as f32
    });
    Scene {
        texture: texture(w, h, seed),
        depth_d: depth,
    }
}

/// Two textured planes meeting at the middle column: `d_left` left of it, `d_right` right.
pub fn step_edge(w: usize, h: usize, d_left: f32, d_right: f32, seed: u64) -> Scene {
    let a = texture(w, h, seed);
    let b = texture(w, h, seed + 1000);
    let edge = w / 2;
    Scene {
        texture: GreyImage::from_fn(
            w,
            h,
            |x, y| if x < edge { a.get(x, y) } else { b.get(x, y) },
        ),
        depth_d: GreyImage::from_fn(w, h, |x, _| if x < edge { d_left } else { d_right }),
    }
}

/// A textured background at 1 D, a textured square at 3 D and a uniform (textureless) disk at
/// 2.5 D, plus a uniform band at the top at 1 D. Returns the scene and the textureless mask.
pub fn textureless(w: usize, h: usize, seed: u64) -> (Scene, Vec<bool>) {
    let bg = texture(w, h, seed);
    let sq = texture(w, h, seed + 7);
    let (cx, cy, r) = (w as f32 * 0.68, h as f32 * 0.6, w.min(h) as f32 * 0.2);
    let mut mask = vec![false; w * h];
    let mut tex = GreyImage::filled(w, h, 0.0);
    let mut depth = GreyImage::filled(w, h, 1.0);
    for y in 0..h {
        for x in 0..w {
            let in_disk = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) < r * r;
            let in_sq = x > w / 8 && x < w * 3 / 8 && y > h / 3 && y < h * 3 / 4;
            let in_band = y < h / 8;
            let (t, d, flat) = if in_disk {
                (0.45, 2.5, true)
            } else if in_sq {
                (sq.get(x, y), 3.0, false)
            } else if in_band {
                (0.6, 1.0, true)
            } else {
                (bg.get(x, y), 1.0, false)
            };
            *tex.get_mut(x, y) = t;
            *depth.get_mut(x, y) = d;
            mask[y * w + x] = flat;
        }
    }
    (
        Scene {
            texture: tex,
            depth_d: depth,
        },
        mask,
    )
}

/// A vertical sine grating of `period_px` at one depth: its contrast under a disk blur is not
/// unimodal in focus (the disk's transfer function has zeros and changes sign).
pub fn grating(w: usize, h: usize, period_px: f32, depth_d: f32) -> Scene {
    Scene {
        texture: GreyImage::from_fn(w, h, |x, _| {
            0.5 + 0.4 * (2.0 * std::f32::consts::PI * x as f32 / period_px).sin()
        }),
        depth_d: GreyImage::filled(w, h, depth_d),
    }
}

/// The robot scene from the shared data (`DIR/texture.png`, `DIR/diopter.png`).
pub fn robot(dir: &Path) -> Result<Scene> {
    Scene::load(dir)
}

/// `scene` moved rigidly to frame `t` of a sequence: texture and depth shifted right by
/// `t * shift_px` pixels (wrapping around; negative: left), every depth changed by
/// `t * approach_d` dioptres (positive: nearer) and clamped to `range_d`. The
/// `svaf-calib autofocus pdaf --frames` sequence.
pub fn moved(
    scene: &Scene,
    t: usize,
    shift_px: i64,
    approach_d: f64,
    range_d: (f64, f64),
) -> Scene {
    let (w, h) = scene.texture.size();
    let dx = (shift_px * t as i64).rem_euclid(w.max(1) as i64) as usize;
    let src = |x: usize| (x + w - dx) % w;
    Scene {
        texture: GreyImage::from_fn(w, h, |x, y| scene.texture.get(src(x), y)),
        depth_d: GreyImage::from_fn(w, h, |x, y| {
            let d = scene.depth_d.get(src(x), y) as f64 + approach_d * t as f64;
            d.clamp(range_d.0, range_d.1) as f32
        }),
    }
}

/// A dynamic test scene at frame `t`: a textured background plane at `bg_d` and a textured
/// square of side `size_px` at `obj_d` whose left edge is at `x0_px + speed_px * t` (wrapping
/// around the width), vertically centred.
#[allow(clippy::too_many_arguments)]
pub fn moving_square(
    w: usize,
    h: usize,
    t: usize,
    size_px: usize,
    x0_px: f64,
    speed_px: f64,
    bg_d: f32,
    obj_d: f32,
    seed: u64,
) -> Scene {
    let bg = texture(w, h, seed);
    let fg = texture(size_px.max(1), size_px.max(1), seed + 77);
    let left = (x0_px + speed_px * t as f64).rem_euclid(w as f64) as usize;
    let top = h.saturating_sub(size_px) / 2;
    let inside = |x: usize, y: usize| -> Option<(usize, usize)> {
        let dx = (x + w - left) % w;
        let dy = y.checked_sub(top)?;
        (dx < size_px && dy < size_px).then_some((dx, dy))
    };
    Scene {
        texture: GreyImage::from_fn(w, h, |x, y| match inside(x, y) {
            Some((i, j)) => fg.get(i, j),
            None => bg.get(x, y),
        }),
        depth_d: GreyImage::from_fn(
            w,
            h,
            |x, y| {
                if inside(x, y).is_some() {
                    obj_d
                } else {
                    bg_d
                }
            },
        ),
    }
}

#[cfg(test)]
mod moved_tests {
    use super::*;

    #[test]
    fn a_moved_scene_shifts_wraps_and_approaches_within_the_range() {
        let s = step_edge(40, 8, 1.0, 3.0, 2);
        // Frame 0 and a whole-width shift are the scene itself.
        assert_eq!(moved(&s, 0, 7, 0.5, (0.0, 4.0)), s);
        assert_eq!(moved(&s, 2, 20, 0.0, (0.0, 4.0)), s);
        // 3 px right per frame, 0.4 D nearer, at frame 2: pixel x shows x - 6 (wrapped).
        let m = moved(&s, 2, 3, 0.4, (0.0, 3.5));
        for (x, y) in [(0, 0), (6, 3), (39, 7)] {
            let xs = (x + 40 - 6) % 40;
            assert_eq!(m.texture.get(x, y), s.texture.get(xs, y));
            let want = (s.depth_d.get(xs, y) as f64 + 0.8).min(3.5) as f32;
            assert_eq!(m.depth_d.get(x, y), want);
        }
        // Left shifts wrap the other way.
        assert_eq!(
            moved(&s, 1, -3, 0.0, (0.0, 4.0)).texture.get(0, 0),
            s.texture.get(3, 0)
        );
    }
}
