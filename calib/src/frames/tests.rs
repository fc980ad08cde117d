//! The frame readers against the `image` crate's decoder (the long-standing reader) and against
//! files written by independent encoders (`tiff`, `ndarray-npy`, `image`).
use super::*;
use crate::manifest::{read_grey, Manifest, ManifestError};
use std::path::PathBuf;

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("svaf-frames-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ramp(n: usize, scale: u32) -> Vec<u16> {
    (0..n)
        .map(|i| ((i as u32 * 37 + 11) % scale) as u16)
        .collect()
}

fn write_tiff_pages(path: &Path, w: u32, h: u32, pages: &[Vec<u16>]) {
    let f = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
    for p in pages {
        enc.write_image::<tiff::encoder::colortype::Gray16>(w, h, p)
            .unwrap();
    }
}

fn grey(how_page: Option<u32>) -> FrameRead {
    FrameRead {
        page: how_page,
        bit_depth: 16,
        ..FrameRead::default()
    }
}

#[test]
fn png_frames_read_as_the_image_crate_reads_them() {
    let d = tmp("png");
    let (w, h) = (13u32, 7u32);
    let v16 = ramp((w * h) as usize, 65535);
    let p16 = d.join("g16.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, v16.clone())
        .unwrap()
        .save(&p16)
        .unwrap();
    let v8: Vec<u8> = ramp((w * h * 3) as usize, 255)
        .into_iter()
        .map(|v| v as u8)
        .collect();
    let p8 = d.join("rgb8.png");
    image::RgbImage::from_raw(w, h, v8)
        .unwrap()
        .save(&p8)
        .unwrap();
    for (p, ch, name) in [
        (&p16, Channel::Luma, "luma"),
        (&p8, Channel::Luma, "luma"),
        (&p8, Channel::G, "g"),
    ] {
        let a = read_frame(
            p,
            &FrameRead {
                channel: ch,
                ..grey(None)
            },
        )
        .unwrap();
        let b = read_grey(p, Some(name)).unwrap();
        assert_eq!((a.rows, a.cols), (b.rows, b.cols));
        for (x, y) in a.data.iter().zip(&b.data) {
            assert!(
                (x - y).abs() <= 1e-9 * y.abs().max(1.0),
                "{}: {x} vs {y}",
                p.display()
            );
        }
    }
    let a = read_frame(&p16, &grey(None)).unwrap();
    assert_eq!(a.data, v16.iter().map(|&v| v as f64).collect::<Vec<_>>());
}

#[test]
fn a_multi_page_tiff_is_read_by_page_and_refused_without_one() {
    let d = tmp("pages");
    let (w, h) = (9u32, 5u32);
    let pages: Vec<Vec<u16>> = (0..3)
        .map(|k| ramp((w * h) as usize, 1000 + 7 * k))
        .collect();
    let p = d.join("stack.tif");
    write_tiff_pages(&p, w, h, &pages);
    for (k, want) in pages.iter().enumerate() {
        let img = read_frame(&p, &grey(Some(k as u32))).unwrap();
        assert_eq!((img.cols, img.rows), (w as usize, h as usize));
        assert_eq!(img.data, want.iter().map(|&v| v as f64).collect::<Vec<_>>());
    }
    let e = read_frame(&p, &grey(None)).unwrap_err().to_string();
    assert!(e.contains("3 pages") && e.contains("stack.tif"), "{e}");
    let e = read_frame(&p, &grey(Some(3))).unwrap_err().to_string();
    assert!(e.contains("0..=2"), "{e}");
    // One page: no page needed, page 0 accepted.
    let one = d.join("one.tif");
    write_tiff_pages(&one, w, h, &pages[..1]);
    assert_eq!(
        read_frame(&one, &grey(None)).unwrap().data,
        read_frame(&one, &grey(Some(0))).unwrap().data
    );
}

#[test]
fn float_tiff_and_npy_frames_keep_their_values() {
    let d = tmp("float");
    let (w, h) = (6usize, 4usize);
    let vals: Vec<f32> = (0..w * h).map(|i| i as f32 * 0.37 - 1.5).collect();
    let p = d.join("f32.tif");
    {
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(w as u32, h as u32, &vals)
            .unwrap();
    }
    let img = read_frame(&p, &grey(None)).unwrap();
    assert_eq!(img.data, vals.iter().map(|&v| v as f64).collect::<Vec<_>>());

    use ndarray_npy::WriteNpyExt;
    let a32 = ndarray::Array2::from_shape_vec((h, w), vals.clone()).unwrap();
    let a64 = a32.mapv(|v| v as f64 * 3.0);
    let a16 = ndarray::Array2::from_shape_vec((h, w), ramp(w * h, 4096)).unwrap();
    for (name, want) in [
        ("a32.npy", a32.iter().map(|&v| v as f64).collect::<Vec<_>>()),
        ("a64.npy", a64.iter().copied().collect()),
        ("a16.npy", a16.iter().map(|&v| v as f64).collect()),
    ] {
        let path = d.join(name);
        let f = std::fs::File::create(&path).unwrap();
        match name {
            "a32.npy" => a32.write_npy(f).unwrap(),
            "a64.npy" => a64.write_npy(f).unwrap(),
            _ => a16.write_npy(f).unwrap(),
        }
        let img = read_frame(&path, &grey(None)).unwrap();
        assert_eq!((img.rows, img.cols), (h, w), "{name}");
        assert_eq!(img.data, want, "{name}");
    }
    let cube = ndarray::Array3::<f32>::zeros((2, 3, 4));
    let p3 = d.join("cube.npy");
    cube.write_npy(std::fs::File::create(&p3).unwrap()).unwrap();
    let e = read_frame(&p3, &grey(None)).unwrap_err().to_string();
    assert!(e.contains("2-D") && e.contains("cube.npy"), "{e}");
}

#[test]
fn an_npy_header_that_claims_a_huge_array_is_an_error_not_an_abort() {
    let d = tmp("huge");
    for (shape, phrase) in [
        ("(100000, 100000)", "pixels"),
        ("(10000, 10000)", "the file holds"),
    ] {
        let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
        let mut header = dict.into_bytes();
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(b' ');
        }
        header.push(b'\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(&header);
        bytes.extend_from_slice(&[0u8; 800]);
        let p = d.join("huge.npy");
        std::fs::write(&p, &bytes).unwrap();
        let e = read_frame(&p, &grey(None)).unwrap_err().to_string();
        assert!(e.contains(phrase) && e.contains("huge.npy"), "{shape}: {e}");
    }
}

#[test]
fn msb_aligned_12_bit_data_come_back_in_12_bit_adu() {
    let d = tmp("msb");
    let (w, h) = (8u32, 3u32);
    let adu = ramp((w * h) as usize, 4096);
    let stored: Vec<u16> = adu.iter().map(|&v| v << 4).collect();
    let p = d.join("msb.png");
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, stored)
        .unwrap()
        .save(&p)
        .unwrap();
    let how = FrameRead {
        bit_depth: 12,
        alignment: Alignment::Msb,
        ..FrameRead::default()
    };
    let img = read_frame(&p, &how).unwrap();
    assert_eq!(img.data, adu.iter().map(|&v| v as f64).collect::<Vec<_>>());
}

#[test]
fn a_file_no_reader_accepts_is_cannot_decode_with_the_supported_list() {
    let d = tmp("garbage");
    let p = d.join("frame.png");
    std::fs::write(&p, b"this is not an image at all").unwrap();
    let e = read_frame(&p, &grey(None)).unwrap_err().to_string();
    assert!(
        e.contains("cannot decode") && e.contains("NumPy") && e.contains("frame.png"),
        "{e}"
    );
    let e = read_frame(&d.join("absent.png"), &grey(None))
        .unwrap_err()
        .to_string();
    assert!(e.contains("absent.png"), "{e}");
}

fn manifest_with(
    d: &Path,
    camera_extra: &str,
    frame_extra: &str,
    file: &str,
) -> Result<Manifest, ManifestError> {
    let text = format!(
        "kind = \"psf_stack\"\n[optics]\nwavelength_nm = 530.0\nrelay_focal_mm = 85.0\n\
         objective_focal_mm = 40.0\nc0_m2 = 0.019\nstop_radius_mm = 6.25\n\
         plate_aperture_radius_mm = 6.25\n[camera]\npixel_pitch_um = 3.72\nbit_depth = 12\n\
         {camera_extra}\n[slm]\npixel_pitch_um = 3.74\n[[frame]]\nfile = \"{file}\"\n\
         object_diopter = 1.0\nramp_cycles_per_px = 0.0\n{frame_extra}\n"
    );
    std::fs::write(d.join("manifest.toml"), text).unwrap();
    Manifest::load(d)
}

#[test]
fn data_above_the_declared_bit_depth_are_refused_with_the_likely_cause() {
    let d = tmp("range");
    let (w, h) = (8u32, 3u32);
    let stored: Vec<u16> = ramp((w * h) as usize, 4096)
        .iter()
        .map(|&v| v << 4)
        .collect();
    image::ImageBuffer::<image::Luma<u16>, _>::from_raw(w, h, stored)
        .unwrap()
        .save(d.join("f.png"))
        .unwrap();
    let m = manifest_with(&d, "", "", "f.png").unwrap();
    let e = m.read_frame(&d, 0).unwrap_err().to_string();
    assert!(
        e.contains("frame[0].file") && e.contains("msb") && e.contains("4095"),
        "{e}"
    );
    let m = manifest_with(&d, "alignment = \"msb\"", "", "f.png").unwrap();
    let img = m.read_frame(&d, 0).unwrap();
    assert!(img.data.iter().all(|&v| v <= 4095.0));
    let e = manifest_with(&d, "alignment = \"middle\"", "", "f.png")
        .unwrap_err()
        .to_string();
    assert!(e.contains("camera.alignment") && e.contains("msb"), "{e}");
    let e = manifest_with(&d, "saturation_adu = 5000.0", "", "f.png")
        .unwrap_err()
        .to_string();
    assert!(e.contains("camera.saturation_adu"), "{e}");
}

#[test]
fn a_manifest_frame_names_its_page() {
    let d = tmp("mpage");
    let (w, h) = (5u32, 4u32);
    let pages: Vec<Vec<u16>> = (0..2).map(|k| ramp((w * h) as usize, 100 + k)).collect();
    write_tiff_pages(&d.join("s.tif"), w, h, &pages);
    let m = manifest_with(&d, "", "page = 1", "s.tif").unwrap();
    let img = m.read_frame(&d, 0).unwrap();
    assert_eq!(
        img.data,
        pages[1].iter().map(|&v| v as f64).collect::<Vec<_>>()
    );
    let m = manifest_with(&d, "", "", "s.tif").unwrap();
    let e = m.read_frame(&d, 0).unwrap_err().to_string();
    assert!(e.contains("2 pages") && e.contains("s.tif"), "{e}");
}
