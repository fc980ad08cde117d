//! Reading measurement frames: the image formats labs write, as grey images in ADU.
//!
//! | format | sample types | notes |
//! | --- | --- | --- |
//! | PNG | 8/16-bit grey or RGB(A) | |
//! | JPEG | 8-bit grey or RGB | lossy: fine for registration, not for a PSF fit |
//! | TIFF | 8/16/32-bit integer, 32/64-bit float; grey or RGB(A) | multi-page: pick one with `page` |
//! | NumPy `.npy` | 2-D `u1`, `u2`, `i2`, `u4`, `i4`, `f4`, `f8`, little-endian, C order | |
//!
//! RGB becomes grey by [`Channel`]. Integer samples are ADU as stored, or shifted down when the
//! data are MSB-aligned in a wider container ([`Alignment::Msb`]: 12-bit values in a 16-bit file
//! written as `value << 4`). A multi-page TIFF read without a page is refused with its page
//! count, so a stack file can never be read as its first page for every frame.
//!
//! Every error names the file; a file no reader accepts is "cannot decode" with the list above.

use crate::io::IoError;
use crate::manifest::GreyImage;
use std::io::{BufReader, Read};
use std::path::Path;

/// What the readers accept, for error messages.
pub const SUPPORTED_FORMATS: &str = "PNG (8/16-bit), JPEG (8-bit), TIFF (8/16/32-bit integer or \
     32/64-bit float, multi-page with `page`), NumPy .npy (2-D u1/u2/i2/u4/i4/f4/f8)";

/// Largest frame the readers allocate, in pixels (a 16k × 16k sensor).
pub const MAX_FRAME_PIXELS: u64 = 1 << 28;

/// How RGB samples become grey.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Channel {
    /// Rec. 709 luma weights (0.2126, 0.7152, 0.0722).
    #[default]
    Luma,
    R,
    G,
    B,
}

impl Channel {
    /// Parse the manifest spelling (`"luma"`, `"r"`, `"g"`, `"b"`); `None` for anything else.
    pub fn from_name(name: &str) -> Option<Channel> {
        match name {
            "luma" => Some(Channel::Luma),
            "r" => Some(Channel::R),
            "g" => Some(Channel::G),
            "b" => Some(Channel::B),
            _ => None,
        }
    }

    fn weights(self) -> [f64; 3] {
        match self {
            Channel::Luma => [0.2126, 0.7152, 0.0722],
            Channel::R => [1.0, 0.0, 0.0],
            Channel::G => [0.0, 1.0, 0.0],
            Channel::B => [0.0, 0.0, 1.0],
        }
    }
}

/// Where the significant bits of integer data sit in their container.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Alignment {
    /// The value is stored as is (a 12-bit sensor's 4095 is 4095 in a 16-bit file).
    #[default]
    Lsb,
    /// The value fills the top bits (a 12-bit sensor's 4095 is 65520 in a 16-bit file).
    Msb,
}

impl Alignment {
    /// Parse the manifest spelling (`"lsb"`, `"msb"`).
    pub fn from_name(name: &str) -> Option<Alignment> {
        match name {
            "lsb" => Some(Alignment::Lsb),
            "msb" => Some(Alignment::Msb),
            _ => None,
        }
    }
}

/// How to read one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameRead {
    /// The page of a multi-page TIFF (0-based); required when the file has more than one page.
    pub page: Option<u32>,
    pub channel: Channel,
    /// Significant bits of integer data; with [`Alignment::Msb`] the shift is the container's
    /// width minus this.
    pub bit_depth: u32,
    pub alignment: Alignment,
}

/// Samples as decoded, before the conversion to ADU.
enum Samples {
    /// Integer samples and their container width in bits.
    Int(Vec<f64>, u32),
    Float(Vec<f64>),
}

/// A decoded frame: `rows × cols × channels` samples.
struct Decoded {
    rows: usize,
    cols: usize,
    channels: usize,
    samples: Samples,
}

/// Read one frame as grey ADU.
///
/// # Errors
/// [`IoError::Io`] when the file cannot be opened, [`IoError::Decode`] when no reader accepts it
/// (with the supported formats), [`IoError::Invalid`] for a page out of range, a multi-page TIFF
/// without a page, a frame over [`MAX_FRAME_PIXELS`] or a 3-D array.
pub fn read_frame(path: &Path, how: &FrameRead) -> Result<GreyImage, IoError> {
    Ok(to_grey(read_frame_raw(path, how)?, how.channel))
}

/// A frame as decoded, before the reduction to grey: interleaved samples, integer ones after the
/// alignment shift of [`FrameRead`].
#[derive(Debug, Clone, PartialEq)]
pub struct RawFrame {
    pub rows: usize,
    pub cols: usize,
    /// Samples per pixel: 1 grey, 2 grey + alpha, 3 RGB, 4 RGBA.
    pub channels: usize,
    /// `rows * cols * channels` samples, row by row, pixel by pixel.
    pub samples: Vec<f64>,
    /// The integer container's width in bits (8, 16, 32), `None` for float samples.
    pub container_bits: Option<u32>,
}

/// Read one frame's samples, channels kept ([`read_frame`] reduces them to grey). Page, bit
/// depth and alignment as in [`FrameRead`]; its channel is unused.
///
/// # Errors
/// As [`read_frame`].
pub fn read_frame_raw(path: &Path, how: &FrameRead) -> Result<RawFrame, IoError> {
    let mut head = [0u8; 8];
    {
        let mut f = std::fs::File::open(path).map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let n = f.read(&mut head).map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        if n < 4 {
            return Err(decode_error(
                path,
                "the file is shorter than any image header",
            ));
        }
    }
    let is_tiff = head.starts_with(b"II*\0") || head.starts_with(b"MM\0*");
    let is_npy = head.starts_with(b"\x93NUMPY");
    let decoded = if is_tiff {
        read_tiff(path, how.page)?
    } else {
        if let Some(p) = how.page.filter(|&p| p != 0) {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                what: "page".into(),
                expected: "no page (or 0): only TIFF files have pages".into(),
                got: p.to_string(),
            });
        }
        if is_npy {
            read_npy(path)?
        } else {
            read_with_image_crate(path)?
        }
    };
    let shift = |container: u32| match how.alignment {
        Alignment::Msb if container > how.bit_depth => {
            1.0 / (1u64 << (container - how.bit_depth)) as f64
        }
        _ => 1.0,
    };
    let (samples, container_bits) = match decoded.samples {
        Samples::Int(mut v, container) => {
            let scale = shift(container);
            if scale != 1.0 {
                v.iter_mut().for_each(|x| *x *= scale);
            }
            (v, Some(container))
        }
        Samples::Float(v) => (v, None),
    };
    Ok(RawFrame {
        rows: decoded.rows,
        cols: decoded.cols,
        channels: decoded.channels,
        samples,
        container_bits,
    })
}

fn decode_error(path: &Path, message: impl Into<String>) -> IoError {
    IoError::Decode {
        path: path.to_path_buf(),
        message: message.into(),
        supported: SUPPORTED_FORMATS.into(),
    }
}

fn check_size(path: &Path, rows: u64, cols: u64) -> Result<(), IoError> {
    if rows == 0 || cols == 0 || rows.saturating_mul(cols) > MAX_FRAME_PIXELS {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            what: "image size".into(),
            expected: format!("1 to {MAX_FRAME_PIXELS} pixels"),
            got: format!("{cols}x{rows}"),
        });
    }
    Ok(())
}

fn to_grey(d: RawFrame, channel: Channel) -> GreyImage {
    let n = d.rows * d.cols;
    let values = &d.samples;
    let data: Vec<f64> = match d.channels {
        1 | 2 => (0..n).map(|i| values[i * d.channels]).collect(),
        c => {
            let w = channel.weights();
            (0..n)
                .map(|i| {
                    let p = &values[i * c..i * c + 3];
                    w[0] * p[0] + w[1] * p[1] + w[2] * p[2]
                })
                .collect()
        }
    };
    GreyImage {
        rows: d.rows,
        cols: d.cols,
        data,
    }
}

fn read_with_image_crate(path: &Path) -> Result<Decoded, IoError> {
    let reader = image::ImageReader::open(path)
        .map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    if reader.format().is_none() {
        return Err(decode_error(path, "not an image format svaf reads"));
    }
    let (w, h) = reader
        .into_dimensions()
        .map_err(|e| decode_error(path, e.to_string()))?;
    check_size(path, h as u64, w as u64)?;
    let img = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .decode()
        .map_err(|e| decode_error(path, e.to_string()))?;
    let (cols, rows) = (img.width() as usize, img.height() as usize);
    use image::DynamicImage as D;
    let (channels, samples) = match img {
        D::ImageLuma8(b) => (
            1,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 8),
        ),
        D::ImageLumaA8(b) => (
            2,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 8),
        ),
        D::ImageRgb8(b) => (
            3,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 8),
        ),
        D::ImageRgba8(b) => (
            4,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 8),
        ),
        D::ImageLuma16(b) => (
            1,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 16),
        ),
        D::ImageLumaA16(b) => (
            2,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 16),
        ),
        D::ImageRgb16(b) => (
            3,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 16),
        ),
        D::ImageRgba16(b) => (
            4,
            Samples::Int(b.into_raw().into_iter().map(f64::from).collect(), 16),
        ),
        D::ImageRgb32F(b) => (
            3,
            Samples::Float(b.into_raw().into_iter().map(f64::from).collect()),
        ),
        D::ImageRgba32F(b) => (
            4,
            Samples::Float(b.into_raw().into_iter().map(f64::from).collect()),
        ),
        other => {
            return Err(decode_error(
                path,
                format!("unsupported pixel layout {:?}", other.color()),
            ))
        }
    };
    Ok(Decoded {
        rows,
        cols,
        channels,
        samples,
    })
}

fn read_tiff(path: &Path, page: Option<u32>) -> Result<Decoded, IoError> {
    let open = || -> Result<tiff::decoder::Decoder<BufReader<std::fs::File>>, IoError> {
        let f = std::fs::File::open(path).map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        tiff::decoder::Decoder::new(BufReader::new(f))
            .map_err(|e| decode_error(path, e.to_string()))
    };
    // Count the pages first: a stack file read without a page is an error, not page 0.
    let mut dec = open()?;
    let mut pages = 1u32;
    while dec.more_images() {
        dec.next_image()
            .map_err(|e| decode_error(path, e.to_string()))?;
        pages += 1;
        if pages > 100_000 {
            return Err(decode_error(path, "more than 100000 pages"));
        }
    }
    let index = match (page, pages) {
        (None, 1) => 0,
        (None, n) => {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                what: "page".into(),
                expected: format!("a `page` in 0..={} for this multi-page TIFF", n - 1),
                got: format!("no page given, and the file has {n} pages"),
            })
        }
        (Some(p), n) if p >= n => {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                what: "page".into(),
                expected: format!("a page in 0..={}", n - 1),
                got: format!(
                    "{p} (the file has {n} page{})",
                    if n == 1 { "" } else { "s" }
                ),
            })
        }
        (Some(p), _) => p as usize,
    };
    let mut dec = open()?;
    dec.seek_to_image(index)
        .map_err(|e| decode_error(path, e.to_string()))?;
    let (w, h) = dec
        .dimensions()
        .map_err(|e| decode_error(path, e.to_string()))?;
    check_size(path, h as u64, w as u64)?;
    let channels = match dec
        .colortype()
        .map_err(|e| decode_error(path, e.to_string()))?
    {
        tiff::ColorType::Gray(_) => 1,
        tiff::ColorType::GrayA(_) => 2,
        tiff::ColorType::RGB(_) => 3,
        tiff::ColorType::RGBA(_) => 4,
        other => {
            return Err(decode_error(
                path,
                format!("unsupported TIFF colour type {other:?} (grey or RGB only)"),
            ))
        }
    };
    let mut limits = tiff::decoder::Limits::default();
    limits.decoding_buffer_size = (MAX_FRAME_PIXELS as usize) * 8;
    let mut dec = dec.with_limits(limits);
    use tiff::decoder::DecodingResult as R;
    let samples = match dec
        .read_image()
        .map_err(|e| decode_error(path, e.to_string()))?
    {
        R::U8(v) => Samples::Int(v.into_iter().map(f64::from).collect(), 8),
        R::U16(v) => Samples::Int(v.into_iter().map(f64::from).collect(), 16),
        R::U32(v) => Samples::Int(v.into_iter().map(f64::from).collect(), 32),
        R::I16(v) => Samples::Int(v.into_iter().map(f64::from).collect(), 16),
        R::F32(v) => Samples::Float(v.into_iter().map(f64::from).collect()),
        R::F64(v) => Samples::Float(v),
        _ => {
            return Err(decode_error(
                path,
                "unsupported TIFF sample type (8/16/32-bit integer or 32/64-bit float only)",
            ))
        }
    };
    let (rows, cols) = (h as usize, w as usize);
    let have = match &samples {
        Samples::Int(v, _) | Samples::Float(v) => v.len(),
    };
    if have < rows * cols * channels {
        return Err(decode_error(
            path,
            "the TIFF holds fewer samples than its size says",
        ));
    }
    Ok(Decoded {
        rows,
        cols,
        channels,
        samples,
    })
}

/// A minimal `.npy` reader (format versions 1–3): the header is checked against the file's
/// length before any allocation, so a header that claims a huge array is an error, not an abort.
fn read_npy(path: &Path) -> Result<Decoded, IoError> {
    let bytes = std::fs::read(path).map_err(|source| IoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |m: &str| decode_error(path, format!("not a valid .npy file: {m}"));
    if bytes.len() < 10 {
        return Err(bad("too short"));
    }
    let (header_len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(bad(&format!("format version {v}"))),
    };
    let data_start = start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("the header runs past the end of the file"))?;
    let header =
        std::str::from_utf8(&bytes[start..data_start]).map_err(|_| bad("header not text"))?;
    let field = |key: &str| -> Option<&str> {
        let at = header.find(&format!("'{key}'"))? + key.len() + 2;
        let rest = header[at..].trim_start().strip_prefix(':')?.trim_start();
        Some(rest)
    };
    let descr = field("descr")
        .and_then(|r| r.strip_prefix('\''))
        .and_then(|r| r.split('\'').next())
        .ok_or_else(|| bad("no 'descr'"))?;
    if field("fortran_order").is_some_and(|r| r.starts_with("True")) {
        return Err(bad("Fortran order (save a C-order array)"));
    }
    let shape_text = field("shape")
        .and_then(|r| r.strip_prefix('('))
        .and_then(|r| r.split(')').next())
        .ok_or_else(|| bad("no 'shape'"))?;
    let dims: Vec<u64> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<u64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad("a shape that is not a tuple of integers"))?;
    if dims.len() != 2 {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            what: "array shape".into(),
            expected: "a 2-D array (rows, cols)".into(),
            got: format!("({shape_text})"),
        });
    }
    let (rows, cols) = (dims[0], dims[1]);
    check_size(path, rows, cols)?;
    let (size, kind): (usize, &str) = match descr {
        "|u1" | "<u1" => (1, "u"),
        "<u2" => (2, "u"),
        "<i2" => (2, "i"),
        "<u4" => (4, "u"),
        "<i4" => (4, "i"),
        "<f4" => (4, "f"),
        "<f8" => (8, "f"),
        other => {
            return Err(decode_error(
                path,
                format!("unsupported .npy dtype '{other}' (little-endian u1/u2/i2/u4/i4/f4/f8)"),
            ))
        }
    };
    let n = (rows * cols) as usize;
    let body = &bytes[data_start..];
    if body.len() < n * size {
        return Err(bad(&format!(
            "the header says {cols}x{rows} {descr} ({} bytes) but the file holds {}",
            n * size,
            body.len()
        )));
    }
    let chunk = |i: usize| &body[i * size..(i + 1) * size];
    let v: Vec<f64> = (0..n)
        .map(|i| {
            let c = chunk(i);
            match (kind, size) {
                ("u", 1) => c[0] as f64,
                ("u", 2) => u16::from_le_bytes([c[0], c[1]]) as f64,
                ("i", 2) => i16::from_le_bytes([c[0], c[1]]) as f64,
                ("u", 4) => u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                ("i", 4) => i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                ("f", 4) => f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                _ => f64::from_le_bytes(c.try_into().expect("8 bytes")),
            }
        })
        .collect();
    let samples = if kind == "f" {
        Samples::Float(v)
    } else {
        Samples::Int(v, 8 * size as u32)
    };
    Ok(Decoded {
        rows: rows as usize,
        cols: cols as usize,
        channels: 1,
        samples,
    })
}

#[cfg(test)]
mod tests;
