//! The image-stack format: reading in any frame order, gray/RGB and 8/16-bit frames, and a
//! clear error for every kind of bad input, from the library and from the CLI (which must exit
//! non-zero and leave no partial output).

mod common;

use std::path::Path;

use gcls::pattern::*;
use gcls::stack::*;
use gcls::Error;

fn small_set() -> PatternSet {
    PatternSet::gcls(Projector { width: 64, height: 48 }, &[Axis::Columns], 8, 2, true).unwrap()
}

fn camera(bit_depth: u32) -> CameraInfo {
    CameraInfo { width: 16, height: 8, bit_depth }
}

/// Writes a small valid 8-bit stack (constant frames) and returns its directory.
fn write_stack(dir: &Path) -> Manifest {
    let m = Manifest::for_pattern(&small_set(), camera(8));
    for (i, f) in m.frames.iter().enumerate() {
        let img = image::GrayImage::from_pixel(16, 8, image::Luma([(i * 7) as u8]));
        img.save(dir.join(&f.file)).unwrap();
    }
    std::fs::write(dir.join(MANIFEST_NAME), serde_json::to_string_pretty(&m).unwrap()).unwrap();
    m
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_NAME);
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, v.to_string()).unwrap();
}

#[test]
fn reads_a_valid_stack() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    let s = Stack::read(d.path()).unwrap();
    assert_eq!(s.frames.len(), m.frames.len());
    assert_eq!(s.frames[3], Samples::U8(vec![21; 128]));
}

#[test]
fn missing_frame_names_the_file() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    std::fs::remove_file(d.path().join(&m.frames[5].file)).unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::MissingFrame { index: 5, .. }), "{e}");
    assert!(e.to_string().contains(&m.frames[5].file), "{e}");
}

#[test]
fn size_mismatch_names_both_sizes() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    image::GrayImage::new(15, 8).save(d.path().join(&m.frames[2].file)).unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("15x8") && e.contains("16x8") && e.contains(&m.frames[2].file), "{e}");
}

#[test]
fn unknown_role_is_a_manifest_error() {
    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| v["frames"][4]["role"] = "sinusoid".into());
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::Manifest { .. }), "{e}");
    assert!(e.to_string().contains("sinusoid") && e.to_string().contains("stack.json"), "{e}");
}

#[test]
fn unsupported_bit_depth_in_manifest() {
    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| v["camera"]["bit_depth"] = 14.into());
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::BitDepth { .. }), "{e}");
}

#[test]
fn frame_bit_depth_must_match_manifest() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([300u16])).save(d.path().join(&m.frames[0].file)).unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::BitDepth { .. }), "{e}");
    assert!(e.to_string().contains(&m.frames[0].file), "{e}");
}

#[test]
fn twelve_bit_samples_beyond_range_are_refused() {
    let d = common::tempdir();
    let mut m = write_stack(d.path());
    m.camera.bit_depth = 12;
    for f in &m.frames {
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([4000u16])).save(d.path().join(&f.file)).unwrap();
    }
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([5000u16])).save(d.path().join(&m.frames[1].file)).unwrap();
    std::fs::write(d.path().join(MANIFEST_NAME), serde_json::to_string(&m).unwrap()).unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("5000") && e.contains("pixel (0, 0)"), "{e}");
}

#[test]
fn unreadable_and_truncated_files_are_image_errors() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    std::fs::write(d.path().join(&m.frames[1].file), b"this is not a png").unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::Image { .. }) && e.to_string().contains(&m.frames[1].file), "{e}");

    let d = common::tempdir();
    let m = write_stack(d.path());
    let path = d.path().join(&m.frames[6].file);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::Image { .. }) && e.to_string().contains(&m.frames[6].file), "{e}");
}

#[test]
fn malformed_json_names_the_manifest_and_the_line() {
    let d = common::tempdir();
    write_stack(d.path());
    std::fs::write(d.path().join(MANIFEST_NAME), "{\n \"format\": \"gcls-stack\",\n oops }").unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("stack.json") && e.contains("line 3"), "{e}");
}

#[test]
fn missing_and_repeated_roles_are_refused() {
    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| {
        v["frames"].as_array_mut().unwrap().remove(3);
    });
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("no frame has role"), "{e}");

    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| v["frames"][1]["role"] = "white".into());
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("repeats role"), "{e}");

    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| v["frames"][2]["bit"] = 9.into());
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("gray bit 9"), "{e}");
}

#[test]
fn rgb_frames_are_converted_by_the_documented_rule() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    image::RgbImage::from_pixel(16, 8, image::Rgb([200, 100, 50])).save(d.path().join(&m.frames[0].file)).unwrap();
    let s = Stack::read(d.path()).unwrap();
    // (54*200 + 183*100 + 19*50 + 128) >> 8 = 117; 0.2126*200+0.7152*100+0.0722*50 = 117.66.
    assert_eq!(s.frames[0], Samples::U8(vec![117; 128]));
    let rgb16 = image::ImageBuffer::<image::Rgb<u16>, _>::from_pixel(16, 8, image::Rgb([60000u16, 30000, 1000]));
    let mut m16 = m.clone();
    m16.camera.bit_depth = 16;
    for f in &m16.frames {
        rgb16.save(d.path().join(&f.file)).unwrap();
    }
    std::fs::write(d.path().join(MANIFEST_NAME), serde_json::to_string(&m16).unwrap()).unwrap();
    let s = Stack::read(d.path()).unwrap();
    let expect = ((13933u64 * 60000 + 46871 * 30000 + 4732 * 1000 + 32768) >> 16) as u16;
    assert_eq!(s.frames[0], Samples::U16(vec![expect; 128]));
}

#[test]
fn tiff_bmp_and_jpeg_frames_are_read() {
    for ext in ["tiff", "bmp", "jpg"] {
        let d = common::tempdir();
        let mut m = write_stack(d.path());
        for (i, f) in m.frames.iter_mut().enumerate() {
            f.file = format!("frame{i}.{ext}");
            let img = image::RgbImage::from_pixel(16, 8, image::Rgb([100, 100, 100]));
            image::DynamicImage::ImageRgb8(img).save(d.path().join(&f.file)).unwrap();
        }
        std::fs::write(d.path().join(MANIFEST_NAME), serde_json::to_string(&m).unwrap()).unwrap();
        let s = Stack::read(d.path()).unwrap_or_else(|e| panic!("{ext}: {e}"));
        match &s.frames[0] {
            Samples::U8(v) => assert!(v.iter().all(|&p| (p as i32 - 100).abs() <= 2), "{ext}"),
            _ => panic!("{ext}: expected 8-bit"),
        }
    }
}

#[test]
fn cli_decode_of_bad_stack_fails_and_leaves_nothing() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    std::fs::remove_file(d.path().join(&m.frames[4].file)).unwrap();
    let out = d.path().join("decoded");
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls")).args(["--device", "cpu", "decode"]).arg(d.path()).arg("-o").arg(&out).output().unwrap();
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(stderr.contains(&m.frames[4].file), "{stderr}");
    assert!(!out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(d.path()).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name().to_string_lossy().contains("partial")).collect();
    assert!(leftovers.is_empty(), "partial output left: {leftovers:?}");
}

#[test]
fn cli_refuses_to_overwrite_a_foreign_directory() {
    let d = common::tempdir();
    write_stack(d.path());
    let out = d.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("thesis.tex"), "precious").unwrap();
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls")).args(["--device", "cpu", "decode"]).arg(d.path()).arg("-o").arg(&out).output().unwrap();
    assert!(!r.status.success());
    assert_eq!(std::fs::read_to_string(out.join("thesis.tex")).unwrap(), "precious");
}
