//! Mutation tests of every reader: random byte flips, byte overwrites and truncations (a seeded
//! PRNG) of valid files — stack manifest, scene TOML, calibration TOML, `.gcal`, PLY (ascii and
//! binary), OBJ, and PNG, JPEG and TIFF frames. Each mutation must end in a clean `Err` or an
//! `Ok`, never a panic (caught with `catch_unwind`), an abort or a hang (each reader's batch runs
//! on a thread with a deadline). A `.gcal` file is checksummed over its header and data, so every
//! one of its mutations must be an `Err`.
//!
//! CI runs `MUTATIONS_PER_READER` mutations per reader (about 200 in all, a few seconds);
//! `GCLS_MUTATIONS=N` runs N per reader instead (`GCLS_MUTATIONS=5000 cargo test --release
//! --test mutation` takes a few minutes), and `GCLS_MUTATION_SEED` changes the seed.

mod common;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::Duration;

use gcls::pattern::{Axis, PatternSet, Projector};
use gcls::stack::{CameraInfo, FrameEntry, Manifest, MANIFEST_NAME};

use common::Lcg;

/// Mutations per reader in CI.
const MUTATIONS_PER_READER: usize = 18;

fn mutations() -> usize {
    std::env::var("GCLS_MUTATIONS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(MUTATIONS_PER_READER)
}

fn seed() -> u64 {
    std::env::var("GCLS_MUTATION_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_26)
}

/// One mutation of `valid`: a bit flip, a random byte, a run of bytes set to 0xff or 0, a
/// truncation, or an interesting number written over a digit run (for text formats).
fn mutate(valid: &[u8], r: &mut Lcg) -> (String, Vec<u8>) {
    let mut b = valid.to_vec();
    let at = |r: &mut Lcg, len: usize| ((r.next() * len as f64) as usize).min(len - 1);
    match (r.next() * 6.0) as u32 {
        0 => {
            let i = at(r, b.len());
            let bit = (r.next() * 8.0) as u32;
            b[i] ^= 1 << bit;
            (format!("flip bit {bit} of byte {i}"), b)
        }
        1 => {
            let i = at(r, b.len());
            let v = (r.next() * 256.0) as u8;
            b[i] = v;
            (format!("byte {i} = {v}"), b)
        }
        2 => {
            let i = at(r, b.len());
            let n = 1 + (r.next() * 8.0) as usize;
            let v = if r.next() < 0.5 { 0xff } else { 0 };
            for x in b.iter_mut().skip(i).take(n) {
                *x = v;
            }
            (format!("{n} bytes from {i} = {v:#x}"), b)
        }
        3 => {
            let n = at(r, b.len());
            b.truncate(n);
            (format!("truncated to {n} bytes"), b)
        }
        4 => {
            // Over a run of ASCII digits: a huge, negative or non-finite number.
            let digits: Vec<usize> = (0..b.len()).filter(|&i| b[i].is_ascii_digit()).collect();
            if digits.is_empty() {
                return mutate(valid, r);
            }
            let i = digits[at(r, digits.len())];
            let end = (i..b.len())
                .find(|&j| !b[j].is_ascii_digit())
                .unwrap_or(b.len());
            let v = r.pick(&[
                "4294967296",
                "99999999999999999999",
                "-1",
                "0",
                "nan",
                "inf",
                "1e308",
            ]);
            b.splice(i..end, v.bytes());
            (format!("digits at {i} = {v}"), b)
        }
        _ => {
            let i = at(r, b.len());
            let n = 1 + (r.next() * 16.0) as usize;
            b.drain(i..(i + n).min(b.len()));
            (format!("{n} bytes cut at {i}"), b)
        }
    }
}

/// Runs `read` on `count` mutations of `valid`, written to `path`; fails on a panic, on a
/// hang (`deadline_s` for the batch), or on an `Ok` where `must_fail`.
fn fuzz(
    name: &'static str,
    valid: Vec<u8>,
    path: PathBuf,
    must_fail: bool,
    read: fn(&Path) -> Result<(), String>,
) {
    read(&path_with(&path, &valid)).unwrap_or_else(|e| panic!("{name}: the valid file fails: {e}"));
    let count = mutations();
    let deadline = Duration::from_secs(30 + count as u64 / 10);
    let (tx, rx) = std::sync::mpsc::channel();
    let s = seed() ^ name.len() as u64 ^ (name.as_bytes()[0] as u64) << 32;
    std::thread::spawn(move || {
        let mut r = Lcg(s);
        let mut failures = Vec::new();
        let (mut oks, mut errs) = (0, 0);
        for k in 0..count {
            let (what, bytes) = mutate(&valid, &mut r);
            path_with(&path, &bytes);
            match catch_unwind(AssertUnwindSafe(|| read(&path))) {
                Ok(Ok(())) if must_fail && bytes != valid => {
                    failures.push(format!("mutation {k} ({what}): accepted"))
                }
                Ok(Ok(())) => oks += 1,
                Ok(Err(e)) => {
                    errs += 1;
                    if e.trim().is_empty() {
                        failures.push(format!("mutation {k} ({what}): empty error"));
                    }
                }
                Err(_) => failures.push(format!("mutation {k} ({what}): panicked")),
            }
        }
        let _ = tx.send((failures, oks, errs));
    });
    let (failures, oks, errs) = rx
        .recv_timeout(deadline)
        .unwrap_or_else(|_| panic!("{name}: a mutation hung (no result within {deadline:?})"));
    eprintln!("{name}: {count} mutations, {oks} read, {errs} clean errors");
    assert!(failures.is_empty(), "{name}:\n{}", failures.join("\n"));
}

fn path_with(path: &Path, bytes: &[u8]) -> PathBuf {
    std::fs::write(path, bytes).unwrap();
    path.to_path_buf()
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

fn camera() -> CameraInfo {
    CameraInfo {
        width: 24,
        height: 16,
        bit_depth: 8,
    }
}

/// A gradient frame of the test camera.
fn frame_image() -> image::GrayImage {
    image::GrayImage::from_fn(24, 16, |x, y| image::Luma([(x * 9 + y * 5) as u8]))
}

fn err_string<T, E: std::fmt::Display>(r: Result<T, E>) -> Result<(), String> {
    r.map(|_| ()).map_err(|e| e.to_string())
}

#[test]
fn stack_manifest_mutations() {
    let d = common::tempdir();
    let m = Manifest::for_pattern(&small_set(), camera());
    for f in &m.frames {
        frame_image().save(d.path().join(&f.file)).unwrap();
    }
    let valid = serde_json::to_vec_pretty(&m).unwrap();
    fn read(p: &Path) -> Result<(), String> {
        err_string(gcls::stack::Stack::read(p))
    }
    fuzz(
        "stack.json",
        valid,
        d.path().join(MANIFEST_NAME),
        false,
        read,
    );
}

#[test]
fn scene_toml_mutations() {
    let d = common::tempdir();
    let valid = br#"seed = 3
supersampling = 1
[rig]
preset = "paper"
[rig.camera]
width = 40
height = 30
[rig.camera.distortion]
k1 = -0.1
[rig.camera.pose]
roll_deg = 2.0
[light]
white_level = 0.7
[sensor]
bit_depth = 12
[[mesh]]
part = "sphere"
radius_mm = 20.0
subdivisions = 2
translate_mm = [1.0, 2.0, 3.0]
rotate_deg = [0.0, 10.0, 0.0]
[[mesh]]
part = "gauge"
"#
    .to_vec();
    fn read(p: &Path) -> Result<(), String> {
        err_string(gcls::scene::Scene::load(p))
    }
    fuzz(
        "scene TOML",
        valid,
        d.path().join("scene.toml"),
        false,
        read,
    );
}

#[test]
fn calibration_toml_mutations() {
    let d = common::tempdir();
    let valid = br#"axis = "columns"
mm_per_px = 0.165
[[plane]]
stack = "h0"
height_mm = 0.0
[[plane]]
stack = "h10"
height_mm = 10.0
xyz = "h10/truth/xyz.npy"
[[plane]]
stack = "h25"
height_mm = 25.5
"#
    .to_vec();
    fn read(p: &Path) -> Result<(), String> {
        err_string(gcls::calibrate::CalibConfig::load(p))
    }
    fuzz(
        "calibration TOML",
        valid,
        d.path().join("cal.toml"),
        false,
        read,
    );
}

#[test]
fn gcal_mutations_are_all_errors() {
    let d = common::tempdir();
    let rig = gcls::synthetic::PinholeRig {
        camera_width: 12,
        camera_height: 8,
        ..gcls::synthetic::PinholeRig::small()
    };
    let planes: Vec<_> = [0.0, 10.0, 25.0]
        .iter()
        .map(|&h| (h, rig.plane(h)))
        .collect();
    let fit: Vec<gcls::calibrate::FitPlane> = planes
        .iter()
        .map(|(h, t)| gcls::calibrate::FitPlane {
            height_mm: *h as f32,
            code: &t.u,
            xyz: Some(&t.xyz),
        })
        .collect();
    let (mut cal, _) = gcls::calibrate::fit_planes(12, 8, &fit, 0, None).unwrap();
    cal.axis = Some(Axis::Columns);
    cal.meta = serde_json::json!({"note": "mutation test"});
    let valid = cal.to_bytes();
    fn read(p: &Path) -> Result<(), String> {
        err_string(gcls::calibrate::Calibration::read(p))
    }
    fuzz("gcal", valid, d.path().join("c.gcal"), true, read);
}

fn read_ply(p: &Path) -> Result<(), String> {
    err_string(gcls::errormap::read_ply(p))
}

#[test]
fn ply_ascii_mutations() {
    let d = common::tempdir();
    let mut text = String::from(
        "ply\nformat ascii 1.0\ncomment test\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
    );
    for i in 0..6 {
        text += &format!("{}.5 {} -{}.25 {}\n", i, i * 2, i, i * 40);
    }
    text += "3 0 1 2\n";
    fuzz(
        "PLY ascii",
        text.into_bytes(),
        d.path().join("p.ply"),
        false,
        read_ply,
    );
}

#[test]
fn ply_binary_mutations() {
    let d = common::tempdir();
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nproperty float intensity\nend_header\n".to_vec();
    for i in 0..5 {
        for v in [i as f32, 2.0 * i as f32, -1.5, 0.25] {
            b.extend(v.to_le_bytes());
        }
    }
    fuzz("PLY binary", b, d.path().join("b.ply"), false, read_ply);
}

#[test]
fn obj_mutations() {
    let d = common::tempdir();
    let valid = b"# test\no quad\nv 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\ng second\nv 0 0 5\nv 5 0 5\nv 0 5 5\nf -3 -2 -1\n".to_vec();
    fn read(p: &Path) -> Result<(), String> {
        err_string(gcls::mesh::Mesh::load_obj(p))
    }
    fuzz("OBJ", valid, d.path().join("m.obj"), false, read);
}

fn read_frame(p: &Path) -> Result<(), String> {
    let entry = FrameEntry {
        file: p.file_name().unwrap().to_string_lossy().into(),
        role: gcls::pattern::FrameRole::White,
    };
    err_string(gcls::stack::read_frame(p, 0, &entry, camera()))
}

fn encoded(format: image::ImageFormat) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    frame_image().write_to(&mut buf, format).unwrap();
    buf.into_inner()
}

#[test]
fn png_frame_mutations() {
    let d = common::tempdir();
    fuzz(
        "PNG frame",
        encoded(image::ImageFormat::Png),
        d.path().join("f.png"),
        false,
        read_frame,
    );
}

#[test]
fn jpeg_frame_mutations() {
    let d = common::tempdir();
    fuzz(
        "JPEG frame",
        encoded(image::ImageFormat::Jpeg),
        d.path().join("f.jpg"),
        false,
        read_frame,
    );
}

#[test]
fn tiff_frame_mutations() {
    let d = common::tempdir();
    fuzz(
        "TIFF frame",
        encoded(image::ImageFormat::Tiff),
        d.path().join("f.tif"),
        false,
        read_frame,
    );
}
