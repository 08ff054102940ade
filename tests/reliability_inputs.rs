//! Every input checked: sizes from headers and parameters before anything is allocated (bombs as
//! tiny crafted files), truncated and corrupt images, non-finite numbers in every config,
//! PLY element counts and values, manifests that reach outside their stack, files that are not
//! regular files, `.gcal` header tampering, contradictory calibration plane sets, and the
//! smaller CLI cases (bit depth, `--period 0`, `GCLS_REQUIRE_GPU`, a PNG given as STACK).
//!
//! Library calls are checked for the error's content; CLI calls for a non-zero exit, the
//! message, and that no output was left behind.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use gcls::pattern::{Axis, PatternSet, Projector};
use gcls::stack::{CameraInfo, Manifest, Stack, MANIFEST_NAME};

fn gcls() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_gcls"));
    c.env("GCLS_DEVICE", "cpu").env_remove("GCLS_REQUIRE_GPU");
    c
}

/// Runs the CLI, expects failure, returns stderr.
fn fails(c: &mut Command) -> String {
    let out = c.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        !out.status.success(),
        "expected failure, got success: {err}"
    );
    assert_eq!(out.status.code(), Some(1), "exit code: {err}");
    err
}

/// Runs `f` on a thread and fails the test if it does not return within `secs`.
fn within<T: Send + 'static>(secs: u64, what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs))
        .unwrap_or_else(|_| panic!("{what}: did not return within {secs} s (blocked?)"))
}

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

/// A small valid 8-bit stack of constant PNG frames (16 × 8 px).
fn write_stack(dir: &Path) -> Manifest {
    std::fs::create_dir_all(dir).unwrap();
    let m = Manifest::for_pattern(
        &small_set(),
        CameraInfo {
            width: 16,
            height: 8,
            bit_depth: 8,
        },
    );
    for (i, f) in m.frames.iter().enumerate() {
        image::GrayImage::from_pixel(16, 8, image::Luma([(i * 7) as u8]))
            .save(dir.join(&f.file))
            .unwrap();
    }
    write_manifest(dir, &m);
    m
}

fn write_manifest(dir: &Path, m: &Manifest) {
    std::fs::write(
        dir.join(MANIFEST_NAME),
        serde_json::to_string_pretty(m).unwrap(),
    )
    .unwrap();
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join(MANIFEST_NAME);
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, v.to_string()).unwrap();
}

// ---------------------------------------------------------------------------------------------
// Bombs: sizes from headers and parameters.

fn crc32(data: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in data {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG of a few dozen bytes whose header claims `width × height` 8-bit gray pixels.
fn bomb_png(width: u32, height: u32) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        out.extend((data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend(crc32(&body).to_be_bytes());
    };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend(height.to_be_bytes());
    ihdr.extend([8, 0, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]);
    chunk(b"IEND", &[]);
    out
}

/// A stack whose manifest claims `width × height` px, with bomb PNG frames that claim it too.
fn bomb_stack(dir: &Path, width: u32, height: u32) {
    std::fs::create_dir_all(dir).unwrap();
    let m = Manifest::for_pattern(
        &small_set(),
        CameraInfo {
            width,
            height,
            bit_depth: 8,
        },
    );
    for f in &m.frames {
        std::fs::write(dir.join(&f.file), bomb_png(width, height)).unwrap();
    }
    write_manifest(dir, &m);
}

#[test]
fn bomb_stacks_are_refused_before_allocating() {
    let d = common::tempdir();
    // More pixels than 32-bit indices reach: refused by the manifest check.
    let s1 = d.path().join("huge");
    bomb_stack(&s1, 100_000, 100_000);
    let e = Stack::read(&s1).unwrap_err().to_string();
    assert!(e.contains("camera") && e.contains("100000x100000"), "{e}");
    // Within 32 bits, but beyond the memory given: the error names the field and the memory.
    let s2 = d.path().join("big");
    bomb_stack(&s2, 60_000, 60_000);
    let out = d.path().join("out");
    let err = fails(gcls().env("GCLS_MEMORY_LIMIT_MB", "1024").args([
        "decode".as_ref(),
        s2.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    assert!(
        err.contains("camera") && err.contains("needs") && err.contains("GiB"),
        "{err}"
    );
    assert!(!out.exists());
    // A frame whose header is larger than the manifest's camera: a size mismatch, not a decode.
    let s3 = d.path().join("frame");
    let m = write_stack(&s3);
    std::fs::write(s3.join(&m.frames[2].file), bomb_png(50_000, 50_000)).unwrap();
    let e = Stack::read(&s3).unwrap_err().to_string();
    assert!(
        e.contains(&m.frames[2].file) && e.contains("50000x50000"),
        "{e}"
    );
    // The same as a (non-PNG) TIFF name: the header's size is read before decoding.
    let tif = s3.join("bomb.tif");
    let mut t = b"II*\0\x08\0\0\0".to_vec();
    // One IFD: width, height (LONG), bits 8, no compression, photometric 1, strip offset/count.
    let entries: [(u16, u16, u32); 7] = [
        (256, 4, 50_000),
        (257, 4, 50_000),
        (258, 3, 8),
        (259, 3, 1),
        (262, 3, 1),
        (273, 4, 200),
        (279, 4, 10),
    ];
    t.extend((entries.len() as u16).to_le_bytes());
    for (tag, ty, v) in entries {
        t.extend(tag.to_le_bytes());
        t.extend(ty.to_le_bytes());
        t.extend(1u32.to_le_bytes());
        t.extend(v.to_le_bytes());
    }
    t.extend(0u32.to_le_bytes());
    t.resize(210, 0);
    std::fs::write(&tif, t).unwrap();
    let mut m2 = m.clone();
    m2.frames[2].file = "bomb.tif".into();
    write_manifest(&s3, &m2);
    let e = Stack::read(&s3).unwrap_err().to_string();
    assert!(e.contains("bomb.tif") && e.contains("50000x50000"), "{e}");
}

#[test]
fn bomb_projector_and_scene_camera_are_refused() {
    let d = common::tempdir();
    let out = d.path().join("p");
    let err = fails(gcls().args([
        "patterns".as_ref(),
        "--projector".as_ref(),
        "100000x100000".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    assert!(
        err.contains("projector") && err.contains("100000x100000"),
        "{err}"
    );
    let err = fails(gcls().env("GCLS_MEMORY_LIMIT_MB", "64").args([
        "patterns".as_ref(),
        "--projector".as_ref(),
        "20000x20000".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    assert!(err.contains("projector") && err.contains("needs"), "{err}");
    assert!(!out.exists());

    let scene = |w: u32, h: u32| {
        format!(
            "[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = {w}\nheight = {h}\n[[mesh]]\npart = \"plane\"\n"
        )
    };
    let e = gcls::scene::Scene::parse(&scene(100_000, 100_000), Path::new("s.toml"), d.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("rig.camera") && e.contains("100000x100000"),
        "{e}"
    );
    let path = d.path().join("big.toml");
    std::fs::write(&path, scene(40_000, 40_000)).unwrap();
    let err = fails(gcls().env("GCLS_MEMORY_LIMIT_MB", "1024").args([
        "synth".as_ref(),
        path.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    assert!(err.contains("rig.camera") && err.contains("needs"), "{err}");
    assert!(!out.exists());
}

/// Exceeded bounds are `Error::Limits` (field, value, bound), bad values `Error::Param`; a
/// `.gcal` that does not parse is `Error::Calibration`.
#[test]
fn exceeded_bounds_are_limits_errors() {
    use gcls::{limits, Error};
    match limits::check_pixels("camera", 100_000, 100_000) {
        Err(Error::Limits {
            field,
            value,
            bound,
        }) => {
            assert_eq!(field, "camera");
            assert!(value.contains("100000x100000"), "{value}");
            assert!(bound.contains("32-bit pixel indices"), "{bound}");
        }
        other => panic!("expected a limits error, got {other:?}"),
    }
    let e = limits::product("ply element vertex", &[u64::MAX, 24]).unwrap_err();
    assert!(matches!(e, Error::Limits { .. }), "{e:?}");
    assert!(e.to_string().contains("overflows 64 bits"), "{e}");
    let e = limits::check_memory("camera", "the decode", u64::MAX).unwrap_err();
    assert!(matches!(e, Error::Limits { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.starts_with("camera: the decode needs"), "{msg}");
    assert!(msg.contains("of memory, more than the"), "{msg}");
    // A bad value is still a parameter error, not an exceeded bound.
    assert!(matches!(
        limits::check_pixels("camera", 0, 480),
        Err(Error::Param { .. })
    ));
    assert!(matches!(
        gcls::calibrate::Calibration::from_bytes(b"not a calibration file"),
        Err(Error::Calibration { .. })
    ));
}

#[test]
fn ply_counts_and_values_are_checked() {
    let d = common::tempdir();
    let ply = d.path().join("p.ply");
    let read = |body: &[u8]| {
        std::fs::write(&ply, body).unwrap();
        gcls::errormap::read_ply(&ply).map(|p| p.xyz)
    };
    let head = |format: &str, n: u64, ty: &str| {
        format!(
            "ply\nformat {format} 1.0\nelement vertex {n}\nproperty {ty} x\nproperty {ty} y\nproperty {ty} z\nend_header\n"
        )
    };
    // A 4294967296-vertex header in a 200-byte file: refused by the file's size, not allocated.
    for format in ["binary_little_endian", "ascii"] {
        let mut b = head(format, 4_294_967_296, "float").into_bytes();
        b.resize(200, b'0');
        let e = read(&b).unwrap_err().to_string();
        assert!(
            e.contains("p.ply") && e.contains("element vertex 4294967296") && e.contains("bytes"),
            "{format}: {e}"
        );
    }
    let e = read(head("ascii", u64::MAX, "double").as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("overflows") || e.contains("needs"), "{e}");
    // 0 vertices: no statistics to give.
    let e = read(head("ascii", 0, "float").as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("0 vertices"), "{e}");
    // uchar above 255, a fraction in an int, non-finite floats.
    let e = read(format!("{}1 2 256\n", head("ascii", 1, "uchar")).as_bytes())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("256") && e.contains("uchar") && e.contains("vertex 0"),
        "{e}"
    );
    let e = read(format!("{}1 2.5 3\n", head("ascii", 1, "int")).as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("2.5") && e.contains("int"), "{e}");
    for bad in ["nan", "inf", "1e39"] {
        let e = read(format!("{}1 2 3\n4 {bad} 6\n", head("ascii", 2, "float")).as_bytes())
            .unwrap_err()
            .to_string();
        assert!(e.contains("vertex 1"), "{bad}: {e}");
    }
    // Extra rows (ascii) and extra bytes (binary) after the announced vertices.
    let e = read(format!("{}1 2 3\n4 5 6\n", head("ascii", 1, "float")).as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("1 lines after"), "{e}");
    let mut b = head("binary_little_endian", 1, "float").into_bytes();
    for v in [1f32, 2.0, 3.0, 4.0] {
        b.extend(v.to_le_bytes());
    }
    let e = read(&b).unwrap_err().to_string();
    assert!(e.contains("4 bytes after"), "{e}");
    // Short rows, and the good cases.
    let e = read(format!("{}1 2\n", head("ascii", 1, "float")).as_bytes())
        .unwrap_err()
        .to_string();
    assert!(e.contains("2 values"), "{e}");
    assert_eq!(
        read(format!("{}1 2 255\n\n", head("ascii", 1, "uchar")).as_bytes()).unwrap(),
        vec![[1.0, 2.0, 255.0]]
    );
    b.truncate(b.len() - 4);
    assert_eq!(read(&b).unwrap(), vec![[1.0, 2.0, 3.0]]);
}

#[test]
fn gcal_header_arithmetic_and_tampering() {
    use gcls::calibrate::Calibration;
    let n = 6 * 4;
    let cal = Calibration {
        width: 6,
        height: 4,
        axis: Some(Axis::Columns),
        d_px: vec![100.0; n],
        s_mm: vec![500.0; n],
        code_ref_px: vec![10.0; n],
        residual_mm: vec![0.0; n],
        planes_used: vec![2; n],
        reason: vec![0; n],
        meta: serde_json::json!({}),
        ..Default::default()
    };
    let bytes = cal.to_bytes();
    assert!(Calibration::from_bytes(&bytes).is_ok());
    // The checksum covers the header: swapping the names of the d and S planes is caught.
    let hlen = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let text = std::str::from_utf8(&bytes[20..20 + hlen]).unwrap();
    let swapped = text
        .replacen("\"name\": \"d\"", "\"name\": \"#\"", 1)
        .replacen("\"name\": \"S\"", "\"name\": \"d\"", 1)
        .replacen("\"name\": \"#\"", "\"name\": \"S\"", 1);
    assert_ne!(swapped, text);
    let mut tampered = bytes.clone();
    tampered[20..20 + hlen].copy_from_slice(swapped.as_bytes());
    let e = Calibration::from_bytes(&tampered).unwrap_err().to_string();
    assert!(e.contains("checksum") && e.contains("header"), "{e}");
    // A header of 4294967295 × 4294967295 px with a consistent checksum: the arithmetic is
    // checked, not wrapped.
    let huge = text
        .replacen("\"width\": 6", "\"width\": 4294967295", 1)
        .replacen("\"height\": 4", "\"height\": 4294967295", 1);
    let mut forged = bytes[..20].to_vec();
    forged[12..20].copy_from_slice(&(huge.len() as u64).to_le_bytes());
    forged.extend_from_slice(huge.as_bytes());
    forged.extend_from_slice(&bytes[20 + hlen..bytes.len() - 8]);
    let sum = fnv1a64(&forged);
    forged.extend(sum.to_le_bytes());
    let e = Calibration::from_bytes(&forged).unwrap_err().to_string();
    assert!(
        e.contains("4294967295x4294967295") && !e.contains("18446744039349813252"),
        "{e}"
    );
    // A version-1 file is refused with what to do.
    let mut v1 = bytes.clone();
    v1[8..12].copy_from_slice(&1u32.to_le_bytes());
    let e = Calibration::from_bytes(&v1).unwrap_err().to_string();
    assert!(
        e.contains("version 1") && e.contains("calibrate again"),
        "{e}"
    );
}

/// FNV-1a 64 over 8-byte little-endian words, then the remaining bytes (the `.gcal` checksum).
fn fnv1a64(data: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        h ^= u64::from_le_bytes(c.try_into().unwrap());
        h = h.wrapping_mul(0x100000001b3);
    }
    for &b in chunks.remainder() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

// ---------------------------------------------------------------------------------------------
// Corrupt images and non-finite numbers.

/// A small analytic stack, its frames saved as JPEG (quality 100), and its manifest.
fn write_jpeg_stack(dir: &Path) -> Manifest {
    std::fs::create_dir_all(dir).unwrap();
    let set = small_set();
    let scene = gcls::synthetic::AnalyticScene {
        camera: CameraInfo {
            width: 48,
            height: 32,
            bit_depth: 8,
        },
        u: [4.0, 1.1, 0.1, 0.0],
        v: [2.0, 0.0, 1.0, 0.0],
        black: 0.1,
        white: 0.8,
        blur_px: 0.5,
        noise_lsb: 0.0,
        seed: 3,
        shadows: vec![],
    };
    let (stack, _, _) = gcls::synthetic::generate(&set, &scene);
    let mut m = stack.manifest.clone();
    for (f, s) in m.frames.iter_mut().zip(&stack.frames) {
        f.file = f.file.replace(".png", ".jpg");
        let gcls::stack::Samples::U8(v) = s else {
            panic!("8-bit")
        };
        let img = image::GrayImage::from_raw(48, 32, v.clone()).unwrap();
        let mut buf = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, 100)
            .encode_image(&img)
            .unwrap();
        std::fs::write(dir.join(&f.file), buf).unwrap();
    }
    write_manifest(dir, &m);
    m
}

#[test]
fn truncated_and_corrupt_jpeg_frames_are_errors() {
    let d = common::tempdir();
    let m = write_jpeg_stack(d.path());
    let good = Stack::read(d.path()).unwrap();
    assert_eq!(good.frames.len(), m.frames.len());
    let f = d.path().join(&m.frames[3].file);
    let bytes = std::fs::read(&f).unwrap();
    // Truncated at three quarters: the `image` crate alone decodes this with exit 0.
    std::fs::write(&f, &bytes[..bytes.len() * 3 / 4]).unwrap();
    let e = Stack::read(d.path()).unwrap_err().to_string();
    assert!(
        e.contains(&m.frames[3].file) && e.contains("truncated JPEG"),
        "{e}"
    );
    // A truncated PNG (streamed row by row) names the file too.
    let p = common::tempdir();
    let m = write_stack(p.path());
    let f = p.path().join(&m.frames[1].file);
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..bytes.len() - 20]).unwrap();
    let e = Stack::read(p.path()).unwrap_err().to_string();
    assert!(e.contains(&m.frames[1].file), "{e}");
}

const BASE_SCENE: &str = r#"
seed = 3
supersampling = 1
[rig]
preset = "paper"
[rig.camera]
width = 64
height = 48
[rig.camera.distortion]
k1 = -0.1
[[mesh]]
part = "plane"
size_mm = [300.0, 200.0]
translate_mm = [0.0, 0.0, 0.0]
rotate_deg = [0.0, 0.0, 0.0]
scale = 1.0
"#;

/// Sets the dotted `field` (with `[i]` indices) of a TOML value.
fn set_field(v: &mut toml::Value, field: &str, x: toml::Value) {
    let mut cur = v;
    let parts: Vec<&str> = field.split('.').collect();
    for (k, part) in parts.iter().enumerate() {
        let (name, index) = match part.split_once('[') {
            Some((n, i)) => (n, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
            None => (*part, None),
        };
        let last = k + 1 == parts.len();
        let table = cur.as_table_mut().expect("table");
        if last && index.is_none() {
            table.insert(name.into(), x);
            return;
        }
        let next = table
            .entry(name)
            .or_insert_with(|| toml::Value::Table(Default::default()));
        cur = match index {
            Some(i) => {
                let arr = next.as_array_mut().expect("array");
                if last {
                    arr[i] = x;
                    return;
                }
                &mut arr[i]
            }
            None => next,
        };
    }
}

#[test]
fn non_finite_numbers_in_every_scene_field_are_named() {
    let d = common::tempdir();
    let base: toml::Value = toml::from_str(BASE_SCENE).unwrap();
    gcls::scene::Scene::parse(BASE_SCENE, Path::new("s.toml"), d.path()).unwrap();
    let nan = toml::Value::Float(f64::NAN);
    let inf = toml::Value::Float(f64::INFINITY);
    let arr = |v: [f64; 3]| toml::Value::Array(v.iter().map(|&x| x.into()).collect());
    let pair = |a: f64, b: f64| toml::Value::Array(vec![a.into(), b.into()]);
    let (n, i) = (f64::NAN, f64::INFINITY);
    let cases: Vec<(&str, toml::Value)> = vec![
        ("rig.camera.pose.eye_mm", arr([0.0, 0.0, n])),
        ("rig.camera.pose.target_mm", arr([i, 0.0, 0.0])),
        ("rig.camera.pose.up", arr([0.0, n, 0.0])),
        ("rig.camera.pose.roll_deg", nan.clone()),
        ("rig.camera.principal_px", pair(n, 24.0)),
        ("rig.camera.distortion.k1", nan.clone()),
        ("rig.camera.distortion.p2", inf.clone()),
        ("rig.camera.focal_px", pair(i, 3000.0)),
        ("rig.projector.focal_px", pair(3000.0, n)),
        ("rig.projector.pose.eye_mm", arr([i, 0.0, 490.0])),
        ("mesh[0].translate_mm", arr([0.0, n, 0.0])),
        ("mesh[0].rotate_deg", arr([0.0, 0.0, i])),
        ("mesh[0].scale", inf.clone()),
        ("mesh[0].size_mm", pair(i, 200.0)),
        ("light.white_level", inf.clone()),
        ("light.ambient_level", nan.clone()),
        ("sensor.read_noise_e", inf.clone()),
        ("sensor.full_well_e", inf.clone()),
    ];
    for (field, x) in cases {
        let mut v = base.clone();
        set_field(&mut v, field, x);
        let text = toml::to_string(&v).unwrap();
        let e = gcls::scene::Scene::parse(&text, Path::new("s.toml"), d.path())
            .err()
            .unwrap_or_else(|| panic!("{field}: accepted"))
            .to_string();
        assert!(e.contains(field) && e.contains("finite"), "{field}: {e}");
    }
    // An explicit pose matrix with a NaN.
    let text = format!(
        "{BASE_SCENE}\n[rig.projector.pose]\nmatrix = [[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [160.0, nan, 490.0, 1.0]]\n"
    );
    let e = gcls::scene::Scene::parse(&text, Path::new("s.toml"), d.path())
        .unwrap_err()
        .to_string();
    assert!(e.contains("rig.projector.pose.matrix[3][1]"), "{e}");
    // From the library without TOML: the same check on a SceneFile.
    let mut file = gcls::scene::Scene::parse(BASE_SCENE, Path::new("s.toml"), d.path())
        .unwrap()
        .file;
    file.mesh[0].albedo = f32::NAN;
    let e = gcls::scene::Scene::from_file(file, d.path())
        .unwrap_err()
        .to_string();
    assert!(e.contains("mesh[0].albedo"), "{e}");
}

#[test]
fn non_finite_numbers_in_calibration_config_and_cli_are_named() {
    let d = common::tempdir();
    let cfg = d.path().join("cal.toml");
    for (body, want) in [
        ("height_mm = nan", "height_mm is not finite"),
        ("height_mm = inf", "height_mm is not finite"),
        ("height_mm = 5.0\nmm_per_px_bad = 1", "unknown field"),
    ] {
        let text = format!(
            "axis = \"columns\"\n[[plane]]\nstack = \"a\"\nheight_mm = 0.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n[[plane]]\nstack = \"c\"\n{body}\n"
        );
        std::fs::write(&cfg, text).unwrap();
        let e = gcls::calibrate::CalibConfig::load(&cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("cal.toml") && e.contains(want), "{body}: {e}");
    }
    std::fs::write(
        &cfg,
        "axis = \"columns\"\nmm_per_px = inf\n[[plane]]\nstack = \"a\"\nheight_mm = 0.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n[[plane]]\nstack = \"c\"\nheight_mm = 20.0\n",
    )
    .unwrap();
    let e = gcls::calibrate::CalibConfig::load(&cfg)
        .unwrap_err()
        .to_string();
    assert!(e.contains("mm_per_px"), "{e}");
    // CLI floats.
    let s = d.path().join("s");
    write_stack(&s);
    let out = d.path().join("o");
    for (flag, v) in [
        ("--min-contrast", "nan"),
        ("--read-noise", "inf"),
        ("--shot-gain", "-1"),
    ] {
        let err = fails(
            gcls()
                .arg("decode")
                .arg(&s)
                .arg(format!("{flag}={v}"))
                .arg("-o")
                .arg(&out),
        );
        assert!(err.contains(flag), "{flag} {v}: {err}");
    }
    let err = fails(gcls().args([
        "errormap".as_ref(),
        s.as_os_str(),
        "--mesh".as_ref(),
        "m.obj".as_ref(),
        "--range".as_ref(),
        "nan".as_ref(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    assert!(err.contains("--range"), "{err}");
    assert!(!out.exists());
}

// ---------------------------------------------------------------------------------------------
// Manifests: escapes, special files, unknown keys.

#[test]
fn manifest_frames_stay_inside_the_stack() {
    let d = common::tempdir();
    let s = d.path().join("s");
    let m = write_stack(&s);
    let outside = d.path().join("outside.png");
    std::fs::copy(s.join(&m.frames[0].file), &outside).unwrap();
    let cases: Vec<(String, &str)> = vec![
        ("../outside.png".into(), "'..'"),
        (outside.display().to_string(), "absolute"),
        ("sub/../../outside.png".into(), "'..'"),
    ];
    for (file, want) in cases {
        let mut m2 = m.clone();
        m2.frames[0].file = file.clone();
        write_manifest(&s, &m2);
        let e = Stack::read(&s).unwrap_err().to_string();
        assert!(
            e.contains(want) && e.contains("--allow-outside") && e.contains("stack.json"),
            "{file}: {e}"
        );
    }
    // A symlink inside the stack to a file outside it.
    std::os::unix::fs::symlink(&outside, s.join("link.png")).unwrap();
    let mut m2 = m.clone();
    m2.frames[0].file = "link.png".into();
    write_manifest(&s, &m2);
    let e = Stack::read(&s).unwrap_err().to_string();
    assert!(e.contains("link") && e.contains("outside.png"), "{e}");
    // A symlink to a file inside the stack is fine.
    std::os::unix::fs::symlink(s.join(&m.frames[1].file), s.join("inner.png")).unwrap();
    m2.frames[0].file = "inner.png".into();
    write_manifest(&s, &m2);
    Stack::read(&s).unwrap();
    // --allow-outside reads the link out.
    m2.frames[0].file = "link.png".into();
    write_manifest(&s, &m2);
    let out = d.path().join("o");
    fails(gcls().args([
        "decode".as_ref(),
        s.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]));
    let r = gcls()
        .args([
            "--allow-outside".as_ref(),
            "decode".as_ref(),
            s.as_os_str(),
            "-o".as_ref(),
            out.as_os_str(),
        ])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
}

fn mkfifo(path: &Path) {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo only creates a file.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0, "mkfifo");
}

#[test]
fn fifos_and_directories_are_refused_without_blocking() {
    let d = common::tempdir();
    let s = d.path().join("s");
    let m = write_stack(&s);
    let frame = s.join(&m.frames[2].file);
    std::fs::remove_file(&frame).unwrap();
    mkfifo(&frame);
    let e = within(10, "stack with a FIFO frame", {
        let s = s.clone();
        move || Stack::read(&s).unwrap_err().to_string()
    });
    assert!(e.contains(&m.frames[2].file) && e.contains("FIFO"), "{e}");
    std::fs::remove_file(&frame).unwrap();
    std::fs::create_dir(&frame).unwrap();
    let e = Stack::read(&s).unwrap_err().to_string();
    assert!(e.contains("directory"), "{e}");
    // A FIFO as the manifest, a scene, a calibration config, a .gcal, a PLY and an OBJ.
    let fifo = d.path().join("fifo");
    mkfifo(&fifo);
    let f = fifo.clone();
    let errors: Vec<String> = within(10, "readers on a FIFO", move || {
        let json = f.with_extension("json");
        std::fs::rename(&f, &json).unwrap();
        let mut v = vec![Manifest::load(&json).unwrap_err().to_string()];
        std::fs::rename(&json, &f).unwrap();
        v.push(gcls::scene::Scene::load(&f).unwrap_err().to_string());
        v.push(
            gcls::calibrate::CalibConfig::load(&f)
                .unwrap_err()
                .to_string(),
        );
        v.push(
            gcls::calibrate::Calibration::read(&f)
                .unwrap_err()
                .to_string(),
        );
        v.push(gcls::errormap::read_ply(&f).unwrap_err().to_string());
        v.push(gcls::mesh::Mesh::load_obj(&f).unwrap_err().to_string());
        v
    });
    for e in errors {
        assert!(e.contains("FIFO"), "{e}");
    }
}

#[test]
fn unknown_manifest_keys_are_errors() {
    let d = common::tempdir();
    write_stack(d.path());
    /// The key an edit adds and the edit.
    type Edit = (&'static str, Box<dyn Fn(&mut serde_json::Value)>);
    let edits: Vec<Edit> = vec![
        ("colour", Box::new(|v| v["colour"] = true.into())),
        ("gain", Box::new(|v| v["camera"]["gain"] = 2.into())),
        (
            "exposure",
            Box::new(|v| v["frames"][0]["exposure"] = 3.into()),
        ),
        ("shift", Box::new(|v| v["frames"][3]["shift"] = 1.into())),
        ("gamma", Box::new(|v| v["pattern"]["gamma"] = 1.into())),
        (
            "dpi",
            Box::new(|v| v["pattern"]["projector"]["dpi"] = 1.into()),
        ),
    ];
    for (key, edit) in edits {
        write_stack(d.path());
        edit_manifest(d.path(), |v| edit(v));
        let e = Stack::read(d.path()).unwrap_err().to_string();
        assert!(e.contains(key) && e.contains("unknown field"), "{key}: {e}");
    }
}

// ---------------------------------------------------------------------------------------------
// Smaller CLI cases.

#[test]
fn small_cli_cases() {
    let d = common::tempdir();
    // --bit-depth 12 on 8-bit files: refused by `gcls stack` itself.
    let s = d.path().join("s");
    write_stack(&s);
    std::fs::remove_file(s.join(MANIFEST_NAME)).unwrap();
    let pat = d.path().join("pat");
    std::fs::create_dir(&pat).unwrap();
    let pm = serde_json::json!({
        "format": "gcls-patterns", "version": 1, "pattern": small_set(), "frames": []
    });
    std::fs::write(pat.join("patterns.json"), pm.to_string()).unwrap();
    let err = fails(gcls().args([
        "stack".as_ref(),
        s.as_os_str(),
        "--patterns".as_ref(),
        pat.as_os_str(),
        "--bit-depth".as_ref(),
        "12".as_ref(),
    ]));
    assert!(
        err.contains("--bit-depth") && err.contains("8-bit"),
        "{err}"
    );
    assert!(!s.join(MANIFEST_NAME).exists());
    // --period 0 is reported as --period.
    let out = d.path().join("o");
    let err = fails(gcls().args(["patterns", "--period", "0", "-o"]).arg(&out));
    assert!(err.contains("--period"), "{err}");
    // GCLS_REQUIRE_GPU=yes is an error naming the variable.
    let err = fails(gcls().env("GCLS_REQUIRE_GPU", "yes").arg("info"));
    assert!(
        err.contains("GCLS_REQUIRE_GPU") && err.contains("yes"),
        "{err}"
    );
    // A PNG as STACK.
    let m = write_stack(&s);
    let png = s.join(&m.frames[0].file);
    let err = fails(gcls().arg("decode").arg(&png).arg("-o").arg(&out));
    assert!(err.contains("stack directory"), "{err}");
    // A sample beyond the manifest's bit depth: the value, the pixel and the limit, in order.
    let s16 = d.path().join("s16");
    std::fs::create_dir(&s16).unwrap();
    let mut m16 = m.clone();
    m16.camera.bit_depth = 12;
    for f in &m16.frames {
        image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(16, 8, image::Luma([18486u16]))
            .save(s16.join(&f.file))
            .unwrap();
    }
    write_manifest(&s16, &m16);
    let e = Stack::read(&s16).unwrap_err().to_string();
    assert!(
        e.contains("sample value 18486 at pixel (0, 0) exceeds 4095"),
        "{e}"
    );
    assert!(!out.exists());
}

// ---------------------------------------------------------------------------------------------
// Calibration sanity.

/// Writes `dir` as the stack of the small pinhole rig looking at the plane Z = `h`; inside the
/// camera rectangle `block` (x0, y0, x1, y1) it sees Z = `h + block_mm` (a gauge block).
fn plane_stack(dir: &Path, h: f64, block: Option<([u32; 4], f64)>) {
    let rig = gcls::synthetic::PinholeRig::small();
    let set = PatternSet::gcls(rig.projector, &[Axis::Columns], 8, 2, true).unwrap();
    let mut t = rig.plane(h);
    if let Some(([x0, y0, x1, y1], dz)) = block {
        let top = rig.plane(h + dz);
        for y in y0..y1 {
            for x in x0..x1 {
                let i = (y * rig.camera_width + x) as usize;
                t.u[i] = top.u[i];
                t.v[i] = top.v[i];
            }
        }
    }
    rig.clean_stack(&set, &t.u, &t.v, 16).write(dir).unwrap();
}

fn calib_config(dir: &Path, planes: &[(&str, f64)]) -> PathBuf {
    let mut text = String::from("axis = \"columns\"\n");
    for (stack, h) in planes {
        text += &format!("[[plane]]\nstack = \"{stack}\"\nheight_mm = {h:.1}\n");
    }
    let p = dir.join("cal.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn calibration_refuses_contradictory_plane_sets() {
    use gcls::calibrate::{run_with, CalibOptions};
    let d = common::tempdir();
    let root = d.path();
    for (name, h) in [("h0", 0.0), ("h10", 10.0), ("h20", 20.0), ("h30", 30.0)] {
        plane_stack(&root.join(name), h, None);
    }
    plane_stack(&root.join("gauge"), 20.0, Some(([40, 30, 120, 90], 12.0)));
    let out = root.join("c.gcal");
    let strict = CalibOptions::default();
    // The good set calibrates, without warnings.
    let cfg = calib_config(
        root,
        &[("h0", 0.0), ("h10", 10.0), ("h20", 20.0), ("h30", 30.0)],
    );
    let (s, _) = run_with(&cfg, &out, None, &strict).unwrap();
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    std::fs::remove_file(&out).unwrap();
    /// The planes of a calibration (stack directory, height in mm) and the words its error must
    /// hold.
    type Case<'a> = (Vec<(&'a str, f64)>, &'a [&'a str]);
    let cases: Vec<Case> = vec![
        // One stack listed twice, the second time through another spelling of its path.
        (
            vec![
                ("h0", 0.0),
                ("h10", 10.0),
                ("h20", 20.0),
                ("./h0/../h10", 30.0),
            ],
            &["same stack", "planes 2", "and 4"],
        ),
        // Heights swapped between two planes (three planes: the fit alone is exact).
        (
            vec![("h0", 0.0), ("h10", 20.0), ("h20", 10.0)],
            &["contradict the codes"],
        ),
        // A gauge block scanned as the plane at 20 mm.
        (
            vec![("h0", 0.0), ("h10", 10.0), ("gauge", 20.0)],
            &["plane 3", "not planar"],
        ),
        // Four planes, one at a wrong height: the residual is far above the decode noise.
        (
            vec![("h0", 0.0), ("h10", 10.0), ("h20", 28.0), ("h30", 30.0)],
            &["fit residual", "decode noise"],
        ),
    ];
    for (planes, wants) in cases {
        let cfg = calib_config(root, &planes);
        let e = run_with(&cfg, &out, None, &strict).unwrap_err().to_string();
        for want in wants {
            assert!(
                e.contains(want) && e.contains("--force") && e.contains("cal.toml"),
                "{planes:?}: want '{want}' in {e}"
            );
        }
        assert!(!out.exists(), "{planes:?}: output written");
        // --force calibrates and records the findings.
        let (s, _) = run_with(&cfg, &out, None, &CalibOptions { force: true }).unwrap();
        assert!(!s.warnings.is_empty(), "{planes:?}");
        std::fs::remove_file(&out).unwrap();
    }
}
