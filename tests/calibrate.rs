//! Pixel-to-pixel calibration and height measurement: GPU kernels against their CPU twins,
//! heights recovered on an analytic pinhole rig, the offset angle θ on a rolled camera, the
//! paper's Tables I–II, every edge case (masked pixels, bad configs, corrupt files) and the
//! CLI from plane stacks on disk to a point cloud.
//!
//! Tolerances:
//! - `calibrate` kernel: reason codes and plane counts exact; d, S, residual within
//!   `FIT_REL_TOLERANCE` relative. Both sides run the same f32 operations in the same order, but
//!   the GPU may contract `a + b·c` into a fused multiply-add, which changes the last bit of each
//!   sum; the Gram–Schmidt solve amplifies that by the system's condition (≈ 1e2 here).
//! - `measure` kernel: masks exact; h and X, Y within `HEIGHT_TOLERANCE_MM` (one division and a
//!   few multiply-adds in f32 on values ≤ 1e3: a few ulps).

mod common;

use gcls::calibrate::*;
use gcls::measure::gpu::HeightTimings;
use gcls::measure::{measure_codes, HeightInputs};
use gcls::synthetic::PinholeRig;

use common::Lcg;

const FIT_REL_TOLERANCE: f32 = 1e-3;
const HEIGHT_TOLERANCE_MM: f32 = 1e-3;

/// Calibration inputs from the rig: per plane (h, u code, xyz).
fn rig_planes(rig: &PinholeRig, heights: &[f64]) -> Vec<(f32, Vec<f32>, Vec<f32>)> {
    heights
        .iter()
        .map(|&h| {
            let t = rig.plane(h);
            (h as f32, t.u, t.xyz)
        })
        .collect()
}

fn fit(
    rig: &PinholeRig,
    planes: &[(f32, Vec<f32>, Vec<f32>)],
    with_xyz: bool,
    gpu: Option<&gcls::gpu::GpuContext>,
) -> Calibration {
    let fp: Vec<FitPlane> = planes
        .iter()
        .map(|(h, u, xyz)| FitPlane {
            height_mm: *h,
            code: u,
            xyz: with_xyz.then_some(xyz.as_slice()),
        })
        .collect();
    let reference = planes.iter().position(|p| p.0 == 0.0).unwrap();
    fit_planes(rig.camera_width, rig.camera_height, &fp, reference, gpu)
        .unwrap()
        .0
}

fn rel_close(a: f32, b: f32, tol: f32) -> bool {
    (a.is_nan() && b.is_nan()) || (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn calibrate_gpu_matches_cpu_on_noisy_planes_and_in_bands() {
    let Some(ctx) = common::gpu() else { return };
    let rig = PinholeRig::small();
    let mut planes = rig_planes(&rig, &[0.0, 12.0, 24.5, 37.0, 51.0]);
    let mut r = Lcg(7);
    for (_, u, xyz) in planes.iter_mut() {
        for i in 0..u.len() {
            u[i] += (0.02 * (r.next() - 0.5)) as f32;
            if r.next() < 0.08 {
                u[i] = f32::NAN;
            }
            if r.next() < 0.1 {
                xyz[3 * i] = f32::NAN;
            }
        }
    }
    let cpu = fit(&rig, &planes, true, None);
    let gpu = fit(&rig, &planes, true, Some(ctx));
    let mut small = gcls::gpu::GpuContext::open_required().unwrap();
    small.cap_binding_bytes(32 * 1024);
    let fp: Vec<FitPlane> = planes
        .iter()
        .map(|(h, u, xyz)| FitPlane {
            height_mm: *h,
            code: u,
            xyz: Some(xyz),
        })
        .collect();
    let (banded, bands) =
        fit_planes(rig.camera_width, rig.camera_height, &fp, 0, Some(&small)).unwrap();
    assert!(bands > 3, "expected several bands, got {bands}");
    let mut reasons = [0usize; 5];
    for (name, g) in [("gpu", &gpu), ("banded", &banded)] {
        for i in 0..cpu.pixels() {
            assert_eq!(g.reason[i], cpu.reason[i], "{name}: reason at pixel {i}");
            assert_eq!(
                g.planes_used[i], cpu.planes_used[i],
                "{name}: planes at {i}"
            );
            assert_eq!(
                g.xyz_reason.as_ref().unwrap()[i],
                cpu.xyz_reason.as_ref().unwrap()[i]
            );
            for (what, a, b) in [
                ("d", g.d_px[i], cpu.d_px[i]),
                ("S", g.s_mm[i], cpu.s_mm[i]),
                ("code_ref", g.code_ref_px[i], cpu.code_ref_px[i]),
                (
                    "X0",
                    g.x0_mm.as_ref().unwrap()[3 * i],
                    cpu.x0_mm.as_ref().unwrap()[3 * i],
                ),
                (
                    "V",
                    g.v.as_ref().unwrap()[3 * i + 1],
                    cpu.v.as_ref().unwrap()[3 * i + 1],
                ),
            ] {
                assert!(
                    rel_close(a, b, FIT_REL_TOLERANCE),
                    "{name}: {what} at pixel {i}: gpu {a} cpu {b}"
                );
            }
            // The residual is a small difference of heights: compare it in mm.
            let (a, b) = (g.residual_mm[i], cpu.residual_mm[i]);
            assert!(
                a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() < 1e-3),
                "{name}: residual at {i}: {a} {b}"
            );
        }
    }
    for &r in &cpu.reason {
        reasons[r as usize] += 1;
    }
    assert!(
        reasons[0] > 0 && reasons[1] > 0 && reasons[2] > 0,
        "{reasons:?}"
    );
}

#[test]
fn heights_are_recovered_on_an_analytic_rig() {
    let rig = PinholeRig::small();
    let planes = rig_planes(&rig, &[0.0, 10.0, 25.0, 40.0]);
    let devices: Vec<Option<&gcls::gpu::GpuContext>> = match common::gpu() {
        Some(g) => vec![None, Some(g)],
        None => vec![None],
    };
    for gpu in devices {
        let cal = fit(&rig, &planes, true, gpu);
        assert!(cal.valid_fraction() > 0.8, "valid {}", cal.valid_fraction());
        let inputs = HeightInputs::new(&cal);
        for h in [5.0, 17.5, 33.0, 40.0] {
            let truth = rig.plane(h);
            let out = measure_codes(
                rig.camera_width,
                rig.camera_height,
                &inputs,
                &truth.u,
                gpu,
                &mut HeightTimings::default(),
            )
            .unwrap();
            let xyz = out.xyz_mm.as_ref().unwrap();
            let (mut n, mut max_h, mut max_xy) = (0, 0f64, 0f64);
            for i in 0..out.mask.len() {
                if out.mask[i] != 0 {
                    assert!(out.height_mm[i].is_nan(), "masked pixel {i} has a height");
                    continue;
                }
                n += 1;
                max_h = max_h.max((out.height_mm[i] as f64 - h).abs());
                for c in 0..2 {
                    max_xy = max_xy.max((xyz[3 * i + c] - truth.xyz[3 * i + c]).abs() as f64);
                }
            }
            // f32 code maps of magnitude ~1e3 px hold ~6e-5 px; dh/dL ≈ 1.6 mm/px here.
            assert!(n > 10_000, "{n} valid pixels at h = {h}");
            assert!(
                max_h < 5e-4,
                "h = {h}: max height error {max_h} mm ({:?})",
                gpu.map(|g| g.describe())
            );
            assert!(max_xy < 5e-4, "h = {h}: max X/Y error {max_xy} mm");
        }
    }
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn height_gpu_matches_cpu() {
    let Some(ctx) = common::gpu() else { return };
    let rig = PinholeRig::small();
    let cal = fit(
        &rig,
        &rig_planes(&rig, &[0.0, 10.0, 25.0, 40.0]),
        true,
        None,
    );
    let inputs = HeightInputs::new(&cal);
    let mut code = rig.plane(20.0).u;
    let mut r = Lcg(3);
    for c in code.iter_mut() {
        if r.next() < 0.05 {
            *c = f32::NAN;
        }
        *c += (r.next() - 0.5) as f32;
    }
    // A pixel with d + L = 0 exactly: non-finite height.
    let mut inputs = inputs;
    let k = (0..code.len())
        .find(|&i| code[i].is_finite() && inputs.calib[i][3] == 1.0)
        .unwrap();
    inputs.calib[k] = [-5.0, 300.0, 100.0, 1.0];
    code[k] = 105.0;
    let (w, h) = (rig.camera_width, rig.camera_height);
    let cpu = measure_codes(w, h, &inputs, &code, None, &mut HeightTimings::default()).unwrap();
    let gpu = measure_codes(
        w,
        h,
        &inputs,
        &code,
        Some(ctx),
        &mut HeightTimings::default(),
    )
    .unwrap();
    // Bands of 960 px (partial texture rows only) and of 8,000 px (a whole 4096-texel row and
    // a partial one), each band written over the last.
    let banded: Vec<_> = [(16 * 1024, 20), (8000 * 16, 3)]
        .into_iter()
        .map(|(cap, bands)| {
            let mut small = gcls::gpu::GpuContext::open_required().unwrap();
            small.cap_binding_bytes(cap);
            let mut t = HeightTimings::default();
            let m = measure_codes(w, h, &inputs, &code, Some(&small), &mut t).unwrap();
            assert_eq!(t.bands, bands, "bands at a {cap}-byte binding cap");
            m
        })
        .collect();
    let mut seen = [0usize; 4];
    for g in [&gpu, &banded[0], &banded[1]] {
        for i in 0..cpu.mask.len() {
            assert_eq!(g.mask[i], cpu.mask[i], "mask at {i}");
            let (a, b) = (g.height_mm[i], cpu.height_mm[i]);
            assert!(
                a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() <= HEIGHT_TOLERANCE_MM),
                "h at {i}: {a} {b}"
            );
            let (a, b) = (
                g.xyz_mm.as_ref().unwrap()[3 * i],
                cpu.xyz_mm.as_ref().unwrap()[3 * i],
            );
            assert!(
                a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() <= HEIGHT_TOLERANCE_MM),
                "X at {i}: {a} {b}"
            );
        }
    }
    for &m in &cpu.mask {
        seen[m as usize] += 1;
    }
    assert_eq!(cpu.mask[k], 3, "d + L = 0 is non_finite");
    assert!(
        seen.iter().all(|&s| s > 0),
        "every measure reason: {seen:?}"
    );
}

#[test]
fn masked_pixels_too_few_planes_singular_and_reference() {
    // 4 pixels, planes at 0, 10, 20 mm.
    let refc = vec![100.0, 100.0, f32::NAN, 100.0];
    let p10 = vec![96.0, f32::NAN, 96.0, 105.0];
    let p20 = vec![92.2, 92.0, 92.0, 110.0];
    let planes = [
        FitPlane {
            height_mm: 0.0,
            code: &refc,
            xyz: None,
        },
        FitPlane {
            height_mm: 10.0,
            code: &p10,
            xyz: None,
        },
        FitPlane {
            height_mm: 20.0,
            code: &p20,
            xyz: None,
        },
    ];
    let mut gpus = vec![None];
    if let Some(g) = common::gpu() {
        gpus.push(Some(g));
    }
    for gpu in gpus {
        let (cal, _) = fit_planes(4, 1, &planes, 0, gpu).unwrap();
        // 0: valid; 1: one non-reference plane; 2: reference missing; 3: L ∝ h (S infinite).
        assert_eq!(cal.reason, vec![0, 2, 1, 3]);
        assert_eq!(cal.planes_used, vec![2, 1, 0, 2]);
        for i in 1..4 {
            assert!(cal.d_px[i].is_nan() && cal.s_mm[i].is_nan() && cal.residual_mm[i].is_nan());
        }
        assert!(cal.d_px[0].is_finite() && cal.residual_mm[0].is_finite());
    }
}

fn write_config(dir: &std::path::Path, body: &str) -> std::path::PathBuf {
    let p = dir.join("calib.toml");
    std::fs::write(&p, body).unwrap();
    p
}

#[test]
fn config_errors_name_the_entries() {
    let d = common::tempdir();
    let cases = [
        (
            "axis = \"columns\"\n[[plane]]\nstack = \"a\"\nheight_mm = 0.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n[[plane]]\nstack = \"c\"\nheight_mm = 10.0\n",
            "same height_mm",
        ),
        (
            "axis = \"columns\"\n[[plane]]\nstack = \"a\"\nheight_mm = 5.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n[[plane]]\nstack = \"c\"\nheight_mm = 20.0\n",
            "0 planes at height_mm = 0",
        ),
        (
            "axis = \"columns\"\n[[plane]]\nstack = \"a\"\nheight_mm = 0.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n",
            "at least 3",
        ),
        ("axis = \"diagonal\"\n", "diagonal"),
    ];
    for (body, want) in cases {
        let p = write_config(d.path(), body);
        let e = CalibConfig::load(&p).unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
        assert!(e.contains("calib.toml"), "error names the file: {e}");
    }
    let p = write_config(d.path(), "axis = \"columns\"\n[[plane]]\nstack = \"a\"\nheight_mm = 0.0\n[[plane]]\nstack = \"b\"\nheight_mm = 10.0\n[[plane]]\nstack = \"c\"\nheight_mm = 10.0\n");
    let e = CalibConfig::load(&p).unwrap_err().to_string();
    assert!(
        e.contains("/b") && e.contains("/c"),
        "duplicate names both entries: {e}"
    );
}

#[test]
fn calibration_file_round_trips_and_corruption_is_named() {
    let rig = PinholeRig::small();
    let planes = rig_planes(&rig, &[0.0, 10.0, 25.0]);
    let mut cal = fit(&rig, &planes, true, None);
    cal.axis = Some(gcls::pattern::Axis::Columns);
    cal.meta = serde_json::json!({"note": "test"});
    let d = common::tempdir();
    let path = d.path().join("c.gcal");
    cal.write(&path).unwrap();
    let back = Calibration::read(&path).unwrap();
    assert_eq!(back.width, cal.width);
    assert_eq!(back.reason, cal.reason);
    assert_eq!(back.x0_mm.as_ref().unwrap().len(), 3 * cal.pixels());
    for i in 0..cal.pixels() {
        assert_eq!(back.d_px[i].to_bits(), cal.d_px[i].to_bits());
    }
    let bytes = std::fs::read(&path).unwrap();
    let bad = d.path().join("bad.gcal");
    let mut flipped = bytes.clone();
    let k = flipped.len() - 100;
    flipped[k] ^= 0x40;
    for (what, data, want) in [
        ("flipped", flipped, "checksum"),
        ("truncated", bytes[..bytes.len() - 10].to_vec(), "truncated"),
        (
            "magic",
            b"PNG\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0".to_vec(),
            "magic",
        ),
        (
            "version",
            [&bytes[..8], &9u32.to_le_bytes(), &bytes[12..]].concat(),
            "version 9",
        ),
    ] {
        std::fs::write(&bad, &data).unwrap();
        let e = Calibration::read(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.gcal") && e.contains(want), "{what}: {e}");
    }
}

#[test]
fn offset_angle_table_reproduces_the_paper() {
    let thetas = [2.0, 4.0, 6.0, 8.0];
    let t = offset_angle_table(490.19, 160.91, 0.165, &[20.0, 50.0, 80.0], &thetas);
    // Paper 002, Table I (L error, px) and Table II (h error, mm), rows h = 20, 50, 80 mm.
    let table1 = [
        [0.025, 0.101, 0.223, 0.408],
        [0.068, 0.270, 0.610, 1.089],
        [0.116, 0.464, 1.048, 1.870],
    ];
    let table2 = [
        [0.0117, 0.0468, 0.1057, 0.1885],
        [0.0274, 0.1102, 0.2472, 0.4408],
        [0.0408, 0.1634, 0.3684, 0.6568],
    ];
    for (r, h) in [20.0, 50.0, 80.0].into_iter().enumerate() {
        for (c, th) in thetas.into_iter().enumerate() {
            let e = t
                .iter()
                .find(|e| e.height_mm == h && e.theta_deg == th)
                .unwrap();
            // Two printed entries disagree with the paper's own model (and with their
            // neighbours' trend): Table I at (20 mm, 6°) gives 0.2285 px, Table II at (50 mm, 4°)
            // 0.1096 mm. Every other entry matches within one unit of its last printed digit.
            let (tol_l, tol_h) = match (h as u32, th as u32) {
                (20, 6) => (6e-3, 1e-4),
                (50, 4) => (1e-3, 7e-4),
                _ => (1e-3, 1e-4),
            };
            assert!(
                (e.l_error_px - table1[r][c]).abs() < tol_l,
                "Table I at h {h}, θ {th}: {} vs {}",
                e.l_error_px,
                table1[r][c]
            );
            assert!(
                (e.h_error_mm - table2[r][c]).abs() < tol_h,
                "Table II at h {h}, θ {th}: {} vs {}",
                e.h_error_mm,
                table2[r][c]
            );
        }
    }
}

#[test]
fn theta_is_calibrated_on_a_rolled_camera() {
    let mut rig = PinholeRig::small();
    let roll = 6f64.to_radians();
    rig.camera_roll_rad = roll;
    let heights = [0.0, 10.0, 25.0, 40.0];
    let truths: Vec<_> = heights.iter().map(|&h| rig.plane(h)).collect();
    let planes: Vec<(f32, Vec<f32>, Vec<f32>)> = heights
        .iter()
        .zip(&truths)
        .map(|(&h, t)| (h as f32, t.u.clone(), t.xyz.clone()))
        .collect();
    let mut cal = fit(&rig, &planes, false, None);
    let two: Vec<TwoAxisPlane> = heights
        .iter()
        .zip(&truths)
        .map(|(&h, t)| TwoAxisPlane {
            height_mm: h as f32,
            u: &t.u,
            v: &t.v,
        })
        .collect();
    attach_theta(&mut cal, &two, 0);
    let theta = cal.theta_rad.as_ref().unwrap();
    let tr = cal.theta_reason.as_ref().unwrap();
    // The baseline runs along world +X, the projector sits at +X: a surface point above the
    // reference moves its correspondent towards −X in the world, i.e. along image x rotated by
    // the roll. Pinhole perspective makes the epipolar direction vary across the image; near the
    // centre it is the roll (mod π).
    let (w, h) = (rig.camera_width, rig.camera_height);
    let centre = (h / 2 * w + w / 2) as usize;
    assert_eq!(tr[centre], 0);
    let t = theta[centre] as f64;
    let off = (t - roll).rem_euclid(std::f64::consts::PI);
    let off = off.min(std::f64::consts::PI - off);
    assert!(
        off < 0.02,
        "θ at the centre {:.3}°, roll {:.3}°",
        t.to_degrees(),
        roll.to_degrees()
    );
    let valid = tr.iter().filter(|&&r| r == 0).count() as f64 / tr.len() as f64;
    assert!(valid > 0.5, "θ valid on {valid}");
    assert!(cal.pd_reason.as_ref().unwrap()[centre] == 0);
    // Cost of reading along rows: about L (1/cos θ − 1) per plane.
    let codes: Vec<(f64, &[f32])> = heights
        .iter()
        .zip(&truths)
        .map(|(&h, t)| (h, t.u.as_slice()))
        .collect();
    let summary = summarise_theta(&cal, &truths[0].u, &codes);
    assert_eq!(summary.uncalibrated_cost.len(), 3);
    for c in &summary.uncalibrated_cost {
        assert!(c.pixels > 1000, "{c:?}");
        let k = heights.iter().position(|&h| h == c.height_mm).unwrap();
        let lc = truths[k].u[centre]; // finite at the centre
        assert!(lc.is_finite());
        // L at the centre (camera px), and its row-reading error from the roll.
        let t = search_along(
            &truths[0].u,
            w,
            h,
            ((w / 2) as f64 + 0.5, (h / 2) as f64 + 0.5),
            (theta[centre].cos() as f64, theta[centre].sin() as f64),
            lc as f64,
        )
        .unwrap();
        let expect = t.abs() * (1.0 / roll.cos() - 1.0);
        assert!(
            c.l_error_max_px > 0.5 * expect && c.l_error_rms_px < 3.0 * expect + 0.01,
            "{c:?}, expected about {expect}"
        );
        assert!(c.h_error_max_mm > 0.0);
    }
}

/// Writes the stack of `rig` looking at the plane Z = `h` into `dir`, with truth/xyz.npy.
fn write_plane_stack(
    rig: &PinholeRig,
    set: &gcls::pattern::PatternSet,
    h: f64,
    dir: &std::path::Path,
) {
    let truth = rig.plane(h);
    let stack = rig.clean_stack(set, &truth.u, &truth.v, 16);
    stack.write(dir).unwrap();
    std::fs::create_dir_all(dir.join("truth")).unwrap();
    let mut buf = Vec::new();
    {
        use npyz::WriterBuilder;
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[rig.camera_height as u64, rig.camera_width as u64, 3])
            .writer(&mut buf)
            .begin_nd()
            .unwrap();
        w.extend(truth.xyz.iter().copied()).unwrap();
        w.finish().unwrap();
    }
    std::fs::write(dir.join("truth/xyz.npy"), buf).unwrap();
}

fn gcls_cmd(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn cli_calibrate_then_measure() {
    let mut rig = PinholeRig::small();
    rig.camera_roll_rad = 3f64.to_radians();
    let set = gcls::pattern::PatternSet::gcls(
        rig.projector,
        &[gcls::pattern::Axis::Columns, gcls::pattern::Axis::Rows],
        8,
        2,
        true,
    )
    .unwrap();
    let d = common::tempdir();
    let root = d.path();
    let heights = [0.0, 10.0, 25.0, 40.0];
    let mut toml = String::from("axis = \"columns\"\nmm_per_px = 1.5\n");
    for h in heights {
        let name = format!("h{:03}", h as u32);
        write_plane_stack(&rig, &set, h, &root.join(&name));
        toml += &format!(
            "[[plane]]\nstack = \"{name}\"\nheight_mm = {h:.1}\nxyz = \"{name}/truth/xyz.npy\"\n"
        );
    }
    write_plane_stack(&rig, &set, 17.5, &root.join("part"));
    let cfg = write_config(root, &toml);
    let cal = root.join("cal.gcal");
    let r = gcls_cmd(&[
        "calibrate".as_ref(),
        cfg.as_os_str(),
        "-o".as_ref(),
        cal.as_os_str(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("cal.gcal.json")).unwrap())
            .unwrap();
    assert!(
        summary["valid_fraction"].as_f64().unwrap() > 0.8,
        "{summary}"
    );
    assert!(
        summary["residual_rms_mm"].as_f64().unwrap() < 0.05,
        "{summary}"
    );
    assert_eq!(summary["exploding_vectors"], true);
    let theta = &summary["theta"];
    assert!(
        (theta["theta_mean_deg"].as_f64().unwrap().abs() - 3.0).abs() < 1.0
            || (theta["theta_mean_deg"].as_f64().unwrap().abs() - 177.0).abs() < 1.0,
        "{theta}"
    );
    assert_eq!(theta["uncalibrated_cost"].as_array().unwrap().len(), 3);
    for key in [
        "read_s", "decode_s", "fit_s", "theta_s", "write_s", "total_s",
    ] {
        assert!(summary["timings_s"][key].is_number(), "timings lack {key}");
    }
    let calib = Calibration::read(&cal).unwrap();
    assert!(calib.theta_rad.is_some() && calib.x0_mm.is_some());

    // Measure the part (a plane at 17.5 mm).
    let out = root.join("m");
    let args: Vec<&std::ffi::OsStr> = vec![
        "measure".as_ref(),
        root.join("part").into_os_string().leak(),
        "--calib".as_ref(),
        cal.as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ];
    let r = gcls_cmd(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for f in [
        "height.tiff",
        "height.npy",
        "height.png",
        "mask.png",
        "points.ply",
        "preview.png",
        "summary.json",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let mean = s["height_mean_mm"].as_f64().unwrap();
    assert!((mean - 17.5).abs() < 0.01, "mean height {mean}");
    assert!(s["valid_fraction"].as_f64().unwrap() > 0.7, "{s}");
    // No NaN without a mask saying so.
    let npy = std::fs::read(out.join("height.npy")).unwrap();
    let hmap: Vec<f32> = npyz::NpyFile::new(&npy[..]).unwrap().into_vec().unwrap();
    let mask = image::open(out.join("mask.png"))
        .unwrap()
        .to_luma8()
        .into_raw();
    let mut max_err = 0f64;
    for i in 0..hmap.len() {
        assert_eq!(
            hmap[i].is_nan(),
            mask[i] != 0,
            "pixel {i}: height {} mask {}",
            hmap[i],
            mask[i]
        );
        if mask[i] == 0 {
            max_err = max_err.max((hmap[i] as f64 - 17.5).abs());
        }
    }
    // Decode outliers at stripe edges (a known decoder limit: 0.1–0.25 px on ~0.1 % of the
    // pixels of these noise-free 16-bit stacks) pass into the heights at ~1.6 mm/px.
    let valid = mask.iter().filter(|&&m| m == 0).count();
    let far = (0..hmap.len())
        .filter(|&i| mask[i] == 0 && (hmap[i] - 17.5).abs() > 0.02)
        .count();
    assert!(
        far * 200 < valid,
        "{far} of {valid} pixels more than 0.02 mm off"
    );
    assert!(max_err < 0.5, "max height error {max_err} mm");
    // 16-bit PNG decodes back with the scale in the summary.
    let png = image::open(out.join("height.png"))
        .unwrap()
        .to_luma16()
        .into_raw();
    let (off, sc) = (
        s["png16"]["offset_mm"].as_f64().unwrap(),
        s["png16"]["scale_mm"].as_f64().unwrap(),
    );
    let i = mask.iter().position(|&m| m == 0).unwrap();
    assert!((off + (png[i] as f64 - 1.0) * sc - hmap[i] as f64).abs() <= sc);
    // The PLY parses: header, vertex count, binary body of 16 bytes a vertex, finite values.
    let ply = std::fs::read(out.join("points.ply")).unwrap();
    let end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&ply[..end]).unwrap();
    assert!(
        header.starts_with("ply\nformat binary_little_endian 1.0\n"),
        "{header}"
    );
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(count as u64, s["points"].as_u64().unwrap());
    assert!(count > 10_000);
    assert_eq!(ply.len() - end, count * 16);
    let body: Vec<f32> = ply[end..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    assert!(body.iter().all(|v| v.is_finite()));
    assert!(
        body.chunks(4).all(|p| (p[2] - 17.5).abs() < 0.5),
        "z of every point near 17.5 mm"
    );

    // A stack of another size: a clear error naming both, and no output.
    let other =
        gcls::pattern::PatternSet::gcls(rig.projector, &[gcls::pattern::Axis::Columns], 8, 2, true)
            .unwrap();
    let mut small = rig.clone();
    small.camera_width = 80;
    small.camera_height = 60;
    write_plane_stack(&small, &other, 5.0, &root.join("small"));
    let out2 = root.join("m2");
    let args: Vec<&std::ffi::OsStr> = vec![
        "measure".as_ref(),
        root.join("small").into_os_string().leak(),
        "--calib".as_ref(),
        cal.as_os_str(),
        "-o".as_ref(),
        out2.as_os_str(),
    ];
    let r = gcls_cmd(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(
        err.contains("cal.gcal")
            && err.contains("small")
            && err.contains("160x120")
            && err.contains("80x60"),
        "{err}"
    );
    assert!(!out2.exists());

    // A corrupt calibration file: named in the error.
    let bad = root.join("bad.gcal");
    let mut bytes = std::fs::read(&cal).unwrap();
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&bad, bytes).unwrap();
    let args: Vec<&std::ffi::OsStr> = vec![
        "measure".as_ref(),
        root.join("part").into_os_string().leak(),
        "--calib".as_ref(),
        bad.as_os_str(),
        "-o".as_ref(),
        out2.as_os_str(),
    ];
    let r = gcls_cmd(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.contains("bad.gcal"), "{err}");
    assert!(!out2.exists());

    // Planes of different sizes: calibrate refuses, naming both stacks.
    let toml2 = "axis = \"columns\"\n[[plane]]\nstack = \"h000\"\nheight_mm = 0.0\n[[plane]]\nstack = \"h010\"\nheight_mm = 10.0\n[[plane]]\nstack = \"small\"\nheight_mm = 5.0\n";
    std::fs::write(root.join("mixed.toml"), toml2).unwrap();
    let bad_out = root.join("mixed.gcal");
    let args: Vec<&std::ffi::OsStr> = vec![
        "calibrate".as_ref(),
        root.join("mixed.toml").into_os_string().leak(),
        "-o".as_ref(),
        bad_out.as_os_str(),
    ];
    let r = gcls_cmd(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        !r.status.success() && err.contains("small") && err.contains("h000"),
        "{err}"
    );
    assert!(!bad_out.exists());
}
