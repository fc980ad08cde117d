//! Scene sequences: a moving scene as a folder of frames, for tracking ([`crate::pdaf::track`]).
//!
//! # Format
//! A folder whose sub-folders are the frames, taken in the byte order of their names (`000`,
//! `001`, ...; plain files beside them, such as a README, are ignored). Each frame is a scene
//! folder as [`Scene::load`] reads it: `texture.png` (sRGB, converted to linear grey) and
//! `diopter.png` (8 or 16-bit grey, value / max x 4 D). Every frame has the size of the first,
//! and a sequence has at least two frames (one to converge on, one to follow). Objects may move
//! in any way between frames: each frame is a scene of its own.
//!
//! # Design
//! [`SceneSequence::open`] checks the whole folder before anything is simulated: every frame's
//! two files exist, and their sizes (read from the PNG headers, without decoding) agree with the
//! first frame's, so a bad frame is an error naming it before the loop's first capture. Frames
//! are decoded one at a time ([`SceneSequence::load`]): a sequence of 1024x1024 scenes need not
//! fit in memory. [`write_sequence`] writes one (the shipped sample,
//! `measurements/sequence_moving_square`) into a staging folder renamed into place when complete.
//!
//! # Failure behaviour
//! A missing folder, fewer than two frame folders, a frame without `texture.png` or
//! `diopter.png`, an undecodable PNG or a frame of another size is an [`AfError`] naming the
//! path, what was expected and what was got.

use crate::error::{AfError, Result};
use crate::image::linear_to_srgb;
use crate::simulator::Scene;
use std::path::{Path, PathBuf};

/// A folder of scene frames (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneSequence {
    /// The sequence folder.
    pub dir: PathBuf,
    /// The frame folders, in order.
    pub frames: Vec<PathBuf>,
    /// Frame size `(width, height)`, pixels.
    pub size: (usize, usize),
}

/// Width and height of a PNG from its header.
fn png_size(path: &Path) -> Result<(usize, usize)> {
    if !path.is_file() {
        return Err(AfError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
        });
    }
    let (w, h) = image::image_dimensions(path).map_err(|source| AfError::Image {
        path: path.to_path_buf(),
        source,
    })?;
    Ok((w as usize, h as usize))
}

impl SceneSequence {
    /// List and check the frames of `dir` (module docs).
    ///
    /// # Errors
    /// [`AfError::Io`] when `dir` cannot be read or a frame lacks a file,
    /// [`AfError::OutOfRange`] for fewer than two frames, [`AfError::Image`] for a PNG whose
    /// header cannot be read, [`AfError::SizeMismatch`] for a frame of another size.
    pub fn open(dir: &Path) -> Result<Self> {
        let io = |source| AfError::Io {
            path: dir.to_path_buf(),
            source,
        };
        let mut frames: Vec<PathBuf> = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io)? {
            let path = entry.map_err(io)?.path();
            if path.is_dir() {
                frames.push(path);
            }
        }
        frames.sort();
        if frames.len() < 2 {
            return Err(AfError::OutOfRange {
                field: format!("frames of sequence {}", dir.display()),
                expected: "at least 2 frame folders (each with texture.png and diopter.png)".into(),
                got: frames.len().to_string(),
            });
        }
        let mut size = None;
        for f in &frames {
            for name in ["texture.png", "diopter.png"] {
                let s = png_size(&f.join(name))?;
                match size {
                    None => size = Some((s, f.join(name))),
                    Some((want, ref first)) if want != s => {
                        return Err(AfError::SizeMismatch {
                            what: format!("{} (sequence frames)", f.join(name).display()),
                            expected: format!("{}x{} (as {})", want.0, want.1, first.display()),
                            got: format!("{}x{}", s.0, s.1),
                        })
                    }
                    Some(_) => {}
                }
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            frames,
            size: size.expect("at least two frames").0,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there is no frame (never, once opened).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Decode frame `i` ([`Scene::load`]).
    ///
    /// # Errors
    /// `i` out of range ([`AfError::OutOfRange`]), the errors of [`Scene::load`], and
    /// [`AfError::SizeMismatch`] when the frame changed size since [`SceneSequence::open`].
    pub fn load(&self, i: usize) -> Result<Scene> {
        let dir = self.frames.get(i).ok_or_else(|| AfError::OutOfRange {
            field: format!("frame of sequence {}", self.dir.display()),
            expected: format!("an index below {}", self.frames.len()),
            got: i.to_string(),
        })?;
        let s = Scene::load(dir)?;
        if s.texture.size() != self.size {
            return Err(AfError::SizeMismatch {
                what: format!("{} (sequence frames)", dir.display()),
                expected: format!("{}x{}", self.size.0, self.size.1),
                got: format!("{}x{}", s.texture.width, s.texture.height),
            });
        }
        Ok(s)
    }
}

/// Write `frames` as a sequence folder `dir` (frame folders `000`, `001`, ...): `texture.png`
/// 8-bit sRGB grey, `diopter.png` 16-bit (value / 65535 x 4 D). Written into a staging folder
/// and renamed into place when complete.
///
/// # Errors
/// `dir` exists ([`AfError::Io`], `AlreadyExists`), fewer than two frames or frames of different
/// sizes (as [`SceneSequence::open`] would refuse them), depths outside `[0, 4]` D
/// ([`AfError::OutOfRange`]: the format cannot hold them), and I/O or encoding failures.
pub fn write_sequence(dir: &Path, frames: &[Scene]) -> Result<()> {
    if dir.exists() {
        return Err(AfError::Io {
            path: dir.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::AlreadyExists,
                "sequence folder exists",
            ),
        });
    }
    if frames.len() < 2 {
        return Err(AfError::OutOfRange {
            field: "frames".into(),
            expected: "at least 2 frames".into(),
            got: frames.len().to_string(),
        });
    }
    let size = frames[0].texture.size();
    for (i, f) in frames.iter().enumerate() {
        if f.texture.size() != size {
            return Err(AfError::SizeMismatch {
                what: format!("frame {i}"),
                expected: format!("{}x{}", size.0, size.1),
                got: format!("{}x{}", f.texture.width, f.texture.height),
            });
        }
        if let Some(d) = f.depth_d.data.iter().find(|d| !(0.0..=4.0).contains(*d)) {
            return Err(AfError::OutOfRange {
                field: format!("frame {i} depth_d"),
                expected: "depths in [0, 4] D (diopter.png)".into(),
                got: format!("{d} D"),
            });
        }
    }
    let staged = crate::replay_manifest::begin_write(dir)?;
    let tmp = staged.path();
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| AfError::Io { path, source }
    };
    (|| -> Result<()> {
        for (i, f) in frames.iter().enumerate() {
            let fd = tmp.join(format!("{i:03}"));
            std::fs::create_dir(&fd).map_err(io(&fd))?;
            let (w, h) = (size.0 as u32, size.1 as u32);
            let p = fd.join("texture.png");
            image::GrayImage::from_fn(w, h, |x, y| {
                let v = f.texture.get(x as usize, y as usize).clamp(0.0, 1.0);
                image::Luma([(linear_to_srgb(v) * 255.0).round() as u8])
            })
            .save(&p)
            .map_err(|source| AfError::Image { path: p, source })?;
            let p = fd.join("diopter.png");
            image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
                let d = f.depth_d.get(x as usize, y as usize);
                image::Luma([(d / 4.0 * 65535.0).round() as u16])
            })
            .save(&p)
            .map_err(|source| AfError::Image { path: p, source })?;
        }
        staged
            .finish()
            .map_err(|e| crate::replay_manifest::publish_err(dir, e))
    })()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenes;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("svaf-seq-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_written_sequence_reads_back_within_its_quantisation() {
        let frames: Vec<Scene> = (0..3)
            .map(|t| crate::pdaf::moving_square(40, 24, t, 10, 4.0, 5.0, 1.0, 3.0, 2))
            .collect();
        let parent = tmp("roundtrip");
        let dir = parent.join("seq");
        write_sequence(&dir, &frames).unwrap();
        // Only the sequence folder: no staging folder left beside it.
        assert_eq!(std::fs::read_dir(&parent).unwrap().count(), 1);
        let seq = SceneSequence::open(&dir).unwrap();
        assert_eq!((seq.len(), seq.size), (3, (40, 24)));
        for (t, f) in frames.iter().enumerate() {
            let got = seq.load(t).unwrap();
            // Depth: 16 bits over 4 D. Texture: 8-bit sRGB, at most half a code step of the
            // sRGB curve's steepest part in linear units.
            let dd = f.depth_d.data.iter().zip(&got.depth_d.data);
            assert!(dd.map(|(a, b)| (a - b).abs()).fold(0.0, f32::max) <= 4.0 / 65535.0);
            let dt = f.texture.data.iter().zip(&got.texture.data);
            assert!(dt.map(|(a, b)| (a - b).abs()).fold(0.0, f32::max) < 0.004);
        }
        // Never over an existing folder.
        assert!(matches!(
            write_sequence(&dir, &frames),
            Err(AfError::Io { .. })
        ));
        let _ = std::fs::remove_dir_all(&parent);
    }

    #[test]
    fn bad_sequences_are_errors_naming_the_frame() {
        let a = scenes::step_edge(32, 16, 1.0, 2.0, 1);
        let b = scenes::step_edge(32, 16, 1.5, 2.5, 1);
        let dir = tmp("bad");
        // One frame only.
        assert!(matches!(
            write_sequence(&dir, std::slice::from_ref(&a)),
            Err(AfError::OutOfRange { .. })
        ));
        write_sequence(&dir, &[a.clone(), b.clone()]).unwrap();
        // A third frame of another size.
        let small = vec![scenes::step_edge(16, 16, 1.0, 2.0, 1); 2];
        let other = tmp("other");
        write_sequence(&other, &small).unwrap();
        std::fs::rename(other.join("000"), dir.join("002")).unwrap();
        let e = SceneSequence::open(&dir).unwrap_err().to_string();
        assert!(
            e.contains("002") && e.contains("32x16") && e.contains("16x16"),
            "{e}"
        );
        // A frame without its depth.
        std::fs::remove_dir_all(dir.join("002")).unwrap();
        std::fs::remove_file(dir.join("001").join("diopter.png")).unwrap();
        let e = SceneSequence::open(&dir).unwrap_err().to_string();
        assert!(e.contains("001") && e.contains("diopter.png"), "{e}");
        // Fewer than two frame folders (files beside them do not count).
        std::fs::remove_dir_all(dir.join("001")).unwrap();
        std::fs::write(dir.join("README.md"), "frames").unwrap();
        let e = SceneSequence::open(&dir).unwrap_err().to_string();
        assert!(
            e.contains("at least 2 frame folders") && e.contains("got 1"),
            "{e}"
        );
        // No folder at all.
        assert!(matches!(
            SceneSequence::open(&dir.join("missing")),
            Err(AfError::Io { .. })
        ));
        for d in [&dir, &other] {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}
