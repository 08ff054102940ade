//! Scan synthesis: ground truth against analytic geometry (a plane's projector coordinates, a
//! box's shadow, lens distortion), decode(synth) against the truth, GPU against the CPU twins,
//! determinism of the noise, bands, scene-file errors and the CLI.
//!
//! Tolerances, GPU against CPU (raycast, shade, sensor kernels):
//! - truth masks exact except where a ray grazes a silhouette or shadow edge, where f32
//!   rounding in the two drivers' `sqrt`/division may tip the hit (≤ 0.1 % of pixels);
//! - truth projector coordinates within [`UV_TOLERANCE_PX`] and positions within
//!   [`XYZ_TOLERANCE_MM`] elsewhere (f32 ray arithmetic ~1e-7 relative at 500 mm);
//! - frames within 1 LSB, and equal on ≥ 99.5 % of pixels: the images are the same math in f32,
//!   but `log`, `sin`, `cos` and `sqrt` of the noise may differ in their last bits, which
//!   moves a digital number by one where the value sits within ~1e-4 LSB of a rounding edge,
//!   and a tipped edge ray changes a pixel's mean by one sample.

mod common;

use std::path::Path;

use gcls::scene::Scene;
use gcls::stack::Samples;
use gcls::synth::{render, Rendered, Truth};
use glam::{DVec3, Vec2};

const UV_TOLERANCE_PX: f32 = 2e-3;
const XYZ_TOLERANCE_MM: f32 = 1e-3;

/// The TOML of a small version of the paper's rig (160×120 camera, 1.32 mm per px at Z = 0),
/// `extra` appended after the camera table.
fn scene_text(extra: &str) -> String {
    format!(
        r#"
seed = 3
supersampling = 1
[rig]
preset = "paper"
[rig.camera]
width = 160
height = 120
focal_px = [371.35, 371.35]
{extra}
"#
    )
}

/// [`scene_text`] parsed, paths relative to the crate.
fn scene(extra: &str) -> Scene {
    let text = scene_text(extra);
    Scene::parse(
        &text,
        Path::new("test.toml"),
        Path::new(env!("CARGO_MANIFEST_DIR")),
    )
    .unwrap_or_else(|e| panic!("{e}"))
}

fn render_cpu(s: &Scene) -> Rendered {
    render(s, None, &mut |_, _| {}).unwrap()
}

/// `meshes` under the paper's rig at its resolution (0.165 mm per camera px, ~1.2 projector px)
/// on a crop of `size` camera px with `ss`² samples, noise-free, projector blur 0.5 px: rendered
/// on the GPU when there is one, and decoded there too.
fn paper_crop_decoded(
    meshes: &str,
    size: (u32, u32),
    ss: u32,
) -> (Rendered, gcls::decode::DecodeOutput) {
    let s = scene(&format!(
        "[light]\nprojector_blur_px = 0.5\n[sensor]\nnoise = false\n{meshes}"
    ));
    let mut file = s.file.clone();
    (file.rig.camera.width, file.rig.camera.height) = size;
    file.rig.camera.focal_px = [2970.85, 2970.85];
    file.rig.camera.principal_px = None;
    file.supersampling = ss;
    let s = Scene::from_file(file, Path::new(".")).unwrap();
    let out = match common::gpu() {
        Some(g) => render(&s, Some(g), &mut |_, _| {}).unwrap(),
        None => render_cpu(&s),
    };
    let dec = gcls::decode::decode(
        &out.stack,
        &gcls::decode::DecodeConfig::default(),
        common::gpu(),
        &mut gcls::decode::Timings::default(),
    )
    .unwrap();
    (out, dec)
}

fn dv(v: glam::Vec3) -> DVec3 {
    v.as_dvec3()
}

/// Ray of camera pixel centre (x, y) of the undistorted rig, in f64.
fn camera_ray(s: &Scene, x: u32, y: u32) -> (DVec3, DVec3) {
    let c = &s.rig.camera;
    let n = (Vec2::new(x as f32 + 0.5, y as f32 + 0.5) - c.principal_px) / c.focal_px;
    let n = c.distortion.remove(n).as_dvec2();
    let f = c.frame;
    let d = (dv(f.x) * n.x + dv(f.y) * n.y + dv(f.z)).normalize();
    (dv(f.origin), d)
}

/// f64 projection through the projector (distortion included).
fn project_projector(s: &Scene, p: DVec3) -> (f64, f64) {
    let pr = &s.rig.projector;
    let f = pr.frame;
    let d = p - dv(f.origin);
    let l = DVec3::new(d.dot(dv(f.x)), d.dot(dv(f.y)), d.dot(dv(f.z)));
    let (x, y) = (l.x / l.z, l.y / l.z);
    let k = pr.distortion;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (k.k1 as f64 + r2 * (k.k2 as f64 + r2 * k.k3 as f64));
    let xd = x * radial + 2.0 * k.p1 as f64 * x * y + k.p2 as f64 * (r2 + 2.0 * x * x);
    let yd = y * radial + k.p1 as f64 * (r2 + 2.0 * y * y) + 2.0 * k.p2 as f64 * x * y;
    (
        xd * pr.focal_px.x as f64 + pr.principal_px.x as f64,
        yd * pr.focal_px.y as f64 + pr.principal_px.y as f64,
    )
}

const PLANE_AT_30: &str = r#"
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
translate_mm = [0.0, 0.0, 30.0]
"#;

#[test]
fn plane_truth_matches_the_analytic_projection() {
    let s = scene(&format!("[sensor]\nnoise = false\n{PLANE_AT_30}"));
    let out = render_cpu(&s);
    let t = &out.truth;
    let mut worst = 0.0f64;
    let mut lit = 0;
    for y in 0..t.height {
        for x in 0..t.width {
            let i = (y * t.width + x) as usize;
            let (o, d) = camera_ray(&s, x, y);
            let hit = o + d * ((30.0 - o.z) / d.z);
            let (u, v) = project_projector(&s, hit);
            assert!((t.xyz[i][2] - 30.0).abs() < XYZ_TOLERANCE_MM);
            assert!((dv(t.xyz[i].into()) - hit).length() < 0.01, "pixel {x},{y}");
            if t.lit(i) {
                lit += 1;
                worst = worst
                    .max((t.projector_uv[i][0] as f64 - u).abs())
                    .max((t.projector_uv[i][1] as f64 - v).abs());
            }
        }
    }
    assert!(
        lit > t.mask.len() * 9 / 10,
        "most of the plane is lit: {lit}"
    );
    assert!(worst < 1e-2, "worst projector coordinate error {worst} px");
}

#[test]
fn a_box_casts_its_shadow_where_geometry_says() {
    // A 40 × 40 × 60 mm block on the floor; the projector sits at +X, so the shadow falls to −X.
    let s = scene(
        r#"
[sensor]
noise = false
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
[[mesh]]
part = "gauge"
gauge = { size_mm = [40.0, 40.0, 60.0], slot_centres_mm = [], slot_widths_mm = [], slot_depths_mm = [] }
"#,
    );
    let out = render_cpu(&s);
    let t = &out.truth;
    let proj = dv(s.rig.projector.frame.origin);
    let (lo, hi) = (DVec3::new(-20.0, -20.0, 0.0), DVec3::new(20.0, 20.0, 60.0));
    let mut shadowed = 0;
    let mut disagree = 0;
    for y in 0..t.height {
        for x in 0..t.width {
            let i = (y * t.width + x) as usize;
            if t.xyz[i][2].abs() > 1e-3 {
                continue; // not on the floor
            }
            let p = dv(t.xyz[i].into());
            // Segment p → projector against the box (slab test in f64).
            let d = proj - p;
            let (mut t0, mut t1) = (0.0f64, 1.0f64);
            for a in 0..3 {
                let (ta, tb) = ((lo[a] - p[a]) / d[a], (hi[a] - p[a]) / d[a]);
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
            let expect_shadow = t0 <= t1;
            let got_shadow = t.mask[i] & 2 == 0;
            if expect_shadow {
                shadowed += 1;
            }
            if expect_shadow != got_shadow {
                disagree += 1;
            }
        }
    }
    assert!(shadowed > 100, "the shadow is visible: {shadowed} px");
    assert_eq!(disagree, 0, "shadow pixels that disagree with geometry");
}

#[test]
fn distortion_moves_pixels_as_the_model_says() {
    let plain = scene(&format!("[sensor]\nnoise = false\n{PLANE_AT_30}"));
    let bent = scene(&format!(
        "[rig.camera.distortion]\nk1 = -0.2\nk2 = 0.05\np1 = 0.001\np2 = -0.002\n[sensor]\nnoise = false\n{PLANE_AT_30}"
    ));
    let a = render_cpu(&plain);
    let b = render_cpu(&bent);
    let cam = &bent.rig.camera;
    let (w, h) = (a.truth.width, a.truth.height);
    let mut moved = 0.0f32;
    for y in (0..h).step_by(7) {
        for x in (0..w).step_by(7) {
            let i = (y * w + x) as usize;
            // The point seen by the distorted camera projects back to this pixel's centre.
            let px = cam.project(b.truth.xyz[i].into()).unwrap();
            let centre = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
            assert!((px - centre).length() < 1e-3, "pixel {x},{y}: {px}");
            // And it lands where the Brown–Conrady formula moves the undistorted image point.
            let undistorted = plain.rig.camera.project(b.truth.xyz[i].into()).unwrap();
            let n = (undistorted - cam.principal_px) / cam.focal_px;
            let (nx, ny) = (n.x, n.y);
            let r2 = nx * nx + ny * ny;
            let radial = 1.0 - 0.2 * r2 + 0.05 * r2 * r2;
            let xd = nx * radial + 2.0 * 0.001 * nx * ny - 0.002 * (r2 + 2.0 * nx * nx);
            let yd = ny * radial + 0.001 * (r2 + 2.0 * ny * ny) + 2.0 * -0.002 * nx * ny;
            let expected = Vec2::new(xd, yd) * cam.focal_px + cam.principal_px;
            assert!((expected - centre).length() < 2e-3, "pixel {x},{y}");
            moved = moved.max((undistorted - centre).length());
        }
    }
    assert!(
        moved > 1.0,
        "k1 = -0.2 moves the corners by pixels, got {moved}"
    );
}

fn frame_values(s: &Samples) -> Vec<u16> {
    match s {
        Samples::U8(v) => v.iter().map(|&x| x as u16).collect(),
        Samples::U16(v) => v.clone(),
    }
}

/// The samples of the rendered stack's white frame.
fn white_frame(r: &Rendered) -> Vec<u16> {
    let white = r
        .stack
        .manifest
        .frames
        .iter()
        .position(|f| f.role == gcls::pattern::FrameRole::White)
        .expect("a white frame");
    frame_values(&r.stack.frames[white])
}

/// Counts pixels whose truth maps differ beyond tolerance, and frame samples that differ.
fn compare(a: &Rendered, b: &Rendered, what: &str) {
    let (ta, tb): (&Truth, &Truth) = (&a.truth, &b.truth);
    let n = ta.mask.len();
    let mut mask_diff = 0;
    for i in 0..n {
        if ta.mask[i] != tb.mask[i] {
            mask_diff += 1;
            continue;
        }
        if ta.mask[i] & 1 == 1 {
            for k in 0..3 {
                assert!(
                    (ta.xyz[i][k] - tb.xyz[i][k]).abs() < XYZ_TOLERANCE_MM,
                    "{what}: xyz of pixel {i}"
                );
            }
        }
        if ta.mask[i] & 8 == 8 {
            for k in 0..2 {
                assert!(
                    (ta.projector_uv[i][k] - tb.projector_uv[i][k]).abs() < UV_TOLERANCE_PX,
                    "{what}: uv of pixel {i}: {:?} vs {:?}",
                    ta.projector_uv[i],
                    tb.projector_uv[i]
                );
            }
        }
    }
    assert!(
        mask_diff * 1000 <= n,
        "{what}: {mask_diff} truth masks differ"
    );
    let mut differ = 0usize;
    let mut total = 0usize;
    for (fa, fb) in a.stack.frames.iter().zip(&b.stack.frames) {
        for (x, y) in frame_values(fa).iter().zip(frame_values(fb)) {
            let d = (*x as i32 - y as i32).abs();
            assert!(d <= 1, "{what}: a sample differs by {d} LSB");
            differ += (d > 0) as usize;
            total += 1;
        }
    }
    // RGB frames: every channel sample (the stack holds their luma).
    assert_eq!(
        a.color_frames.is_some(),
        b.color_frames.is_some(),
        "{what}: colour"
    );
    for (fa, fb) in a
        .color_frames
        .iter()
        .flatten()
        .zip(b.color_frames.iter().flatten())
    {
        for (x, y) in frame_values(fa).iter().zip(frame_values(fb)) {
            let d = (*x as i32 - y as i32).abs();
            assert!(d <= 1, "{what}: an RGB sample differs by {d} LSB");
            differ += (d > 0) as usize;
            total += 1;
        }
    }
    eprintln!("{what}: {differ} of {total} samples differ by 1 LSB");
    assert!(
        differ * 200 <= total,
        "{what}: {differ} of {total} samples differ by 1 LSB"
    );
}

const PARTS: &str = r#"
[sensor]
blur_px = 0.8
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
albedo = 0.4
[[mesh]]
part = "sphere"
radius_mm = 30.0
subdivisions = 3
translate_mm = [-40.0, 10.0, 0.0]
[[mesh]]
part = "gauge"
translate_mm = [30.0, -20.0, 0.0]
rotate_deg = [0.0, 0.0, 20.0]
"#;

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_in_bands_and_with_noise() {
    let Some(gpu) = common::gpu() else { return };
    let mut s = scene(PARTS);
    s.file.supersampling = 2;
    let cpu = render_cpu(&s);
    let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
    compare(&cpu, &g, "gpu vs cpu");
    // Many bands with a blur halo must give the same bytes as one band.
    let mut small = gcls::gpu::GpuContext::open_required().unwrap();
    small.cap_binding_bytes(64 * 1024);
    let banded = render(&s, Some(&small), &mut |_, _| {}).unwrap();
    assert_eq!(banded.truth.mask, g.truth.mask);
    for (a, b) in banded.stack.frames.iter().zip(&g.stack.frames) {
        assert_eq!(frame_values(a), frame_values(b), "banded frames differ");
    }
    // 16-bit, odd supersampling.
    s.file.sensor.bit_depth = 12;
    s.file.supersampling = 3;
    let s = Scene::from_file(s.file.clone(), Path::new(".")).unwrap();
    let cpu = render_cpu(&s);
    let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
    compare(&cpu, &g, "12-bit, 3x3 samples");
    // No camera blur: the sensor pass shades its own pixels (SHADE_IN), 8 and 12 bits.
    for bits in [8, 12] {
        let mut file = s.file.clone();
        file.sensor.blur_px = 0.0;
        file.sensor.bit_depth = bits;
        file.supersampling = 2;
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(&cpu, &g, &format!("no camera blur, {bits} bits"));
        let banded = render(&s, Some(&small), &mut |_, _| {}).unwrap();
        for (a, b) in banded.stack.frames.iter().zip(&g.stack.frames) {
            assert_eq!(frame_values(a), frame_values(b), "banded frames differ");
        }
    }
}

/// Mean and variance of `values`.
fn moments(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut n, mut sum, mut sum2) = (0.0, 0.0, 0.0);
    for v in values {
        n += 1.0;
        sum += v;
        sum2 += v * v;
    }
    let mean = sum / n;
    (mean, sum2 / n - mean * mean)
}

#[test]
fn the_noise_generator_is_standard_normal() {
    use gcls::synth::cpu::sensor::{
        cos_sin_quadrant, frame_key, gaussian, gaussian_pair, ln_unit, noise_pair,
    };
    // The polynomial ln, cos and sin the shader shares with the twin, against libm.
    for k in 0..(1u32 << 16) {
        let x = ((k << 8) as f32 + 0.5) / 16777216.0;
        assert!(
            (ln_unit(x) - x.ln()).abs() <= 2e-6,
            "ln {x}: {} vs {}",
            ln_unit(x),
            x.ln()
        );
        let h = k.wrapping_mul(2654435761);
        let (c, s) = cos_sin_quadrant(h);
        let theta = (h >> 30) as f32 * std::f32::consts::FRAC_PI_2
            + ((((h >> 8) & 0x3f_ffff) as f32 + 0.5) / 4194304.0 - 0.5)
                * std::f32::consts::FRAC_PI_2;
        assert!((c - theta.cos()).abs() < 1e-6 && (s - theta.sin()).abs() < 1e-6);
    }
    // Moments of the pixels' values over 2²⁰ pixels: mean 0, variance 1, kurtosis 3 and the
    // tail (standard errors ~1e-3, ~1.4e-3, ~5e-3 and ~5e-5), and no correlation between
    // the two pixels of a Box–Muller pair (j and j + 8 of 16), between neighbours, or
    // between frames (~1.4e-3, ~1e-3, ~1e-3).
    let key = frame_key(7, 3);
    let n = 1u32 << 20;
    let g: Vec<f64> = (0..n).map(|i| gaussian(i, key) as f64).collect();
    // The pixels take their pairs' values: 16 pixels from a multiple of 16 hold 8 pairs, the
    // first values in the first 8 pixels.
    for i in [0u32, 1, 7, 8, 9, 15, 16, 999, 1000, n - 1] {
        let (pair, second) = noise_pair(i);
        assert_eq!(pair, (i / 16) * 8 + i % 8, "pixel {i}");
        assert_eq!(second, i % 16 >= 8, "pixel {i}");
        let (a, b) = gaussian_pair(pair, key);
        assert_eq!(
            g[i as usize] as f32,
            if second { b } else { a },
            "pixel {i}"
        );
    }
    let (mean, var) = moments(g.iter().copied());
    let kurtosis = g.iter().map(|x| x.powi(4)).sum::<f64>() / g.len() as f64 / (var * var);
    assert!(mean.abs() < 5e-3, "mean {mean}");
    assert!((var - 1.0).abs() < 7e-3, "variance {var}");
    assert!((kurtosis - 3.0).abs() < 0.03, "kurtosis {kurtosis}");
    let tail = g.iter().filter(|x| x.abs() > 3.0).count() as f64 / g.len() as f64;
    assert!((tail - 2.7e-3).abs() < 2.5e-4, "P(|g| > 3) {tail}");
    let corr = |pairs: &mut dyn Iterator<Item = (usize, usize)>| {
        let (mut sum, mut count) = (0.0, 0.0);
        for (i, j) in pairs {
            sum += g[i] * g[j];
            count += 1.0;
        }
        sum / count
    };
    let within = corr(&mut (0..g.len()).filter(|i| i % 16 < 8).map(|i| (i, i + 8)));
    assert!(within.abs() < 7e-3, "correlation within a pair {within}");
    let next = corr(&mut (0..g.len() - 1).map(|i| (i, i + 1)));
    assert!(next.abs() < 5e-3, "correlation of neighbours {next}");
    // Another frame's key gives other values.
    let other = frame_key(7, 4);
    let corr = (0..n as usize)
        .map(|i| g[i] * gaussian(i as u32, other) as f64)
        .sum::<f64>()
        / n as f64;
    assert!(corr.abs() < 5e-3, "correlation across frames {corr}");
}

#[test]
fn shot_and_read_noise_have_the_sensor_statistics() {
    // A flat 1000 e⁻ field on a 16-bit sensor with one digital number per electron: the
    // samples have mean 1000 and variance 1000 (shot) + σ_read² + 1/12 (quantization).
    use gcls::synth::gpu::sensor::SensorParams;
    let (w, h) = (1024u32, 1024u32);
    let irr = vec![1000.0f32; (w * h) as usize];
    let params = |read_noise_e: f32, frame: u32| SensorParams {
        width: w,
        height: h,
        row0: 0,
        rows: h,
        irr_row0: 0,
        irr_rows: h,
        radius: 0,
        bits: 16,
        key: gcls::synth::cpu::sensor::frame_key(11, frame),
        noise: 1,
        out_offset: 0,
        words: w * h / 2,
        grid_width: 0,
        full_dn: 65535.0,
        dn_per_e: 1.0,
        read_noise_e,
        vignetting: [0.0; 4],
        vignetting_centre_px: [0.0; 4],
        gains: [0.0; 4],
        weights: [[1.0, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4], [0.0; 4]],
    };
    let mut out = vec![0u16; (w * h) as usize];
    for (read, frame) in [(0.0f32, 0), (30.0, 1), (8.0, 2)] {
        gcls::synth::cpu::sensor::sensor(&params(read, frame), &irr, &mut out);
        let (mean, var) = moments(out.iter().map(|&v| v as f64));
        let expect = 1000.0 + (read as f64).powi(2) + 1.0 / 12.0;
        // Standard errors: mean ~0.04, variance ~0.14 %.
        assert!((mean - 1000.0).abs() < 0.2, "read {read}: mean {mean}");
        assert!(
            (var / expect - 1.0).abs() < 0.01,
            "read {read}: variance {var}, expected {expect}"
        );
    }
}

#[test]
fn camera_blur_is_the_direct_2d_gaussian() {
    // The sensor pass blurs separably (rows, then columns); its result must be the direct
    // 2-D sum of the normalised Gaussian taps over the irradiance, clamped at the image
    // border, in a band whose irradiance carries halo rows. 16 bits, 1 DN per electron and
    // no noise: the only difference is the final rounding to an integer (≤ 0.5 DN) and f32
    // summation (≪ 0.01 DN here).
    use gcls::synth::gpu::sensor::{blur_taps, SensorParams};
    let (w, h) = (97u32, 61u32);
    let mut rng = common::Lcg(5);
    let irr: Vec<f32> = (0..w * h)
        .map(|_| (100.0 + 900.0 * rng.next()) as f32)
        .collect();
    let (radius, weights) = blur_taps(1.3);
    assert_eq!(radius, 4);
    let tap = |k: i32| weights[k.unsigned_abs() as usize / 4][k.unsigned_abs() as usize % 4] as f64;
    let (row0, rows) = (20u32, 17u32);
    let irr_row0 = row0 - radius;
    let irr_rows = rows + 2 * radius;
    let band = &irr[(irr_row0 * w) as usize..((irr_row0 + irr_rows) * w) as usize];
    let params = SensorParams {
        width: w,
        height: h,
        row0,
        rows,
        irr_row0,
        irr_rows,
        radius,
        bits: 16,
        key: 0,
        noise: 0,
        out_offset: 0,
        words: (w * rows).div_ceil(2),
        grid_width: 0,
        full_dn: 65535.0,
        dn_per_e: 1.0,
        read_noise_e: 0.0,
        vignetting: [0.0; 4],
        vignetting_centre_px: [0.0; 4],
        gains: [0.0; 4],
        weights,
    };
    let mut out = vec![0u16; (w * rows) as usize];
    gcls::synth::cpu::sensor::sensor(&params, band, &mut out);
    let r = radius as i32;
    for y in row0..row0 + rows {
        for x in 0..w {
            let mut direct = 0.0f64;
            for dy in -r..=r {
                for dx in -r..=r {
                    let xx = (x as i32 + dx).clamp(0, w as i32 - 1) as u32;
                    let yy = (y as i32 + dy).clamp(0, h as i32 - 1) as u32;
                    direct += tap(dx) * tap(dy) * irr[(yy * w + xx) as usize] as f64;
                }
            }
            let got = out[((y - row0) * w + x) as usize] as f64;
            assert!(
                (got - direct).abs() <= 0.51,
                "pixel ({x}, {y}): {got} DN, direct 2-D blur {direct:.3}"
            );
        }
    }
}

#[test]
fn the_same_seed_gives_the_same_bytes() {
    let s = scene(PARTS);
    let a = render_cpu(&s);
    let b = render_cpu(&s);
    for (x, y) in a.stack.frames.iter().zip(&b.stack.frames) {
        assert_eq!(frame_values(x), frame_values(y));
    }
    let mut file = s.file.clone();
    file.seed = 4;
    let c = render_cpu(&Scene::from_file(file, Path::new(".")).unwrap());
    assert_ne!(
        frame_values(&a.stack.frames[0]),
        frame_values(&c.stack.frames[0])
    );
}

#[test]
fn decode_of_synth_recovers_the_truth() {
    // Noise-free: a sphere and a tilted plate over the floor, seen at the paper's resolution
    // (0.165 mm per camera px, ~1.2 projector px), on a 320×240 crop of its field.
    let (out, dec) = paper_crop_decoded(
        r#"
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
[[mesh]]
part = "sphere"
radius_mm = 12.0
subdivisions = 5
translate_mm = [-10.0, 0.0, 0.0]
[[mesh]]
part = "plane"
size_mm = [15.0, 30.0]
rotate_deg = [0.0, 15.0, 0.0]
translate_mm = [15.0, 0.0, 10.0]
"#,
        (320, 240),
        3,
    );
    let coord = &dec.axis(gcls::pattern::Axis::Columns).unwrap().coord_px;
    let tr = &out.truth;
    let (w, h) = (tr.width as i64, tr.height as i64);
    let (mut sum2, mut n, mut gray_errors) = (0.0f64, 0usize, 0usize);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            // Skip pixels next to a depth or shadow edge: their samples mix two surfaces.
            let edge = (-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w || yy >= h {
                        return true;
                    }
                    let j = (yy * w + xx) as usize;
                    !tr.lit(j) || (tr.xyz[j][2] - tr.xyz[i][2]).abs() > 0.5
                })
            });
            if edge || dec.mask[i] != 0 {
                continue;
            }
            let e = (coord[i] - tr.projector_uv[i][0]) as f64;
            gray_errors += (e.abs() > 4.0) as usize;
            sum2 += e * e;
            n += 1;
        }
    }
    let rms = (sum2 / n as f64).sqrt();
    assert!(n as i64 > w * h / 2, "most pixels compared: {n}");
    assert_eq!(gray_errors, 0, "Gray-code errors on valid interior pixels");
    assert!(rms <= 0.05, "decode(synth) RMS {rms} px over {n} px");
}

#[test]
fn scene_errors_name_the_field_or_file() {
    let bad = |extra: &str| {
        let text = format!("[rig]\npreset = \"paper\"\n{extra}");
        Scene::parse(&text, Path::new("bad.toml"), Path::new("."))
            .unwrap_err()
            .to_string()
    };
    assert!(bad("[[mesh]]\npart = \"plane\"\n[sensor]\nbit_depth = 9").contains("sensor.bit_depth"));
    assert!(bad("[[mesh]]\npart = \"plane\"\nalbedo = 2.0").contains("mesh[0].albedo"));
    assert!(bad("[[mesh]]\npart = \"plane\"\nbogus = 1").contains("bad.toml"));
    assert!(bad("").contains("no [[mesh]]"));
    let e = bad("[[mesh]]\npart = \"obj\"\npath = \"missing.obj\"");
    assert!(e.contains("missing.obj"), "{e}");
    assert!(
        bad("[rig.camera]\nfocal_px = [0.0, 1.0]\n[[mesh]]\npart = \"plane\"").contains("focal_px")
    );
    let e = Scene::parse(
        "[rig]\npreset = \"nope\"",
        Path::new("bad.toml"),
        Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("rig.preset"), "{e}");
}

#[test]
fn cli_synth_writes_a_stack_that_decodes() {
    let dir = common::tempdir();
    let scene_path = dir.path().join("scene.toml");
    std::fs::write(
        &scene_path,
        format!(
            "seed = 1\nsupersampling = 1\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = 96\nheight = 64\nfocal_px = [222.8, 222.8]\n{PLANE_AT_30}"
        ),
    )
    .unwrap();
    let out = dir.path().join("stack");
    // `gcls --device cpu COMMAND INPUT -o OUTPUT`.
    let gcls = |command: &str, input: &Path, output: &Path| {
        std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
            .args(["--device", "cpu", command])
            .arg(input)
            .arg("-o")
            .arg(output)
            .output()
            .unwrap()
    };
    let run = gcls("synth", &scene_path, &out);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for f in [
        "stack.json",
        "truth/xyz.npy",
        "truth/height.tiff",
        "truth/projector_u.npy",
        "truth/mask.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // The truth maps, written at the same time as the frames: XYZ is H×W×3, its Z the height
    // map, and the normals unit vectors where there is a hit.
    let npy = |name: &str| {
        let bytes = std::fs::read(out.join("truth").join(name)).unwrap();
        let file = npyz::NpyFile::new(&bytes[..]).unwrap();
        (file.shape().to_vec(), file.into_vec::<f32>().unwrap())
    };
    let (shape, xyz) = npy("xyz.npy");
    assert_eq!(shape, [64, 96, 3]);
    let (_, height) = npy("height.npy");
    let (nshape, normal) = npy("normal.npy");
    assert_eq!(nshape, [64, 96, 3]);
    let mut hits = 0;
    for i in 0..height.len() {
        assert_eq!(xyz[3 * i + 2].to_bits(), height[i].to_bits(), "pixel {i}");
        if !height[i].is_nan() {
            let n = &normal[3 * i..3 * i + 3];
            assert!(((n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) - 1.0).abs() < 1e-4);
            hits += 1;
        }
    }
    assert!(hits > 1000, "{hits} hits");
    let stack = gcls::stack::Stack::read(&out).unwrap();
    assert_eq!(stack.frames.len(), 26);
    let dec = dir.path().join("decoded");
    let run = gcls("decode", &out, &dec);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // A bad scene exits non-zero, names the file and leaves nothing behind.
    std::fs::write(
        &scene_path,
        "[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"cube\"\n",
    )
    .unwrap();
    let out2 = dir.path().join("stack2");
    let run = gcls("synth", &scene_path, &out2);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("scene.toml"));
    assert!(!out2.exists());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn albedo_textures_multiply_the_albedo() {
    // A 2×1 texture, dark (0.25) over u < 0.5 and white over u ≥ 0.5, on a plane whose u runs
    // along +X: the white frame is 4× darker left of X = 0 (direct and ambient alike).
    let dir = common::tempdir();
    gcls::io::write_png_gray8(&dir.path().join("tex.png"), 2, 1, &[64, 255]).unwrap();
    let text = scene_text(
        r#"[sensor]
noise = false
bit_depth = 12
[[mesh]]
part = "plane"
size_mm = [600.0, 500.0]
texture = "tex.png""#,
    );
    let s = Scene::parse(&text, &dir.path().join("scene.toml"), dir.path()).unwrap();
    let out = render_cpu(&s);
    let plain = Scene::parse(
        &text.replace("texture = \"tex.png\"", ""),
        Path::new("p.toml"),
        dir.path(),
    )
    .unwrap();
    let plain = render_cpu(&plain);
    let (white, reference) = (
        frame_values(&out.stack.frames[0]),
        frame_values(&plain.stack.frames[0]),
    );
    let t = &out.truth;
    let (mut left, mut right) = (0.0f64, 0.0f64);
    let mut n = 0;
    for i in 0..t.mask.len() {
        if t.lit(i) && t.xyz[i][0].abs() > 5.0 && reference[i] > 500 {
            let r = white[i] as f64 / reference[i] as f64;
            if t.xyz[i][0] < 0.0 {
                left = left.max((r - 64.0 / 255.0).abs());
            } else {
                right = right.max((r - 1.0).abs());
            }
            n += 1;
        }
    }
    assert!(n > 10_000, "{n} pixels compared");
    // Per pixel, textured / plain is the texel value, up to 12-bit rounding.
    assert!(
        left < 2e-3 && right < 1e-3,
        "texture ratio off by {left} (dark) / {right} (white)"
    );
    let e = Scene::parse(
        &text.replace("part = \"plane\"", "part = \"sphere\""),
        &dir.path().join("scene.toml"),
        dir.path(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("mesh[0].texture"), "{e}");
    if let Some(gpu) = common::gpu() {
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(&out, &g, "textured plane");
    }
}

#[test]
fn bands_fit_the_bindings_and_the_sample_textures() {
    // Lavapipe (128 MiB bindings) and a large GPU (4 GiB bindings), both with 8192-texel
    // textures: every band's samples, padded to whole rows of the samples texture, fit one
    // binding and one texture, for 1–3 samples per pixel axis and with a camera blur halo.
    use gcls::synth::gpu::raycast::TEX_WIDTH;
    use gcls::synth::{band_budget_bytes, plan_bands};
    for max_binding in [128u64 << 20, 4 << 30] {
        let budget = band_budget_bytes(max_binding, 8192);
        for ss in 1..=3u32 {
            for radius in [0u32, 6] {
                let bands = plan_bands(4096, 3000, ss, 30, 8, radius, budget);
                assert_eq!(bands.iter().map(|b| b.rows).sum::<u32>(), 3000);
                for b in &bands {
                    let samples = b.cast_rows as u64 * 4096 * (ss * ss) as u64;
                    let rows = samples.div_ceil(TEX_WIDTH as u64);
                    assert!(rows <= 8192, "ss {ss}: {rows} texture rows");
                    assert!(
                        rows * TEX_WIDTH as u64 * 16 <= max_binding,
                        "ss {ss}: binding"
                    );
                    assert!(
                        b.cast_rows as u64 * 4096 * 48 <= max_binding,
                        "truth binding"
                    );
                }
            }
        }
    }
}

#[test]
fn pattern_profiles_follow_the_blurred_projector_pixels() {
    // The shading pass's pattern (profiles tabulated at 8 points per projector pixel,
    // interpolated linearly) against the exact irradiance of box pixels through a Gaussian
    // blur: Σ_c lit(c)·(Φ((c + 1 − u)/σ) − Φ((c − u)/σ)). Linear interpolation between samples
    // h = 1/8 px apart errs by at most h²/8·max|A''|; an edge gives |A''| ≤ e^(−1/2)/(σ²√(2π)),
    // 0.97 per px² for σ = 0.5 px: 1.9e-3 (2.0e-3 is seen), so the tolerance is 2.5e-3 (σ = 1:
    // 0.24 per px², 4.7e-4, tolerance 1e-3). One sample per pixel, as before, erred by up to
    // about 0.1.
    use gcls::pattern::{FrameRole, PatternSet};
    use gcls::synth::gpu::shade::ShadeParams;
    use gcls::synthetic::normal_cdf;
    let s = scene("[[mesh]]\npart = \"plane\"");
    let set: &PatternSet = &s.patterns;
    let (w, h) = (set.projector.width, set.projector.height);
    let p = ShadeParams {
        width: 1,
        rows: 1,
        samples: 1,
        grid_width: 1,
        proj_width: w,
        proj_height: h,
        white_e: 1.0,
        ambient_e: 0.0,
        black_level: 0.0,
        gamma: 1.0,
        _pad: [0; 2],
    };
    for (sigma, tol) in [(0.5f32, 2.5e-3f64), (1.0, 1e-3)] {
        for &role in set
            .frames()
            .iter()
            .filter(|r| matches!(r, FrameRole::Line { .. }))
        {
            let profiles = gcls::synth::pattern_profiles(set, role, sigma);
            let mut worst = 0.0f64;
            for i in 0..4000 {
                let u = 500.0 + i as f64 * 0.00731;
                let exact: f64 = (u as i64 - 6..=u as i64 + 6)
                    .filter(|&c| set.is_lit(role, c as u32, 0))
                    .map(|c| {
                        let c = c as f64;
                        normal_cdf((c + 1.0 - u) / sigma as f64)
                            - normal_cdf((c - u) / sigma as f64)
                    })
                    .sum();
                let got =
                    gcls::synth::cpu::shade::pattern_at(&p, &profiles, u as f32, 300.5) as f64;
                worst = worst.max((got - exact).abs());
            }
            assert!(
                worst <= tol,
                "{role:?}, σ {sigma}: max error {worst} > {tol}"
            );
        }
    }
}

#[test]
fn synthesized_line_positions_carry_no_projector_pixel_ripple() {
    // A noise-free plane at the paper's resolution (0.165 mm per camera px, ~1.2 projector px):
    // the decoded columns against the truth, in four bins of the truth's position within its
    // projector pixel. Profiles with one sample per projector pixel gave an error of ±0.015 px
    // alternating between the pixel's halves (RMS 0.018 px on the demo's gauge); the decoder's
    // own noise-free error is about 0.004 px RMS.
    let (out, dec) = paper_crop_decoded(
        "[[mesh]]\npart = \"plane\"\nsize_mm = [600.0, 500.0]\ntranslate_mm = [0.0, 0.0, 10.0]",
        (256, 64),
        1,
    );
    let coord = &dec.axis(gcls::pattern::Axis::Columns).unwrap().coord_px;
    let (mut bins, mut sum2, mut n) = ([(0.0f64, 0usize); 4], 0.0f64, 0usize);
    for (i, &c) in coord.iter().enumerate() {
        let u = out.truth.projector_uv[i][0];
        if dec.mask[i] != 0 || !u.is_finite() {
            continue;
        }
        let e = (c - u) as f64;
        let b = &mut bins[((u.fract() * 4.0) as usize).min(3)];
        b.0 += e;
        b.1 += 1;
        sum2 += e * e;
        n += 1;
    }
    let rms = (sum2 / n as f64).sqrt();
    assert!(n > 256 * 64 * 9 / 10, "valid pixels: {n}");
    assert!(rms <= 0.006, "noise-free RMS {rms} px");
    for (k, &(sum, count)) in bins.iter().enumerate() {
        let mean = sum / count as f64;
        assert!(
            mean.abs() <= 0.002,
            "bin {k} of the projector pixel: mean error {mean} px"
        );
    }
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn the_geometry_pass_of_an_empty_mesh_hits_nothing() {
    // An empty hierarchy (no nodes, empty albedo) uploads and casts on the GPU, and every ray
    // misses, as `Bvh::intersect` of it does on the CPU (tests/mesh_bvh.rs).
    let Some(ctx) = common::gpu() else {
        return;
    };
    let s = scene("[[mesh]]\npart = \"plane\"");
    let bvh = gcls::bvh::Bvh::build(&gcls::mesh::Mesh::default());
    let mesh = gcls::synth::gpu::raycast::GpuMesh::upload(ctx, &bvh, &[], None).unwrap();
    let (w, h) = (s.rig.camera.width, s.rig.camera.height);
    let params = gcls::synth::gpu::raycast::RaycastParams::new(&s.rig, 1, 0, h);
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let geo = gcls::synth::gpu::raycast::raycast_band(ctx, &mesh, params, &mut enc).unwrap();
    ctx.queue.submit([enc.finish()]);
    let mut masks = Vec::new();
    ctx.read_back_with(
        "empty mesh",
        &[(&geo.truth, geo.pixels * 48)],
        |_, bytes| {
            let truth: &[[f32; 4]] = bytemuck::cast_slice(bytes);
            masks.extend(truth.iter().step_by(3).map(|t| t[3].to_bits()));
        },
    )
    .unwrap();
    assert_eq!(masks.len(), (w * h) as usize);
    assert!(
        masks.iter().all(|&m| m == 0),
        "a pixel of an empty mesh has a hit"
    );
}

/// The CPU twin's geometry pass traces packets of eight samples; every sample and truth vector
/// must be the single-ray reference's (`shade_sample`, whose steps the shader follows), bit for
/// bit: odd and even supersampling, lens distortion on both devices, a textured part, a band
/// that does not start at row 0.
#[test]
fn packet_geometry_pass_equals_the_single_ray_samples() {
    use gcls::synth::cpu::raycast::{raycast_band_counted, shade_sample};
    use gcls::synth::params::RaycastParams;
    let dir = common::tempdir();
    gcls::io::write_png_gray8(&dir.path().join("tex.png"), 2, 1, &[64, 255]).unwrap();
    let extra = format!(
        "[rig.camera.distortion]\nk1 = -0.15\np2 = 0.002\n[rig.projector.distortion]\nk1 = 0.1\n\
         {PARTS}\n[[mesh]]\npart = \"plane\"\nsize_mm = [40.0, 30.0]\ntranslate_mm = [0.0, 60.0, 5.0]\n\
         texture = \"tex.png\""
    );
    let text = scene_text(&extra);
    let s = Scene::parse(&text, &dir.path().join("scene.toml"), dir.path()).unwrap();
    let bvh = gcls::bvh::Bvh::build(&s.mesh);
    let tex = s.textures.as_ref();
    assert!(tex.is_some(), "the scene has a textured part");
    for ss in [1u32, 2, 3] {
        let (row0, rows) = (7, 50);
        let cast = RaycastParams::new(&s.rig, ss, row0, rows);
        let (samples, truth, counts) = raycast_band_counted(&cast, &bvh, &s.albedo, tex);
        let ssu = ss as usize;
        let step = 1.0 / ss as f32;
        let (mut camera, mut shadow, mut lit) = (0u64, 0u64, 0usize);
        let width = cast.width as usize;
        for i in 0..width * rows as usize {
            let (x, y) = ((i % width) as f32, (row0 as usize + i / width) as f32);
            let mut centre = None;
            for j in 0..ssu {
                for k in 0..ssu {
                    let px = Vec2::new(x + (k as f32 + 0.5) * step, y + (j as f32 + 0.5) * step);
                    let r = shade_sample(&cast, &bvh, &s.albedo, tex, px);
                    camera += 1;
                    shadow += r.shadow_ray as u64;
                    lit += (r.direct > 0.0) as usize;
                    let want = [r.uv.x, r.uv.y, r.direct, r.ambient].map(f32::to_bits);
                    let got = samples[i * ssu * ssu + j * ssu + k]
                        .to_array()
                        .map(f32::to_bits);
                    assert_eq!(got, want, "ss {ss}, pixel {i}, sample {j},{k}");
                    if ssu % 2 == 1 && j * ssu + k == (ssu * ssu - 1) / 2 {
                        centre = Some(r);
                    }
                }
            }
            let r = centre.unwrap_or_else(|| {
                camera += 1;
                let r = shade_sample(&cast, &bvh, &s.albedo, tex, Vec2::new(x + 0.5, y + 0.5));
                shadow += r.shadow_ray as u64;
                r
            });
            let want = [
                r.position.extend(f32::from_bits(r.mask)),
                r.normal.extend(r.t),
                glam::Vec4::new(r.uv.x, r.uv.y, r.ambient, 0.0),
            ]
            .map(|v| v.to_array().map(f32::to_bits));
            let got = [0, 1, 2].map(|k| truth[3 * i + k].to_array().map(f32::to_bits));
            assert_eq!(got, want, "ss {ss}, truth of pixel {i}");
        }
        assert_eq!(
            (counts.camera, counts.shadow),
            (camera, shadow),
            "ss {ss}: ray counts"
        );
        assert!(lit > 1000, "ss {ss}: {lit} lit samples compared");
    }
}

/// GPU against the CPU twins with the projector's gamma (`[light] projector_gamma`): with
/// camera blur (the shade kernel's `GAMMA`) and without (the fused sensor kernel's), to the
/// tolerance of [`compare`] (within 1 LSB, equal on ≥ 99.5 % of samples: the drivers' `pow`
/// may differ from the CPU's `powf` in the last bits, as `log`, `sin` and `cos` of the noise).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_with_projector_gamma() {
    let Some(gpu) = common::gpu() else { return };
    for blur in [0.8, 0.0] {
        let mut file = scene(PARTS).file;
        file.light.projector_gamma = 2.2;
        file.sensor.blur_px = blur;
        file.supersampling = 2;
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(
            &cpu,
            &g,
            &format!("projector gamma 2.2, camera blur {blur} px"),
        );
    }
}

/// GPU against the CPU twins with camera vignetting (`[sensor] vignetting`), off-centre
/// principal point, with camera blur and without, 8 and 12 bits, to the tolerance of
/// [`compare`] (within 1 LSB, equal on ≥ 99.5 % of samples: a fused multiply-add in the
/// driver's `1 + s·(k1 + s·k2)` may round differently).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_with_vignetting() {
    let Some(gpu) = common::gpu() else { return };
    for (blur, bits) in [(0.8, 8), (0.0, 8), (0.0, 12)] {
        let mut file = scene(PARTS).file;
        file.sensor.vignetting = Some([-0.5, 0.15]);
        file.sensor.blur_px = blur;
        file.sensor.bit_depth = bits;
        file.rig.camera.principal_px = Some([70.0, 66.0]);
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(
            &cpu,
            &g,
            &format!("vignetting, camera blur {blur} px, {bits} bits"),
        );
    }
}

/// Noise-free frames of `file` on the CPU twin.
fn noise_free(mut file: gcls::scene::SceneFile) -> Rendered {
    file.sensor.noise = false;
    render_cpu(&Scene::from_file(file, Path::new(".")).unwrap())
}

/// `[sensor] vignetting` multiplies each pixel's irradiance by `1 + k1·r² + k2·r⁴` (r = 1 at
/// the image corner farthest from the principal point): noise-free, every sample is that
/// share of the one without vignetting, to the rounding of both (1 LSB); `[light]
/// projector_gamma` maps the blurred level P to P^γ: the white and black frames keep their
/// levels, pattern frames dim where P is partial (by more than 1 LSB somewhere), no sample
/// brightens beyond rounding. Stated
/// defaults (γ = 1, no vignetting) give the bytes of a scene without the keys.
#[test]
fn vignetting_and_projector_gamma_follow_their_models() {
    let base = scene(PARTS).file;
    let plain = noise_free(base.clone());
    let mut stated = Scene::parse(
        &scene_text(&format!("[light]\nprojector_gamma = 1.0\n{PARTS}")),
        Path::new("test.toml"),
        Path::new("."),
    )
    .unwrap()
    .file;
    assert_eq!(stated.light.projector_gamma, 1.0);
    assert_eq!(stated.sensor.vignetting, None);
    stated.sensor.noise = false;
    let again = noise_free(stated);
    for (a, b) in plain.stack.frames.iter().zip(&again.stack.frames) {
        assert_eq!(frame_values(a), frame_values(b), "stated defaults");
    }

    let (k1, k2) = (-0.4f64, 0.1f64);
    let mut file = base.clone();
    file.sensor.vignetting = Some([k1 as f32, k2 as f32]);
    let vig = noise_free(file);
    let (w, h) = (plain.truth.width as usize, plain.truth.height as usize);
    // The preset's principal point: the image centre.
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    let r2max = cx * cx + cy * cy;
    let mut checked = 0usize;
    for (a, b) in plain.stack.frames.iter().zip(&vig.stack.frames) {
        for (i, (&x, &y)) in frame_values(a).iter().zip(&frame_values(b)).enumerate() {
            let (dx, dy) = ((i % w) as f64 + 0.5 - cx, (i / w) as f64 + 0.5 - cy);
            let s = (dx * dx + dy * dy) / r2max;
            let v = 1.0 + k1 * s + k2 * s * s;
            // Both are rounded: x = e ± ½, y = V·e ± ½, so |y − V·x| ≤ (1 + V)/2 ≤ 1.
            assert!(
                (y as f64 - v * x as f64).abs() <= 1.0,
                "pixel {i}: {y} vs {v} × {x}"
            );
            checked += (x > 50 && (y as f64) <= 0.8 * x as f64) as usize;
        }
    }
    assert!(
        checked > 0,
        "vignetting dimmed no bright sample to 80 % or less"
    );

    let mut file = base;
    file.light.projector_gamma = 2.2;
    let (s_width, s_height) = (file.rig.projector.width, file.rig.projector.height);
    let gamma = noise_free(file);
    let mut dimmed = 0usize;
    for (k, (role, (a, b))) in plain
        .stack
        .manifest
        .frames
        .iter()
        .zip(plain.stack.frames.iter().zip(&gamma.stack.frames))
        .enumerate()
    {
        let (a, b) = (frame_values(a), frame_values(b));
        // P ≤ 1 gives P^γ ≤ P; the f32 interpolation of a flat profile may give P = 1 ± 1 ulp,
        // which moves a sample within ~1e-4 LSB of a rounding edge by one. White and black are
        // flat (P = 1 or 0) but near the blurred border of the projector frame (40 projector
        // px: this camera's pixel spans ~9, and its blur of 0.8 px reaches 3σ = 2.4 px).
        let flat = matches!(
            role.role,
            gcls::pattern::FrameRole::White | gcls::pattern::FrameRole::Black
        );
        let (pw, ph) = (s_width as f32, s_height as f32);
        let mut moved = 0usize;
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!(*y <= x + 1, "frame {k}: gamma 2.2 brightens {x} to {y}");
            let [u, v] = plain.truth.projector_uv[i];
            let inside = u > 40.0 && v > 40.0 && u < pw - 40.0 && v < ph - 40.0;
            if flat && inside {
                assert!(
                    x.abs_diff(*y) <= 1,
                    "frame {k}: white or black moves {x} to {y} at pixel {i}, projector ({u}, {v})"
                );
                moved += (x != y) as usize;
            } else if !flat {
                dimmed += (y + 1 < *x) as usize;
            }
        }
        assert!(
            moved * 1000 <= a.len(),
            "frame {k}: {moved} white or black samples move"
        );
    }
    assert!(dimmed > 0, "gamma changed no sample");
}

#[test]
fn effect_scene_values_are_checked() {
    let bad = |extra: &str| {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{extra}");
        Scene::parse(&text, Path::new("bad.toml"), Path::new("."))
            .unwrap_err()
            .to_string()
    };
    for g in ["0.0", "-1.0", "5.0", "nan", "inf"] {
        let e = bad(&format!("[light]\nprojector_gamma = {g}"));
        assert!(e.contains("light.projector_gamma"), "{g}: {e}");
    }
    // V(1) = 0, V(1) > 1, a minimum at or below 0 inside (1 − 4s + 4s² = (1 − 2s)²), NaN.
    for k in [
        "[-1.0, 0.0]",
        "[0.2, 0.0]",
        "[-4.0, 4.0]",
        "[nan, 0.0]",
        "[-0.2, inf]",
    ] {
        let e = bad(&format!("[sensor]\nvignetting = {k}"));
        assert!(e.contains("sensor.vignetting"), "{k}: {e}");
    }
    for ok in [
        "[light]\nprojector_gamma = 2.2",
        "[light]\nprojector_gamma = 0.5",
        "[sensor]\nvignetting = [-0.3, 0.0]",
        "[sensor]\nvignetting = [-0.9, 0.3]",
    ] {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{ok}");
        Scene::parse(&text, Path::new("ok.toml"), Path::new("."))
            .unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

/// GPU against the CPU twins with colour frames (`[sensor] color`): RGB (three channels, each
/// with its own noise) and Bayer mosaics, with camera blur and without, 8 and 12 bits, to the
/// tolerance of [`compare`] (within 1 LSB, equal on ≥ 99.5 % of samples, RGB channel samples
/// included).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_with_rgb_and_bayer_frames() {
    let Some(gpu) = common::gpu() else { return };
    for (color, blur, bits) in [
        ("rgb", 0.8, 8),
        ("rgb", 0.0, 12),
        ("bayer_rggb", 0.0, 8),
        ("bayer_gbrg", 0.8, 12),
    ] {
        let mut file = scene(PARTS).file;
        file.sensor.color = color.to_string();
        file.sensor.blur_px = blur;
        file.sensor.bit_depth = bits;
        file.sensor.vignetting = Some([-0.3, 0.0]);
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(
            &cpu,
            &g,
            &format!("color {color}, camera blur {blur} px, {bits} bits"),
        );
    }
}

/// `[sensor] color`: noise-free, an RGB frame's channel c is `gain_c` times the gray sample
/// and a Bayer mosaic's pixel the gain of its filter colour times it, to the rounding of
/// both (1 LSB); the stack of an RGB render holds the luma of its RGB frames. With noise the
/// three channels of an RGB frame have their own noise (equal gains give different
/// samples). A stated `color = "gray"` gives the bytes of a scene without the key.
#[test]
fn rgb_and_bayer_frames_follow_their_model() {
    let base = scene(PARTS).file;
    let plain = noise_free(base.clone());
    let mut stated = Scene::parse(
        &scene_text(&format!("{PARTS}\n[sensor]\ncolor = \"gray\"")),
        Path::new("test.toml"),
        Path::new("."),
    );
    if stated.is_err() {
        // PARTS has a [sensor] table already: state the key in it.
        stated = Scene::parse(
            &scene_text(&PARTS.replace("[sensor]\n", "[sensor]\ncolor = \"gray\"\n")),
            Path::new("test.toml"),
            Path::new("."),
        );
    }
    let stated = stated.unwrap().file;
    assert_eq!(stated.sensor.color, "gray");
    let again = noise_free(stated);
    assert!(again.color_frames.is_none());
    for (a, b) in plain.stack.frames.iter().zip(&again.stack.frames) {
        assert_eq!(frame_values(a), frame_values(b), "stated gray");
    }
    let gains = [0.6f64, 1.0, 0.45];
    let w = plain.truth.width as usize;

    let mut file = base.clone();
    file.sensor.color = "rgb".into();
    let rgb = noise_free(file);
    let color = rgb.color_frames.as_ref().expect("RGB frames");
    assert_eq!(color.len(), plain.stack.frames.len());
    let mut dimmed = 0usize;
    for ((a, c), l) in plain.stack.frames.iter().zip(color).zip(&rgb.stack.frames) {
        let (a, c) = (frame_values(a), frame_values(c));
        assert_eq!(c.len(), 3 * a.len());
        for (i, &x) in a.iter().enumerate() {
            for (ch, g) in gains.iter().enumerate() {
                let y = c[3 * i + ch] as f64;
                assert!(
                    (y - g * x as f64).abs() <= 1.0,
                    "pixel {i} channel {ch}: {y} vs {g} × {x}"
                );
                dimmed += (x > 50 && y <= 0.5 * x as f64) as usize;
            }
        }
        assert_eq!(
            *l,
            gcls::stack::rgb_to_luma(&Samples::U8(c.iter().map(|&v| v as u8).collect())),
            "the stack holds the luma"
        );
    }
    assert!(dimmed > 0, "the blue gain dimmed no bright sample");

    for (name, cell) in [
        ("bayer_rggb", [0usize, 1, 1, 2]),
        ("bayer_bggr", [2, 1, 1, 0]),
        ("bayer_grbg", [1, 0, 2, 1]),
        ("bayer_gbrg", [1, 2, 0, 1]),
    ] {
        let mut file = base.clone();
        file.sensor.color = name.into();
        let bayer = noise_free(file);
        assert!(bayer.color_frames.is_none());
        for (a, b) in plain.stack.frames.iter().zip(&bayer.stack.frames) {
            for (i, (&x, &y)) in frame_values(a).iter().zip(&frame_values(b)).enumerate() {
                let g = gains[cell[(i % w) % 2 + 2 * ((i / w) % 2)]];
                assert!(
                    (y as f64 - g * x as f64).abs() <= 1.0,
                    "{name} pixel {i}: {y} vs {g} × {x}"
                );
            }
        }
    }

    let mut file = base;
    file.sensor.color = "rgb".into();
    file.sensor.channel_gains = [0.8, 0.8, 0.8];
    let s = Scene::from_file(file, Path::new(".")).unwrap();
    let noisy = render_cpu(&s);
    let c = frame_values(&noisy.color_frames.as_ref().unwrap()[0]);
    let differ = c.chunks(3).filter(|p| p[0] != p[1] || p[1] != p[2]).count();
    assert!(
        differ * 2 > c.len() / 3,
        "the channels' noise: only {differ} pixels differ"
    );
}

/// An RGB render is written as 3-channel PNG frames; the stack read back holds the luma the
/// render's stack holds (and decodes as it does); a Bayer render as one-channel frames.
#[test]
fn rgb_frames_are_written_as_rgb_pngs() {
    let dir = common::tempdir();
    for color in ["rgb", "bayer_grbg"] {
        let mut file = scene(PARTS).file;
        file.sensor.color = color.into();
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let out = render_cpu(&s);
        let path = dir.path().join(color);
        gcls::synth::write(&out, &s, &path).unwrap();
        let first = path.join(&out.stack.manifest.frames[0].file);
        let img = image::open(&first).unwrap();
        let channels = if color == "rgb" { 3 } else { 1 };
        assert_eq!(img.color().channel_count(), channels, "{color}: {first:?}");
        let back = gcls::stack::Stack::read(&path).unwrap();
        assert_eq!(back.frames, out.stack.frames, "{color}: frames read back");
    }
}

#[test]
fn color_scene_values_are_checked() {
    let bad = |extra: &str| {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{extra}");
        Scene::parse(&text, Path::new("bad.toml"), Path::new("."))
            .unwrap_err()
            .to_string()
    };
    for c in ["\"grey\"", "\"bayer\"", "\"RGB\"", "\"bayer_rgbg\""] {
        let e = bad(&format!("[sensor]\ncolor = {c}"));
        assert!(e.contains("sensor.color"), "{c}: {e}");
    }
    for g in [
        "[0.0, 1.0, 0.5]",
        "[0.6, 1.2, 0.5]",
        "[-0.5, 1.0, 0.5]",
        "[nan, 1.0, 0.5]",
        "[0.6, 1.0, inf]",
    ] {
        let e = bad(&format!(
            "[sensor]\ncolor = \"bayer_rggb\"\nchannel_gains = {g}"
        ));
        assert!(e.contains("sensor.channel_gains"), "{g}: {e}");
    }
    let e = bad("[sensor]\ncolor = \"rgb\"\njpeg_quality = 90");
    assert!(e.contains("sensor.jpeg_quality"), "{e}");
    for ok in [
        "[sensor]\ncolor = \"rgb\"",
        "[sensor]\ncolor = \"bayer_bggr\"\nchannel_gains = [1.0, 1.0, 1.0]",
        "[sensor]\ncolor = \"bayer_rggb\"\njpeg_quality = 90",
        "[sensor]\ncolor = \"gray\"",
    ] {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{ok}");
        Scene::parse(&text, Path::new("ok.toml"), Path::new("."))
            .unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

/// GPU against the CPU twins with subsurface spread (`[material] subsurface`) over a plane,
/// a sphere and the gauge block (depth edges where the spread must not cross), with camera
/// blur and without, to the tolerance of [`compare`] (within 1 LSB, equal on ≥ 99.5 % of
/// samples: the drivers' `exp` of the tap weights may differ from the CPU's in the last bits).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_with_subsurface() {
    let Some(gpu) = common::gpu() else { return };
    for blur in [0.8, 0.0] {
        let mut file = scene(PARTS).file;
        file.material.subsurface = Some(gcls::scene::SubsurfaceSpec {
            fraction: 0.4,
            radius_mm: 4.0,
        });
        file.sensor.blur_px = blur;
        file.supersampling = 2;
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(
            &cpu,
            &g,
            &format!("subsurface 0.4 / 4 mm, camera blur {blur} px"),
        );
    }
}

/// A plane under the paper's rig at its resolution (0.165 mm per camera px, about 1.2
/// projector px per camera px) on a 96×64 crop, noise-free, with `material` (scene TOML).
fn fine_plane(material: &str) -> Rendered {
    let text = format!(
        "seed = 3\nsupersampling = 1\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = 96\n\
         height = 64\nfocal_px = [2970.85, 2970.85]\n[sensor]\nnoise = false\n{material}\n\
         [[mesh]]\npart = \"plane\"\n"
    );
    render_cpu(&Scene::parse(&text, Path::new("fine.toml"), Path::new(".")).unwrap())
}

/// `[material] subsurface = { fraction = f, radius_mm = 0.5 }` on a plane: the spread (σ 3
/// camera px, 3.6 projector px) flattens the 8-px line frames, so their contrast (95th − 5th
/// percentile) falls to about `1 − f` of the plain scan's, while the mean of every frame and
/// the white frame sample by sample stay (a normalised spread of a smooth field); an empty
/// `[material]` table gives the bytes of a scene without it.
#[test]
fn subsurface_washes_out_the_fine_stripes() {
    let plain = fine_plane("");
    let empty = fine_plane("[material]");
    for (a, b) in plain.stack.frames.iter().zip(&empty.stack.frames) {
        assert_eq!(frame_values(a), frame_values(b), "empty [material]");
    }
    let f = 0.5;
    let spread = fine_plane(&format!(
        "[material]\nsubsurface = {{ fraction = {f}, radius_mm = 0.5 }}"
    ));
    let contrast = |v: &[u16]| {
        let mut s = v.to_vec();
        s.sort();
        (s[s.len() * 95 / 100] - s[s.len() * 5 / 100]) as f64
    };
    let mean = |v: &[u16]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    let mut lines = 0;
    for (role, (a, b)) in plain
        .stack
        .manifest
        .frames
        .iter()
        .zip(plain.stack.frames.iter().zip(&spread.stack.frames))
    {
        let (a, b) = (frame_values(a), frame_values(b));
        assert!(
            (mean(&a) - mean(&b)).abs() <= 0.02 * mean(&a) + 0.5,
            "{:?}: mean {} vs {}",
            role.role,
            mean(&a),
            mean(&b)
        );
        match role.role {
            gcls::pattern::FrameRole::White => {
                for (x, y) in a.iter().zip(&b) {
                    assert!(x.abs_diff(*y) <= 1, "white {x} vs {y}");
                }
            }
            gcls::pattern::FrameRole::Line { .. } => {
                let ratio = contrast(&b) / contrast(&a);
                assert!(
                    (ratio - (1.0 - f)).abs() < 0.1,
                    "{:?}: contrast ratio {ratio}",
                    role.role
                );
                lines += 1;
            }
            _ => {}
        }
    }
    assert!(lines > 0);
}

#[test]
fn subsurface_scene_values_are_checked() {
    let parse = |extra: &str| {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{extra}");
        Scene::parse(&text, Path::new("bad.toml"), Path::new(".")).map_err(|e| e.to_string())
    };
    for (value, field) in [
        (
            "fraction = -0.1, radius_mm = 1.0",
            "material.subsurface.fraction",
        ),
        (
            "fraction = 1.5, radius_mm = 1.0",
            "material.subsurface.fraction",
        ),
        (
            "fraction = nan, radius_mm = 1.0",
            "material.subsurface.fraction",
        ),
        (
            "fraction = 0.3, radius_mm = 0.0",
            "material.subsurface.radius_mm",
        ),
        (
            "fraction = 0.3, radius_mm = -2.0",
            "material.subsurface.radius_mm",
        ),
        // 3σ = 3000 mm spans far more than the 64 camera px a pass reaches.
        (
            "fraction = 0.3, radius_mm = 1000.0",
            "material.subsurface.radius_mm",
        ),
        ("fraction = 0.3", "radius_mm"),
    ] {
        let e = parse(&format!("[material]\nsubsurface = {{ {value} }}")).unwrap_err();
        assert!(e.contains(field), "{value}: {e}");
    }
    for ok in [
        "fraction = 0.0, radius_mm = 0.5",
        "fraction = 1.0, radius_mm = 2.0",
    ] {
        parse(&format!("[material]\nsubsurface = {{ {ok} }}"))
            .unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

/// A V-groove of two 60 × 80 mm faces, each 35° from the horizontal, meeting along the Y axis
/// at Z = 0 (a concave part: each face sees the other), albedo 0.8.
const GROOVE: &str = r#"
[[mesh]]
part = "plane"
size_mm = [60.0, 80.0]
rotate_deg = [0.0, -35.0, 0.0]
translate_mm = [24.575, 0.0, 17.207]
[[mesh]]
part = "plane"
size_mm = [60.0, 80.0]
rotate_deg = [0.0, 35.0, 0.0]
translate_mm = [-24.575, 0.0, 17.207]
"#;

/// GPU against the CPU twins with one-bounce interreflection (`[material] interreflection`)
/// in the V-groove, with camera blur and without, to the tolerance of [`compare`] (within
/// 1 LSB, equal on ≥ 99.5 % of samples: the bounce directions go through the drivers' `sqrt`
/// and `normalize`, which may differ from the CPU's in the last bits and tip a grazing
/// bounce ray at a face's edge, one sample of the pixel's 8).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_twins_with_interreflection() {
    let Some(gpu) = common::gpu() else { return };
    for blur in [0.8, 0.0] {
        let mut file = scene(GROOVE).file;
        file.material.interreflection = Some(gcls::scene::InterreflectionSpec { samples: 8 });
        file.sensor.blur_px = blur;
        let s = Scene::from_file(file, Path::new(".")).unwrap();
        let cpu = render_cpu(&s);
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(&cpu, &g, &format!("interreflection, camera blur {blur} px"));
    }
}

/// `[material] interreflection = { samples = 16 }`: on a flat plane every bounce ray leaves
/// the scene, so the frames keep their bytes; in the V-groove each face receives the light the
/// other reflects, so no sample of the noise-free white frame darkens and the faces brighten
/// on average (by more than 5 % of their signal: two faces 110° apart of albedo 0.8, each
/// seeing the other over a view factor of about 0.2 near the crease).
#[test]
fn interreflection_lights_the_inner_faces_of_a_groove() {
    let with = |mut file: gcls::scene::SceneFile| {
        file.material.interreflection = Some(gcls::scene::InterreflectionSpec { samples: 16 });
        noise_free(file)
    };
    let flat = scene("[[mesh]]\npart = \"plane\"\nsize_mm = [600.0, 500.0]").file;
    let (a, b) = (noise_free(flat.clone()), with(flat));
    for (x, y) in a.stack.frames.iter().zip(&b.stack.frames) {
        assert_eq!(frame_values(x), frame_values(y), "flat plane");
    }
    let groove = scene(GROOVE).file;
    let (a, b) = (noise_free(groove.clone()), with(groove));
    let (x, y) = (white_frame(&a), white_frame(&b));
    let (mut sum_x, mut sum_y, mut n) = (0.0, 0.0, 0usize);
    for i in 0..x.len() {
        assert!(y[i] >= x[i], "pixel {i}: {} to {}", x[i], y[i]);
        if a.truth.lit(i) {
            sum_x += x[i] as f64;
            sum_y += y[i] as f64;
            n += 1;
        }
    }
    assert!(n > 1000, "{n} lit pixels");
    assert!(
        sum_y > 1.05 * sum_x,
        "the groove's faces brighten by {:.2} %",
        100.0 * (sum_y / sum_x - 1.0)
    );
    eprintln!(
        "groove: white frame {:.2} % brighter with interreflection",
        100.0 * (sum_y / sum_x - 1.0)
    );
}

/// The bounce point's albedo texture: in the V-groove with the left face (mesh 1) textured at
/// 64/255, the light the right face receives by one bounce (white frame with interreflection
/// less the frame without, noise-free, 12 bits) is 64/255 of what it receives from the plain
/// face, to the rounding of the 12-bit samples; the right face's direct light is unchanged.
/// The GPU kernel takes the same texel (to the tolerance of [`compare`]).
#[test]
fn interreflection_takes_the_albedo_texture_at_the_bounce_point() {
    let dir = common::tempdir();
    gcls::io::write_png_gray8(&dir.path().join("tex.png"), 1, 1, &[64]).unwrap();
    let textured = GROOVE.replacen(
        "rotate_deg = [0.0, 35.0, 0.0]",
        "rotate_deg = [0.0, 35.0, 0.0]\ntexture = \"tex.png\"",
        1,
    );
    assert_ne!(textured, GROOVE);
    let bounce = "[material]\ninterreflection = { samples = 16 }";
    let parse = |text: &str| {
        Scene::parse(text, &dir.path().join("scene.toml"), dir.path())
            .unwrap_or_else(|e| panic!("{e}"))
    };
    let render_of = |meshes: &str, extra: &str| {
        render_cpu(&parse(&scene_text(&format!(
            "[sensor]\nnoise = false\nbit_depth = 12\n{meshes}\n{extra}"
        ))))
    };
    let plain_direct = render_of(GROOVE, "");
    let plain_bounce = render_of(GROOVE, bounce);
    let tex_direct = render_of(&textured, "");
    let tex_bounce = render_of(&textured, bounce);
    let (pd, pb, td, tb) = (
        white_frame(&plain_direct),
        white_frame(&plain_bounce),
        white_frame(&tex_direct),
        white_frame(&tex_bounce),
    );
    let t = &plain_direct.truth;
    let (mut from_plain, mut from_textured, mut n) = (0.0f64, 0.0f64, 0usize);
    for i in 0..t.mask.len() {
        // The right face (mesh 0, untextured), away from the crease.
        if !(t.lit(i) && t.xyz[i][0] > 2.0) {
            continue;
        }
        assert_eq!(pd[i], td[i], "pixel {i}: the right face's direct light");
        from_plain += pb[i] as f64 - pd[i] as f64;
        from_textured += tb[i] as f64 - td[i] as f64;
        n += 1;
    }
    assert!(n > 2000, "{n} pixels of the right face");
    // Each face sees the other over a view factor of about 0.2 near the crease: a bounce of
    // several LSB a pixel on average, so the 12-bit rounding (±0.5 LSB a pixel) is well
    // under 1 % of the sums.
    assert!(
        from_plain > 5.0 * n as f64,
        "bounce light {from_plain} over {n} px"
    );
    let ratio = from_textured / from_plain;
    assert!(
        (ratio - 64.0 / 255.0).abs() < 0.01,
        "bounce light from the textured face: {ratio:.4} of the plain face's, not 64/255"
    );
    if let Some(gpu) = common::gpu() {
        // 8 bits with noise, as `gpu_matches_cpu_twins_with_interreflection`.
        let s = parse(&scene_text(&format!(
            "[material]\ninterreflection = {{ samples = 8 }}\n{textured}"
        )));
        let g = render(&s, Some(gpu), &mut |_, _| {}).unwrap();
        compare(&render_cpu(&s), &g, "interreflection from a textured face");
    }
}

#[test]
fn interreflection_scene_values_are_checked() {
    let parse = |extra: &str| {
        let text = format!("[rig]\npreset = \"paper\"\n[[mesh]]\npart = \"plane\"\n{extra}");
        Scene::parse(&text, Path::new("bad.toml"), Path::new(".")).map_err(|e| e.to_string())
    };
    for value in ["samples = 0", "samples = 257", "samples = 100000"] {
        let e = parse(&format!("[material]\ninterreflection = {{ {value} }}")).unwrap_err();
        assert!(
            e.contains("material.interreflection.samples"),
            "{value}: {e}"
        );
    }
    let e = parse("[material]\ninterreflection = { samples = -1 }").unwrap_err();
    assert!(e.contains("samples"), "{e}");
    for ok in ["samples = 1", "samples = 256"] {
        parse(&format!("[material]\ninterreflection = {{ {ok} }}"))
            .unwrap_or_else(|e| panic!("{ok}: {e}"));
    }
}

/// The fused CPU pass (`sensor_shaded`: per block of pixels, the lookups of its samples once for
/// all frames) gives, on the AVX2 and the portable lanes, the bytes of the scalar per-pixel
/// functions of the shading and sensor twins: several frames with shot and read noise, 1, 4 and
/// 9 samples a pixel, bands whose groups start on and off a multiple of 16 pixels, a band that
/// ends in a partial group, block and chunk, projector gamma, vignetting and Bayer gains, samples outside the projector frame, NaN and unlit ones, and
/// frames that read both profile tables, or share their row or their column table.
#[test]
fn the_fused_sensor_pass_gives_the_bytes_of_the_pixel_functions() {
    use gcls::synth::cpu::sensor::{digital_number, frame_key, sensor_shaded_on};
    use gcls::synth::cpu::shade::{accumulate, irradiance, pattern_at, projector_response, Lanes};
    use gcls::synth::params::{filter_gain, vignetting_factor, SensorParams, ShadeParams};
    use glam::Vec4;
    let mut rng = common::Lcg(17);
    let (pw, ph) = (64u32, 48u32);
    let k = gcls::synth::PROFILE_SUBSAMPLES;
    let mut table = |n: u32| -> Vec<[f32; 2]> {
        (0..=n * k)
            .map(|_| [rng.next() as f32, rng.next() as f32])
            .collect()
    };
    let (shared_cols, shared_rows) = (table(pw), table(ph));
    // Rows shared by frames 0 and 1, columns by 2 and 3, neither by 4.
    let profiles: Vec<Vec<[f32; 2]>> = vec![
        [table(pw), shared_rows.clone()].concat(),
        [table(pw), shared_rows.clone()].concat(),
        [shared_cols.clone(), table(ph)].concat(),
        [shared_cols.clone(), table(ph)].concat(),
        [table(pw), table(ph)].concat(),
    ];
    let (h, rows) = (80u32, 61u32);
    // Width 71 starts its band mid-way through a run of 16 pixels (the noise lanes' slow
    // path) and ends it in a partial group; 80 and 64 start every group on a multiple of 16.
    for (ss, gamma, bits, w, row0) in [
        (1u32, 1.0f32, 8u32, 71u32, 7u32),
        (2, 2.2, 12, 80, 7),
        (3, 1.0, 8, 64, 8),
        (1, 1.0, 8, 64, 3),
    ] {
        let n = ss * ss;
        let sp = ShadeParams {
            width: w,
            rows,
            samples: n,
            grid_width: 0,
            proj_width: pw,
            proj_height: ph,
            white_e: 9000.0,
            ambient_e: 700.0,
            black_level: 0.05,
            gamma,
            _pad: [0; 2],
        };
        let samples: Vec<Vec4> = (0..w * rows * n)
            .map(|i| {
                let u = if i % 97 == 0 {
                    f32::NAN
                } else {
                    (rng.next() * 90.0 - 13.0) as f32
                };
                let v = (rng.next() * 60.0 - 6.0) as f32;
                let z = (rng.next() * 1.3 - 0.3) as f32;
                Vec4::new(u, v, z, (rng.next() * 0.2) as f32)
            })
            .collect();
        let full_dn = ((1u32 << bits) - 1) as f32;
        let params = |q: u32| SensorParams {
            width: w,
            height: h,
            row0,
            rows,
            irr_row0: row0,
            irr_rows: rows,
            radius: 0,
            bits,
            key: frame_key(5, q),
            noise: 1,
            out_offset: 0,
            words: 0,
            grid_width: 0,
            full_dn,
            dn_per_e: full_dn / 10000.0,
            read_noise_e: 6.0,
            vignetting: [-0.3, 0.05, 1.0 / 2000.0, 0.0],
            vignetting_centre_px: [33.5, 41.0, 0.0, 0.0],
            gains: [1.0, 0.7 + q as f32 * 0.01, 0.8, 1.2],
            weights: [[1.0, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4], [0.0; 4]],
        };
        let frames: Vec<(SensorParams, &[[f32; 2]])> = profiles
            .iter()
            .enumerate()
            .map(|(q, p)| (params(q as u32), p.as_slice()))
            .collect();
        for lanes in [Lanes::Avx2, Lanes::Portable] {
            let mut outs = vec![vec![0u16; (w * rows) as usize]; frames.len()];
            sensor_shaded_on(
                lanes,
                &frames,
                &sp,
                &samples,
                outs.iter_mut().map(|o| o.as_mut_slice()).collect(),
            );
            for ((p, prof), out) in frames.iter().zip(&outs) {
                for (i, &got) in out.iter().enumerate() {
                    let mut sums = (0.0f32, 0.0f32);
                    for s in &samples[i * n as usize..(i + 1) * n as usize] {
                        let level = projector_response(&sp, pattern_at(&sp, prof, s.x, s.y));
                        accumulate(&sp, level, *s, &mut sums);
                    }
                    let index = row0 * w + i as u32;
                    let (x, y) = (index % w, index / w);
                    let e =
                        irradiance(&sp, sums) * vignetting_factor(p, x, y) * filter_gain(p, x, y);
                    let want = digital_number::<true>(p, e, index);
                    assert_eq!(
                        got as u32, want,
                        "{lanes:?}, {n} samples, frame key {}, pixel ({x}, {y})",
                        p.key
                    );
                }
            }
        }
    }
}
