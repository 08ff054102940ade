//! The image-stack format: reading in any frame order, gray/RGB and 8/16-bit frames, and a
//! clear error for every kind of bad input, from the library and from the CLI (which must exit
//! non-zero and leave no partial output).

mod common;

use std::path::Path;

use gcls::pattern::*;
use gcls::stack::*;
use gcls::Error;

fn small_set() -> PatternSet {
    PatternSet::gcls(
        Projector {
            width: 64,
            height: 48,
        },
        &[Axis::Columns],
        8,
        2,
        true,
    )
    .unwrap()
}

fn camera(bit_depth: u32) -> CameraInfo {
    CameraInfo {
        width: 16,
        height: 8,
        bit_depth,
    }
}

/// Writes a small valid 8-bit stack (constant frames) and returns its directory.
fn write_stack(dir: &Path) -> Manifest {
    let m = Manifest::for_pattern(&small_set(), camera(8));
    for (i, f) in m.frames.iter().enumerate() {
        let img = image::GrayImage::from_pixel(16, 8, image::Luma([(i * 7) as u8]));
        img.save(dir.join(&f.file)).unwrap();
    }
    std::fs::write(
        dir.join(MANIFEST_NAME),
        serde_json::to_string_pretty(&m).unwrap(),
    )
    .unwrap();
    m
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_NAME);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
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
    image::GrayImage::new(15, 8)
        .save(d.path().join(&m.frames[2].file))
        .unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(
        e.contains("15x8") && e.contains("16x8") && e.contains(&m.frames[2].file),
        "{e}"
    );
}

#[test]
fn unknown_role_is_a_manifest_error() {
    let d = common::tempdir();
    write_stack(d.path());
    edit_manifest(d.path(), |v| v["frames"][4]["role"] = "sinusoid".into());
    let e = Stack::read(d.path()).unwrap_err();
    assert!(matches!(e, Error::Manifest { .. }), "{e}");
    assert!(
        e.to_string().contains("sinusoid") && e.to_string().contains("stack.json"),
        "{e}"
    );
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
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([300u16]))
        .save(d.path().join(&m.frames[0].file))
        .unwrap();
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
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([4000u16]))
            .save(d.path().join(&f.file))
            .unwrap();
    }
    image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([5000u16]))
        .save(d.path().join(&m.frames[1].file))
        .unwrap();
    std::fs::write(
        d.path().join(MANIFEST_NAME),
        serde_json::to_string(&m).unwrap(),
    )
    .unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(e.contains("5000") && e.contains("pixel (0, 0)"), "{e}");
}

#[test]
fn unreadable_and_truncated_files_are_image_errors() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    std::fs::write(d.path().join(&m.frames[1].file), b"this is not a png").unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(
        matches!(e, Error::Image { .. }) && e.to_string().contains(&m.frames[1].file),
        "{e}"
    );

    let d = common::tempdir();
    let m = write_stack(d.path());
    let path = d.path().join(&m.frames[6].file);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let e = Stack::read(d.path()).unwrap_err();
    assert!(
        matches!(e, Error::Image { .. }) && e.to_string().contains(&m.frames[6].file),
        "{e}"
    );
}

#[test]
fn malformed_json_names_the_manifest_and_the_line() {
    let d = common::tempdir();
    write_stack(d.path());
    std::fs::write(
        d.path().join(MANIFEST_NAME),
        "{\n \"format\": \"gcls-stack\",\n oops }",
    )
    .unwrap();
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
    image::RgbImage::from_pixel(16, 8, image::Rgb([200, 100, 50]))
        .save(d.path().join(&m.frames[0].file))
        .unwrap();
    let s = Stack::read(d.path()).unwrap();
    // (54*200 + 183*100 + 19*50 + 128) >> 8 = 117; 0.2126*200+0.7152*100+0.0722*50 = 117.66.
    assert_eq!(s.frames[0], Samples::U8(vec![117; 128]));
    let rgb16 = image::ImageBuffer::<image::Rgb<u16>, _>::from_pixel(
        16,
        8,
        image::Rgb([60000u16, 30000, 1000]),
    );
    let mut m16 = m.clone();
    m16.camera.bit_depth = 16;
    for f in &m16.frames {
        rgb16.save(d.path().join(&f.file)).unwrap();
    }
    std::fs::write(
        d.path().join(MANIFEST_NAME),
        serde_json::to_string(&m16).unwrap(),
    )
    .unwrap();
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
            image::DynamicImage::ImageRgb8(img)
                .save(d.path().join(&f.file))
                .unwrap();
        }
        std::fs::write(
            d.path().join(MANIFEST_NAME),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        let s = Stack::read(d.path()).unwrap_or_else(|e| panic!("{ext}: {e}"));
        match &s.frames[0] {
            Samples::U8(v) => assert!(v.iter().all(|&p| (p as i32 - 100).abs() <= 2), "{ext}"),
            _ => panic!("{ext}: expected 8-bit"),
        }
    }
}

/// JPEG frames are decoded by zune-jpeg directly (one strict pass, one-channel JPEGs straight to
/// luma): the samples must be exactly what the `image` crate's decoder gives, reduced to luma
/// as gcls reduces RGB (Rec. 709 weights in 8.8 fixed point), for gray and colour JPEGs with
/// texture (4:2:0 chroma, so upsampling matters).
#[test]
fn jpeg_frames_read_as_the_image_crate_decodes_them() {
    let (w, h) = (40u32, 24u32);
    let px = |x: u32, y: u32, k: u32| ((x * 37 + y * 11 + k * 53 + x * y) % 251) as u8;
    for colour in [false, true] {
        let d = common::tempdir();
        let mut m = Manifest::for_pattern(&small_set(), camera(8));
        m.camera.width = w;
        m.camera.height = h;
        let mut expected = Vec::new();
        for (i, f) in m.frames.iter_mut().enumerate() {
            let i = i as u32;
            f.file = format!("frame{i}.jpg");
            let path = d.path().join(&f.file);
            let img = if colour {
                image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(w, h, |x, y| {
                    image::Rgb([px(x, y, i), px(y, x, i + 1), px(x + y, x, i + 2)])
                }))
            } else {
                image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(w, h, |x, y| {
                    image::Luma([px(x, y, i)])
                }))
            };
            let mut buf = std::io::Cursor::new(Vec::new());
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 80)
                .encode_image(&img)
                .unwrap();
            std::fs::write(&path, buf.into_inner()).unwrap();
            let back = image::open(&path).unwrap();
            expected.push(match back {
                image::DynamicImage::ImageLuma8(b) => b.into_raw(),
                image::DynamicImage::ImageRgb8(b) => b
                    .pixels()
                    .map(|p| {
                        let [r, g, b] = p.0.map(u32::from);
                        ((54 * r + 183 * g + 19 * b + 128) >> 8) as u8
                    })
                    .collect(),
                other => panic!("unexpected {:?}", other.color()),
            });
        }
        std::fs::write(
            d.path().join(MANIFEST_NAME),
            serde_json::to_string(&m).unwrap(),
        )
        .unwrap();
        let s = Stack::read(d.path()).unwrap();
        for (i, (got, want)) in s.frames.iter().zip(&expected).enumerate() {
            assert_eq!(
                got,
                &Samples::U8(want.clone()),
                "colour {colour}, frame {i}"
            );
        }
    }
}

#[test]
fn cli_decode_of_bad_stack_fails_and_leaves_nothing() {
    let d = common::tempdir();
    let m = write_stack(d.path());
    std::fs::remove_file(d.path().join(&m.frames[4].file)).unwrap();
    let out = d.path().join("decoded");
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(["--device", "cpu", "decode"])
        .arg(d.path())
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(stderr.contains(&m.frames[4].file), "{stderr}");
    assert!(!out.exists());
    let leftovers: Vec<_> = std::fs::read_dir(d.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "partial output left: {leftovers:?}");
}

#[test]
fn cli_refuses_to_overwrite_a_foreign_directory() {
    let d = common::tempdir();
    write_stack(d.path());
    let o = common::tempdir();
    let out = o.path().join("mine");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("thesis.tex"), "precious").unwrap();
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(["--device", "cpu", "decode"])
        .arg(d.path())
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert_eq!(
        std::fs::read_to_string(out.join("thesis.tex")).unwrap(),
        "precious"
    );
}

/// Writes a stack whose camera sees the projector 1:1, frames in the order of `roles`, named
/// by `name`, lit/unlit at `levels`, saved as RGB when `rgb`, plus its manifest.
fn write_third_party(
    dir: &Path,
    set: &PatternSet,
    roles: &[FrameRole],
    cam: CameraInfo,
    name: impl Fn(usize) -> String,
    levels: (u8, u8),
    rgb: bool,
) {
    let mut frames = Vec::new();
    for (i, &role) in roles.iter().enumerate() {
        let file = name(i);
        let img = image::GrayImage::from_fn(cam.width, cam.height, |x, y| {
            image::Luma([if set.is_lit(role, x, y) {
                levels.0
            } else {
                levels.1
            }])
        });
        let img = image::DynamicImage::ImageLuma8(img);
        let img = if rgb {
            image::DynamicImage::ImageRgb8(img.to_rgb8())
        } else {
            img
        };
        img.save(dir.join(&file)).unwrap();
        frames.push(FrameEntry { file, role });
    }
    let m = Manifest {
        format: FORMAT.into(),
        version: 1,
        camera: cam,
        pattern: set.clone(),
        frames,
    };
    std::fs::write(
        dir.join(MANIFEST_NAME),
        serde_json::to_string_pretty(&m).unwrap(),
    )
    .unwrap();
}

/// A third-party stack in OpenCV GrayCodePattern's order: column bits MSB first as
/// pattern/inverse pairs, then row bits, then white and black, with OpenCV-like file names.
#[test]
fn opencv_ordered_stack_decodes_by_roles() {
    let projector = Projector {
        width: 64,
        height: 48,
    };
    let set = PatternSet::gray_only(projector, &[Axis::Columns, Axis::Rows], 1, true).unwrap();
    let mut roles = Vec::new();
    for axis in [Axis::Columns, Axis::Rows] {
        let bits = set.axis(axis).unwrap().gray_bits;
        for bit in (0..bits).rev() {
            roles.push(FrameRole::Gray {
                axis,
                bit,
                inverse: false,
            });
            roles.push(FrameRole::Gray {
                axis,
                bit,
                inverse: true,
            });
        }
    }
    roles.push(FrameRole::White);
    roles.push(FrameRole::Black);
    let d = common::tempdir();
    // The camera sees the projector 1:1 (camera pixel = projector pixel).
    let cam = CameraInfo {
        width: 64,
        height: 48,
        bit_depth: 8,
    };
    write_third_party(
        d.path(),
        &set,
        &roles,
        cam,
        |i| format!("pattern_{i:02}.png"),
        (230, 25),
        false,
    );
    let stack = Stack::read(d.path()).unwrap();
    assert_eq!(stack.manifest.roles().white, roles.len() - 2);
    let out =
        gcls::decode::decode(&stack, &Default::default(), None, &mut Default::default()).unwrap();
    for y in 0..48u32 {
        for x in 0..64u32 {
            let i = (y * 64 + x) as usize;
            assert_eq!(out.mask[i], 0);
            assert_eq!(out.axis(Axis::Columns).unwrap().stripe[i], x);
            assert_eq!(out.axis(Axis::Rows).unwrap().stripe[i], y);
        }
    }
}

/// Another vendor order: white and black first, then 10 column bits MSB first, no inverses.
#[test]
fn white_black_then_msb_first_without_inverse() {
    let set = PatternSet::gray_only(
        Projector {
            width: 1024,
            height: 8,
        },
        &[Axis::Columns],
        1,
        false,
    )
    .unwrap();
    assert_eq!(set.axes[0].gray_bits, 10);
    let mut roles = vec![FrameRole::White, FrameRole::Black];
    roles.extend((0..10).rev().map(|bit| FrameRole::Gray {
        axis: Axis::Columns,
        bit,
        inverse: false,
    }));
    let d = common::tempdir();
    let cam = CameraInfo {
        width: 1024,
        height: 2,
        bit_depth: 8,
    };
    write_third_party(
        d.path(),
        &set,
        &roles,
        cam,
        |i| format!("img{i}.bmp"),
        (200, 10),
        true,
    );
    let out = gcls::decode::decode(
        &Stack::read(d.path()).unwrap(),
        &Default::default(),
        None,
        &mut Default::default(),
    )
    .unwrap();
    assert!((0..1024).all(|x| out.axes[0].stripe[x] == x as u32 && out.mask[x] == 0));
}

/// With no Vulkan driver visible, `--device gpu` and `GCLS_REQUIRE_GPU=1` fail loudly, and
/// `auto` falls back to the CPU with a one-line notice.
#[test]
fn missing_adapter_fails_loudly_when_required() {
    let d = common::tempdir();
    write_stack(d.path());
    // Outputs beside the stack: one inside it would be refused as lying inside an input.
    let o = common::tempdir();
    let run = |device: &str, require: bool| {
        let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"));
        c.args(["--device", device, "decode"])
            .arg(d.path())
            .arg("-o")
            .arg(o.path().join(format!("out-{device}-{require}")));
        c.env("VK_ICD_FILENAMES", "/nonexistent.json")
            .env("VK_DRIVER_FILES", "/nonexistent.json")
            .env("WGPU_BACKEND", "vulkan");
        if require {
            c.env("GCLS_REQUIRE_GPU", "1");
        } else {
            c.env_remove("GCLS_REQUIRE_GPU");
        }
        c.output().unwrap()
    };
    let r = run("gpu", false);
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("no GPU adapter"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    let r = run("auto", true);
    assert!(!r.status.success());
    let r = run("auto", false);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(String::from_utf8_lossy(&r.stderr).contains("running the CPU path"));
    assert!(String::from_utf8_lossy(&r.stdout).contains("cpu"));
}

/// `gcls stack` on a directory of captured frames named `capture_1.png` … `capture_26.png`
/// (natural order, not lexicographic: 10 after 9), against the `gcls patterns` output that was
/// projected: the manifest it writes decodes exactly as the one the frames were made with.
/// Then the errors: an existing stack.json without `--force`, a file too many, a frame of
/// another size.
#[test]
fn cli_stack_writes_the_manifest_of_captured_frames() {
    let set = small_set();
    let patterns = common::tempdir();
    let pdir = patterns.path().join("patterns");
    gcls::pattern::write_projector_frames(&set, &pdir, None).unwrap();
    let d = common::tempdir();
    let cam = CameraInfo {
        width: 64,
        height: 48,
        bit_depth: 8,
    };
    let roles = set.frames();
    write_third_party(
        d.path(),
        &set,
        &roles,
        cam,
        |i| format!("capture_{}.png", i + 1),
        (220, 30),
        false,
    );
    let reference = Stack::read(d.path()).unwrap();
    std::fs::remove_file(d.path().join(MANIFEST_NAME)).unwrap();
    let stack_cli = |extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
            .arg("stack")
            .arg(d.path())
            .arg("--patterns")
            .arg(&pdir)
            .args(extra)
            .output()
            .unwrap()
    };
    let r = stack_cli(&[]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let written = Stack::read(d.path()).unwrap();
    assert_eq!(written.manifest, reference.manifest);
    let config = gcls::decode::DecodeConfig::default();
    let a = gcls::decode::decode(&reference, &config, None, &mut Default::default()).unwrap();
    let b = gcls::decode::decode(&written, &config, None, &mut Default::default()).unwrap();
    assert_eq!(a.mask, b.mask);
    assert_eq!(a.axes[0].stripe, b.axes[0].stripe);
    assert!(a.mask.iter().filter(|&&m| m == 0).count() > a.mask.len() / 2);

    // An existing manifest is kept without --force.
    let before = std::fs::read_to_string(d.path().join(MANIFEST_NAME)).unwrap();
    let r = stack_cli(&[]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--force"));
    assert_eq!(
        std::fs::read_to_string(d.path().join(MANIFEST_NAME)).unwrap(),
        before
    );
    // A file too many: both counts in the message.
    image::GrayImage::new(64, 48)
        .save(d.path().join("capture_99.png"))
        .unwrap();
    let r = stack_cli(&["--force"]);
    assert!(!r.status.success());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(
        stderr.contains(&format!("{} image files", roles.len() + 1))
            && stderr.contains(&format!("{} frames", roles.len())),
        "{stderr}"
    );
    // A frame of another size is named.
    std::fs::remove_file(d.path().join("capture_99.png")).unwrap();
    image::GrayImage::new(32, 48)
        .save(d.path().join("capture_7.png"))
        .unwrap();
    let r = stack_cli(&["--force"]);
    assert!(!r.status.success());
    assert!(
        String::from_utf8_lossy(&r.stderr).contains("capture_7.png"),
        "{}",
        String::from_utf8_lossy(&r.stderr)
    );
    assert_eq!(
        std::fs::read_to_string(d.path().join(MANIFEST_NAME)).unwrap(),
        before
    );
}

/// Runs `gcls args` as a child and returns its own peak resident set (bytes, its `VmHWM`).
fn child_peak_rss(args: &[&std::ffi::OsStr], scratch: &Path, must_succeed: bool) -> u64 {
    let file = scratch.join("peak-rss.txt");
    let s = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(args)
        .env(gcls::mem::PEAK_RSS_FILE_ENV, &file)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert_eq!(s.success(), must_succeed, "gcls {args:?}: {s}");
    std::fs::read_to_string(&file)
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// `gcls decode` holds its peak-memory bound (`Manifest::decode_peak_bytes`, docs/limits.md)
/// on a streamed PNG stack and on a JPEG stack (frames decoded whole): its peak resident set,
/// less that of the same binary failing at once on a missing stack, stays within the bound plus 24 MB for
/// the code and the threads a decode touches beyond that. Holding every PNG frame at once
/// (as a decode without streaming would) exceeds the bound by 2/3 of the stack.
#[cfg(target_os = "linux")]
#[test]
fn decode_peak_memory_stays_within_its_bound() {
    const SLACK: u64 = 24 << 20;
    let d = common::tempdir();
    let (stack, _) = gcls::app::bench::bench_stack(2048, 1536).unwrap();
    let png = d.path().join("png");
    stack.write(&png).unwrap();
    let jpeg = d.path().join("jpeg");
    gcls::app::bench::files::write_jpeg_stack(&stack, &jpeg, 95).unwrap();
    let frames_bytes: u64 = stack.frames.iter().map(|f| f.as_bytes().len() as u64).sum();
    drop(stack);
    // The program alone: a decode that fails at once on a missing stack.
    let missing = d.path().join("missing");
    let base = child_peak_rss(
        &[
            "--device".as_ref(),
            "cpu".as_ref(),
            "decode".as_ref(),
            missing.as_os_str(),
            "-o".as_ref(),
            missing.as_os_str(),
        ],
        d.path(),
        false,
    );
    for (dir, whole) in [(&png, 0u64), (&jpeg, 26)] {
        let (manifest, _) = Manifest::load(dir).unwrap();
        let bound = manifest.decode_peak_bytes(whole).unwrap();
        if whole == 0 {
            // The bound is tight enough to catch a decode that holds the whole stack.
            let maps = 2048 * 1536 * 21;
            assert!(
                maps + frames_bytes > bound + SLACK,
                "{bound} {frames_bytes}"
            );
        }
        let out = d.path().join(format!("out{whole}"));
        let peak = child_peak_rss(
            &[
                "--device".as_ref(),
                "cpu".as_ref(),
                "decode".as_ref(),
                dir.as_os_str(),
                "-o".as_ref(),
                out.as_os_str(),
            ],
            d.path(),
            true,
        );
        let used = peak.saturating_sub(base);
        assert!(
            used <= bound + SLACK,
            "{}: peak {peak} B, base {base} B, bound {bound} B",
            dir.display()
        );
    }
}
