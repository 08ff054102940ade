//! Error maps and the accuracy study.
//!
//! - `errormap`: signed distances of known offsets from a mesh, the PLY reader (binary and
//!   ascii), the measure-directory grid, error messages, and the CLI outputs.
//! - The study, in the cheap configuration [`AccuracyOptions::quick`] (a 320×240 crop of the
//!   paper's camera at its focal length, supersampling 1, calibration planes 0/45/90 mm), nominal
//!   and with k1 = −3 (crop; ≈ the full frame's −0.2 at the corner) and a 5° roll. Thresholds:
//!   - per-pixel height noise: measured ≈ 12 µm RMS on a plane (decode σ of a few 0.01 projector
//!     px at 8 bits and 0.43 mm of height per projector px, S/d of the paper rig, plus the
//!     calibration planes' own noise); the bound is 20 µm.
//!   - region means average N ≈ 10⁴ pixels, so noise alone gives SE ≈ 0.04–0.15 µm; but the
//!     line-shift estimator keeps a systematic error periodic in the line phase of ≈ 0.002 px
//!     RMS noise-free (`gcls bench decode` accuracy: 0.0016–0.0021 px ≈ 0.7–0.9 µm of height), which
//!     does not average out exactly over a region spanning a non-integer number of periods. So:
//!     plane bias within 1 µm; slot depth (a difference of two region means) within 1.5 µm of
//!     nominal; sphere radius within 3 µm (fit SE ≈ 0.3 µm, plus the 6-subdivision icosphere's
//!     facets lying up to ≈ 0.6 µm inside the nominal sphere); lateral (X, Y) RMS below 5 µm.
//!   - the distorted, rolled case must meet the same bounds: the calibration absorbs both.

mod common;

use std::io::Write;
use std::path::Path;

use gcls::app::accuracy::{fit_sphere, run_study, AccuracyOptions};
use gcls::errormap::*;
use gcls::mesh::Mesh;

fn write_binary_ply(path: &Path, pts: &[[f32; 3]], comment: &str) {
    let pts4: Vec<[f32; 4]> = pts.iter().map(|p| [p[0], p[1], p[2], 7.0]).collect();
    gcls::measure::write_ply(path, &pts4, comment).unwrap();
}

#[test]
fn signed_distances_of_offset_points() {
    let mesh = Mesh::gauge_block(&Default::default()).unwrap();
    let bvh = distance_bvh(&mesh);
    // On the top face at z = 20 and inside a slot floor (32 µm deep at x = −37.5).
    let pts = [
        [0.0, 0.0, 20.010],
        [0.0, 5.0, 19.995],
        [-37.5, 0.0, 20.0 - 0.032 + 0.004],
        [f32::NAN, 0.0, 0.0],
    ];
    let d = signed_distances(&bvh, &pts);
    assert!((d[0] - 0.010).abs() < 1e-5, "{d:?}");
    assert!((d[1] + 0.005).abs() < 1e-5, "{d:?}");
    assert!((d[2] - 0.004).abs() < 1e-5, "{d:?}");
    assert!(d[3].is_nan());
    let s = ErrorStats::of(&d);
    assert_eq!(s.count, 3);
    assert!((s.mean_mm - (0.010 - 0.005 + 0.004) / 3.0).abs() < 1e-6);
    assert!((s.max_abs_mm - 0.010).abs() < 1e-6);
    assert!((quantile(&[0.0, 1.0, 2.0, 3.0], 0.5) - 1.5).abs() < 1e-12);
    assert_eq!(nice_range(0.0031), 0.005);
    assert_eq!(nice_range(0.02), 0.02);
}

#[test]
fn ply_reader_binary_ascii_and_errors() {
    let dir = common::tempdir();
    let pts = vec![[1.0f32, 2.0, 3.0], [-4.5, 0.25, 1e-3]];
    let bin = dir.path().join("b.ply");
    write_binary_ply(&bin, &pts, "x y z in mm");
    let r = read_ply(&bin).unwrap();
    assert_eq!(r.xyz, pts);
    let asc = dir.path().join("a.ply");
    std::fs::write(
        &asc,
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty uchar red\nproperty double y\nproperty double z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n1 9 2 3\n-4.5 9 0.25 0.001\n",
    )
    .unwrap();
    assert_eq!(read_ply(&asc).unwrap().xyz, pts);
    // Truncated binary, missing property, not a PLY: errors name the file.
    let bytes = std::fs::read(&bin).unwrap();
    let cut = dir.path().join("cut.ply");
    std::fs::write(&cut, &bytes[..bytes.len() - 5]).unwrap();
    let e = read_ply(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.ply") && e.contains("truncated"), "{e}");
    let noz = dir.path().join("noz.ply");
    std::fs::write(
        &noz,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
    )
    .unwrap();
    let e = read_ply(&noz).unwrap_err().to_string();
    assert!(e.contains("noz.ply") && e.contains("'z'"), "{e}");
    let not = dir.path().join("not.ply");
    std::fs::write(&not, "hello\n").unwrap();
    assert!(read_ply(&not).unwrap_err().to_string().contains("not.ply"));
    // A camera-pixel cloud is refused; a mesh of the wrong kind is named.
    let px = dir.path().join("px.ply");
    write_binary_ply(&px, &pts, "x y in camera px (pixel centres), z in mm");
    let e = load_points(&px).unwrap_err().to_string();
    assert!(e.contains("px.ply") && e.contains("exploding"), "{e}");
    let e = load_mesh(&dir.path().join("part.stl"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("part.stl"), "{e}");
}

#[test]
fn errormap_from_a_ply_and_from_a_measure_directory() {
    let dir = common::tempdir();
    // The bundled gauge scene as the mesh; points on its top face with a known ±9 µm pattern.
    let scene = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/scenes/gauge.toml");
    let mut pts = Vec::new();
    for k in 0..400 {
        let x = -5.0 + (k % 20) as f32 * 0.5;
        let y = -5.0 + (k / 20) as f32 * 0.5;
        let e = if k % 2 == 0 { 0.009 } else { -0.009 };
        pts.push([x, y, 20.0 + e]);
    }
    let ply = dir.path().join("pts.ply");
    write_binary_ply(
        &ply,
        &pts,
        "x y z in mm (world, Z up, reference plane Z = 0)",
    );
    let out = dir.path().join("em");
    let s = run(&ply, &scene, &out, &ErrorMapOptions::default()).unwrap();
    assert_eq!(s.stats.count, 400);
    assert!(s.stats.mean_mm.abs() < 1e-5 && (s.stats.rms_mm - 0.009).abs() < 1e-5);
    assert_eq!(s.colour_range_mm, 0.01);
    for f in [
        "errors.npy",
        "errors.tiff",
        "errormap.png",
        "histogram.png",
        "errormap.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }

    // A measure-like directory: a 4×3 grid with a masked pixel and one without X, Y.
    let md = dir.path().join("measure");
    std::fs::create_dir(&md).unwrap();
    let (w, h) = (4u32, 3u32);
    let mut mask = vec![0u8; 12];
    mask[5] = 1;
    let mut xyz = vec![f32::NAN; 36];
    let mut cloud = Vec::new();
    for i in 0..12usize {
        if mask[i] == 0 && i != 7 {
            let p = [i as f32 * 0.5 - 3.0, 1.0, 20.0 + 0.001 * i as f32];
            xyz[3 * i..3 * i + 3].copy_from_slice(&p);
            cloud.push(p);
        }
    }
    gcls::io::write_png_gray8(&md.join("mask.png"), w, h, &mask).unwrap();
    gcls::io::write_npy_nd(&md.join("xyz.npy"), &[3, 4, 3], &xyz).unwrap();
    write_binary_ply(&md.join("points.ply"), &cloud, "x y z in mm");
    let out2 = dir.path().join("em2");
    let s = run(&md, &scene, &out2, &ErrorMapOptions::default()).unwrap();
    assert_eq!((s.layout.as_str(), s.width, s.height), ("pixels", 4, 3));
    let e: Vec<f32> = npyz::NpyFile::new(&std::fs::read(out2.join("errors.npy")).unwrap()[..])
        .unwrap()
        .into_vec()
        .unwrap();
    for i in 0..12 {
        if mask[i] != 0 || i == 7 {
            assert!(e[i].is_nan(), "pixel {i}");
        } else {
            assert!(
                (e[i] - 0.001 * i as f32).abs() < 2e-5,
                "pixel {i}: {}",
                e[i]
            );
        }
    }
    // A cloud that does not match the grid is refused, naming the file.
    write_binary_ply(&md.join("points.ply"), &cloud[..3], "x y z in mm");
    let e = run(
        &md,
        &scene,
        &dir.path().join("em3"),
        &ErrorMapOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("points.ply"), "{e}");
    assert!(!dir.path().join("em3").exists());

    // The CLI.
    let bin = env!("CARGO_BIN_EXE_gcls");
    let o = std::process::Command::new(bin)
        .args(["errormap"])
        .arg(&ply)
        .arg("--mesh")
        .arg(&scene)
        .arg("-o")
        .arg(dir.path().join("em4"))
        .args(["--range", "0.02"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("em4/errormap.json")).unwrap())
            .unwrap();
    assert_eq!(j["count"], 400);
    assert_eq!(j["colour_range_mm"], 0.02);
    let _ = std::io::stderr().flush();
}

#[test]
fn sphere_fit_recovers_a_cap() {
    // A noisy cap (normal z ≥ 0.5) of a 25 mm sphere centred at (1, −2, 3).
    let mut pts = Vec::new();
    let mut s = 1u64;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for i in 0..2000 {
        let th = (i as f64 / 2000.0) * 60f64.to_radians();
        let ph = i as f64 * 2.399963;
        let r = 25.0 + 0.01 * rnd();
        pts.push([
            1.0 + r * th.sin() * ph.cos(),
            -2.0 + r * th.sin() * ph.sin(),
            3.0 + r * th.cos(),
        ]);
    }
    let f = fit_sphere(&pts).unwrap();
    assert!((f.radius - 25.0).abs() < 1e-3, "{f:?}");
    assert!((f.centre[2] - 3.0).abs() < 1e-3, "{f:?}");
    assert!(f.rms < 0.004, "{f:?}");
}

#[test]
fn accuracy_study_meets_the_noise_bounds() {
    let gpu = common::gpu();
    let t = std::time::Instant::now();
    let report = run_study(&AccuracyOptions::quick(), gpu).unwrap();
    println!("{}", report.table());
    eprintln!("study: {:.1} s", t.elapsed().as_secs_f64());
    assert_eq!(report.cases.len(), 2);
    for c in &report.cases {
        let name = &c.case.name;
        assert!(c.calibration.valid_fraction > 0.99, "{name}");
        assert_eq!(c.planes.len(), 1);
        for p in &c.planes {
            assert!(p.valid_fraction > 0.95, "{name}: {p:?}");
            assert!(p.bias_mm.abs() < 1.0e-3, "{name}: plane bias {p:?}");
            assert!(p.rms_mm < 20e-3, "{name}: plane RMS {p:?}");
            assert!(p.xy_rms_mm < 5e-3, "{name}: lateral {p:?}");
        }
        let sp = c.sphere.as_ref().expect("sphere");
        assert!(sp.points > 5000, "{name}: {sp:?}");
        assert!(sp.radius_error_mm.abs() < 3e-3, "{name}: sphere {sp:?}");
        assert!(sp.centre_error_mm < 5e-3, "{name}: sphere {sp:?}");
        assert!(sp.mesh_bias_mm.abs() < 3e-3, "{name}: sphere {sp:?}");
        // The crop sees the two middle slots, 24 and 14 µm.
        assert_eq!(c.slots.len(), 2, "{name}: {:?}", c.slots);
        for g in &c.slots {
            assert!(
                g.floor_pixels > 2000 && g.top_pixels > 2000,
                "{name}: {g:?}"
            );
            assert!(g.error_mm.abs() < 1.5e-3, "{name}: slot {g:?}");
        }
        assert!(c.slots[0].depth_mm > c.slots[1].depth_mm + 5e-3, "{name}");
    }
}
