//! Coverage and outliers under effects that wash out the finest stripes: small analytic stacks
//! (exact truth) decoded on the CPU twin, measured the way issue reports measure real stacks:
//! the pixels that "agree with their neighbourhood" (a plain per-bit decoder's coordinate
//! within 2 projector columns of its 7×7 median), the fraction of them gcls keeps, the valid
//! pixels more than 8 columns from the 7×7 median of valid pixels (outliers), and the RMS
//! error against the truth. `cargo test --release --test robustness -- --nocapture` prints
//! the table of docs/robustness.md.

mod common;

use gcls::decode::{decode, DecodeConfig, DecodeOutput, Timings};
use gcls::pattern::*;
use gcls::stack::CameraInfo;
use gcls::synthetic::{generate, AnalyticScene};

/// What one decode keeps, against its neighbourhood and the truth.
#[derive(Debug)]
pub struct Coverage {
    /// Pixels whose plain decode agrees with its 7×7 neighbourhood (within 2 columns).
    pub agreeing: usize,
    /// Of those, the fraction gcls keeps (valid).
    pub kept_fraction: f64,
    /// Valid pixels / all pixels.
    pub valid_fraction: f64,
    /// Valid pixels more than 8 columns from the 7×7 median of valid pixels, / valid.
    pub outlier_fraction: f64,
    /// RMS error against the truth over valid pixels (px).
    pub rms_px: f64,
    /// Valid pixels more than 4 px from the truth, / valid: silent errors (a whole 8-px stripe
    /// off, where the 7×7 median does not see it because its neighbours are off too).
    pub off_fraction: f64,
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

/// The 7×7 median of `value` over pixels where `keep` holds (None where none does).
fn median7(value: &[f32], keep: &[bool], w: usize, h: usize, x: usize, y: usize) -> Option<f32> {
    let mut v = Vec::with_capacity(49);
    for yy in y.saturating_sub(3)..(y + 4).min(h) {
        for xx in x.saturating_sub(3)..(x + 4).min(w) {
            let j = yy * w + xx;
            if keep[j] {
                v.push(value[j]);
            }
        }
    }
    (!v.is_empty()).then(|| median(&mut v))
}

/// Coverage of `axis` in `out` (a decode of a pure Gray or GCLS stack) against `truth`. The
/// plain decoder's coordinate is the raw Gray stripe's centre (`(stripe + ½)·step`), where
/// the pixel has signal.
pub fn coverage(out: &DecodeOutput, axis: Axis, step_px: f32, truth: &[f32]) -> Coverage {
    let (w, h) = (out.width as usize, out.height as usize);
    let m = out.axis(axis).unwrap();
    let plain: Vec<f32> = m
        .stripe
        .iter()
        .map(|&s| {
            if s == u32::MAX {
                f32::NAN
            } else {
                (s as f32 + 0.5) * step_px
            }
        })
        .collect();
    let has = |i: usize| plain[i].is_finite();
    let has_v: Vec<bool> = (0..w * h).map(has).collect();
    let valid: Vec<bool> = out.mask.iter().map(|&r| r == 0).collect();
    let (mut agreeing, mut kept, mut nvalid, mut outliers, mut se) = (0, 0, 0, 0, 0.0);
    let mut off = 0;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if has_v[i] {
                let med = median7(&plain, &has_v, w, h, x, y).unwrap();
                if (plain[i] - med).abs() <= 2.0 {
                    agreeing += 1;
                    kept += valid[i] as usize;
                }
            }
            if valid[i] {
                nvalid += 1;
                let med = median7(&m.coord_px, &valid, w, h, x, y).unwrap();
                if (m.coord_px[i] - med).abs() > 8.0 {
                    outliers += 1;
                }
                let e = (m.coord_px[i] - truth[i]) as f64;
                se += e * e;
                off += (e.abs() > 4.0) as usize;
            }
        }
    }
    Coverage {
        agreeing,
        kept_fraction: kept as f64 / agreeing.max(1) as f64,
        valid_fraction: nvalid as f64 / (w * h) as f64,
        outlier_fraction: outliers as f64 / nvalid.max(1) as f64,
        rms_px: (se / nvalid.max(1) as f64).sqrt(),
        off_fraction: off as f64 / nvalid.max(1) as f64,
    }
}

fn scene(blur_px: f64, modulation: f64, noise_lsb: f64) -> AnalyticScene {
    AnalyticScene {
        camera: CameraInfo {
            width: 160,
            height: 40,
            bit_depth: 8,
        },
        // About 1.1 projector px per camera pixel, slightly rotated.
        u: [40.0, 1.1, 0.2, 0.0],
        v: [20.0, 0.0, 1.0, 0.0],
        black: 0.05,
        white: 0.05 + modulation,
        blur_px,
        noise_lsb,
        seed: 5,
        shadows: vec![],
    }
}

/// One row of the robustness table.
fn row(name: &str, set: &PatternSet, sc: &AnalyticScene) -> Coverage {
    let (stack, tu, _) = generate(set, sc);
    let out = decode(
        &stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let code = &set.axes[0];
    let c = coverage(&out, Axis::Columns, code.decoded_step_px() as f32, &tu);
    println!(
        "| {name} | blur {:.1} px, modulation {:.0} %, noise {:.1} LSB | {:.1} % | {:.1} % | {:.3} % | {:.3} |",
        sc.blur_px,
        100.0 * (sc.white - sc.black),
        sc.noise_lsb,
        100.0 * c.valid_fraction,
        100.0 * c.kept_fraction,
        100.0 * c.outlier_fraction,
        c.rms_px
    );
    c
}

fn projector() -> Projector {
    Projector {
        width: 400,
        height: 100,
    }
}

/// Pure Gray code without inverse frames, 1-px and 2-px stripes (the latter: an 11-bit code
/// whose bit 0 was not projected), as the finest stripes lose contrast: gcls keeps at least
/// 90 % of the pixels that agree with their neighbourhood, with at most 0.1 % outliers, up to
/// a blur of 0.6 px (1-px stripes) or 1 px (2-px stripes). The rows beyond are printed for
/// the table.
#[test]
fn pure_gray_without_inverses_keeps_the_agreeing_pixels() {
    println!("| stack | effect | valid | kept of agreeing | outliers | RMS (px) |");
    println!("|---|---|---|---|---|---|");
    let unit1 = PatternSet::gray_only(projector(), &[Axis::Columns], 1, false).unwrap();
    let mut unit2 = unit1.clone();
    unit2.axes[0].gray_lowest_bit = 1;
    let mut failures = Vec::new();
    for (name, set, max_blur) in [
        ("pure Gray 1 px, no inverses", &unit1, 0.6),
        (
            "pure Gray 2 px (bit 0 not projected), no inverses",
            &unit2,
            1.0,
        ),
    ] {
        for blur in [0.3, 0.6, 1.0, 1.5] {
            for noise in [0.5, 2.0] {
                let c = row(name, set, &scene(blur, 0.5, noise));
                if blur <= max_blur && (c.kept_fraction < 0.9 || c.outlier_fraction > 1e-3) {
                    failures.push(format!("{name}, blur {blur}, noise {noise}: {c:?}"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// GCLS with and without inverses, and pure Gray with inverses, under the same effects: no
/// outliers above 0.1 % wherever the line survives; printed for the table.
#[test]
fn gcls_and_gray_with_inverses_under_blur_and_noise() {
    println!("| stack | effect | valid | kept of agreeing | outliers | RMS (px) |");
    println!("|---|---|---|---|---|---|");
    let p = projector();
    let mut failures = Vec::new();
    for inverse in [true, false] {
        let set = PatternSet::gcls(p, &[Axis::Columns], 8, 2, inverse).unwrap();
        let name = if inverse {
            "GCLS 8 px, inverses"
        } else {
            "GCLS 8 px, no inverses"
        };
        for blur in [0.5, 1.0, 1.5] {
            for (modulation, noise) in [(0.5, 1.0), (0.2, 2.0)] {
                let c = row(name, &set, &scene(blur, modulation, noise));
                if c.outlier_fraction > 1e-3 {
                    failures.push(format!("{name}, blur {blur}: {c:?}"));
                }
            }
        }
    }
    let gray = PatternSet::gray_only(p, &[Axis::Columns], 1, true).unwrap();
    for blur in [0.3, 0.6, 1.0, 1.5] {
        row("pure Gray 1 px, inverses", &gray, &scene(blur, 0.5, 2.0));
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// `row`, with every frame compressed to JPEG at `quality` first (`render::jpeg_roundtrip`).
fn row_jpeg(name: &str, set: &PatternSet, sc: &AnalyticScene, quality: u8) -> Coverage {
    let (mut stack, tu, _) = generate(set, sc);
    let (w, h) = (sc.camera.width, sc.camera.height);
    for f in stack.frames.iter_mut() {
        let gcls::stack::Samples::U8(v) = f else {
            panic!("8-bit")
        };
        gcls::synth::jpeg_roundtrip(v, w, h, quality).unwrap();
    }
    let out = decode(
        &stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let c = coverage(
        &out,
        Axis::Columns,
        set.axes[0].decoded_step_px() as f32,
        &tu,
    );
    println!(
        "| {name} | JPEG quality {quality}, blur {:.1} px, modulation {:.0} %, noise {:.1} LSB | {:.1} % | {:.1} % | {:.3} % | {:.3} |",
        sc.blur_px,
        100.0 * (sc.white - sc.black),
        sc.noise_lsb,
        100.0 * c.valid_fraction,
        100.0 * c.kept_fraction,
        100.0 * c.outlier_fraction,
        c.rms_px
    );
    c
}

/// JPEG-compressed frames (quality 95, 75, 50): printed for the table; GCLS keeps at least
/// 90 % of the agreeing pixels with at most 0.1 % outliers down to quality 75.
#[test]
fn jpeg_compressed_frames() {
    println!("| stack | effect | valid | kept of agreeing | outliers | RMS (px) |");
    println!("|---|---|---|---|---|---|");
    let p = projector();
    let mut failures = Vec::new();
    let sets = [
        (
            "GCLS 8 px, inverses",
            PatternSet::gcls(p, &[Axis::Columns], 8, 2, true).unwrap(),
        ),
        (
            "GCLS 8 px, no inverses",
            PatternSet::gcls(p, &[Axis::Columns], 8, 2, false).unwrap(),
        ),
        (
            "pure Gray 1 px, no inverses",
            PatternSet::gray_only(p, &[Axis::Columns], 1, false).unwrap(),
        ),
    ];
    for (name, set) in &sets {
        for quality in [95, 75, 50] {
            let c = row_jpeg(name, set, &scene(0.6, 0.5, 1.0), quality);
            if name.starts_with("GCLS")
                && quality >= 75
                && (c.kept_fraction < 0.9 || c.outlier_fraction > 1e-3)
            {
                failures.push(format!("{name}, quality {quality}: {c:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// `sensor.jpeg_quality` in a scene: off by default; on, both twins' frames are exactly the
/// JPEG round trip of the frames they render without it.
#[test]
fn synth_jpeg_quality_is_applied_to_both_twins() {
    let text = |extra: &str| {
        format!(
            "seed = 3\nsupersampling = 1\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = 96\n\
             height = 64\nfocal_px = [222.8, 222.8]\n{extra}[[mesh]]\npart = \"plane\"\n"
        )
    };
    let parse = |t: &str| {
        gcls::scene::Scene::parse(
            t,
            std::path::Path::new("jpeg.toml"),
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")),
        )
        .unwrap_or_else(|e| panic!("{e}"))
    };
    let plain = parse(&text(""));
    assert_eq!(plain.file.sensor.jpeg_quality, None);
    let jpeg = parse(&text("[sensor]\njpeg_quality = 80\n"));
    let e = gcls::scene::Scene::parse(
        &text("[sensor]\njpeg_quality = 80\nbit_depth = 12\n"),
        std::path::Path::new("jpeg.toml"),
        std::path::Path::new("."),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("sensor.jpeg_quality") && e.contains("12 bits"),
        "{e}"
    );
    let mut devices = vec![None];
    if let Some(ctx) = common::gpu() {
        devices.push(Some(ctx));
    }
    for gpu in devices {
        let a = gcls::synth::render(&plain, gpu, &mut |_, _| {}).unwrap();
        let b = gcls::synth::render(&jpeg, gpu, &mut |_, _| {}).unwrap();
        let cam = a.stack.manifest.camera;
        let mut changed = 0usize;
        for (fa, fb) in a.stack.frames.iter().zip(&b.stack.frames) {
            let (gcls::stack::Samples::U8(va), gcls::stack::Samples::U8(vb)) = (fa, fb) else {
                panic!("8-bit")
            };
            let mut expect = va.clone();
            gcls::synth::jpeg_roundtrip(&mut expect, cam.width, cam.height, 80).unwrap();
            assert_eq!(&expect, vb, "gpu {}", gpu.is_some());
            changed += va.iter().zip(vb).filter(|(x, y)| x != y).count();
        }
        assert!(changed > 0, "JPEG changed no sample");
    }
}

/// Mixed ("flying") pixels at synthesized depth edges: a near surface A and a surface B
/// `jump` projector px further along the code, split by a slanted edge; each edge pixel's
/// frames are the blend `α·A + (1 − α)·B` of the two surfaces' frames with `α` the pixel's
/// area on A, so the truth says exactly which pixels mix two surfaces (`0.05 < α < 0.95`).
/// With `mixed_max_chi2 = 30`: the recall (mixed pixels masked `mixed`) and precision (masked
/// `mixed` pixels that are mixed), and the mixed pixels kept more than 0.5 px from both
/// surfaces with and without the test; then the same for the neighbourhood jump test
/// (`edge_jump_px = 1`, src/decode/passes/flying.rs) alone: it masks no clean pixel and keeps at
/// most a quarter of the bad pixels the plain decode keeps. GPU and CPU masks equal.
#[test]
fn mixed_pixels_at_depth_edges() {
    let set = PatternSet::gcls(projector(), &[Axis::Columns], 8, 2, true).unwrap();
    let cam = CameraInfo {
        width: 160,
        height: 40,
        bit_depth: 8,
    };
    println!("| jump (px) | mixed pixels | masked mixed (recall) | precision | masked by any reason | kept > 0.5 px off: without / with the test | clean pixels masked mixed | jump test: masked mixed / clean masked / kept > 0.5 px off |");
    println!("|---|---|---|---|---|---|---|---|");
    for jump in [1.5, 2.5, 3.7, 6.2, 12.9] {
        let mut a = scene(0.6, 0.5, 1.0);
        a.camera = cam;
        let mut b = a.clone();
        b.u[0] += jump;
        b.seed += 1;
        let (sa, ua, _) = generate(&set, &a);
        let (sb, ub, _) = generate(&set, &b);
        let (w, h) = (cam.width as usize, cam.height as usize);
        // The edge at x = 80.3 + 0.25 y: A covers the part of pixel [x, x + 1) left of it.
        let alpha: Vec<f64> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64 + 0.5);
                (80.3 + 0.25 * y - x).clamp(0.0, 1.0)
            })
            .collect();
        let mut stack = sa.clone();
        for (f, (fa, fb)) in stack
            .frames
            .iter_mut()
            .zip(sa.frames.iter().zip(&sb.frames))
        {
            let gcls::stack::Samples::U8(v) = f else {
                panic!("8-bit")
            };
            for i in 0..w * h {
                v[i] = (alpha[i] * fa.get(i) as f64 + (1.0 - alpha[i]) * fb.get(i) as f64).round()
                    as u8;
            }
        }
        let mixed_truth: Vec<bool> = alpha.iter().map(|&x| x > 0.05 && x < 0.95).collect();
        let plain = DecodeConfig {
            edge_jump_px: 0.0,
            ..Default::default()
        };
        let off = decode(&stack, &plain, None, &mut Timings::default()).unwrap();
        let config = DecodeConfig {
            mixed_max_chi2: 30.0,
            ..plain.clone()
        };
        let on = decode(&stack, &config, None, &mut Timings::default()).unwrap();
        let by_jump = DecodeConfig {
            edge_jump_px: 1.0,
            ..Default::default()
        };
        let jumped = decode(&stack, &by_jump, None, &mut Timings::default()).unwrap();
        if let Some(ctx) = common::gpu() {
            let g = decode(&stack, &config, Some(ctx), &mut Timings::default()).unwrap();
            assert_eq!(g.mask, on.mask, "jump {jump}: GPU and CPU masks");
            let g = decode(&stack, &by_jump, Some(ctx), &mut Timings::default()).unwrap();
            assert_eq!(
                g.mask, jumped.mask,
                "jump {jump}: GPU and CPU masks, jump test"
            );
        }
        let bad_kept = |o: &DecodeOutput| {
            let c = &o.axis(Axis::Columns).unwrap().coord_px;
            (0..w * h)
                .filter(|&i| {
                    mixed_truth[i]
                        && o.mask[i] == 0
                        && (c[i] - ua[i]).abs() > 0.5
                        && (c[i] - ub[i]).abs() > 0.5
                })
                .count()
        };
        let n_mixed = mixed_truth.iter().filter(|&&m| m).count();
        let flagged = |i: usize| on.mask[i] == 7;
        let tp = (0..w * h).filter(|&i| mixed_truth[i] && flagged(i)).count();
        let fp = (0..w * h)
            .filter(|&i| !mixed_truth[i] && flagged(i))
            .count();
        let any = (0..w * h)
            .filter(|&i| mixed_truth[i] && on.mask[i] != 0)
            .count();
        let (bad_off, bad_on) = (bad_kept(&off), bad_kept(&on));
        // The jump test's masks: pixels `mixed` there that the plain decode kept.
        let by_test = |i: usize| jumped.mask[i] == 7 && off.mask[i] == 0;
        let tp_j = (0..w * h).filter(|&i| mixed_truth[i] && by_test(i)).count();
        let fp_j = (0..w * h)
            .filter(|&i| !mixed_truth[i] && by_test(i))
            .count();
        let bad_j = bad_kept(&jumped);
        println!(
            "| {jump} | {n_mixed} | {tp} ({:.0} %) | {:.0} % | {any} ({:.0} %) | {bad_off} / {bad_on} | {fp} of {} | {tp_j} / {fp_j} / {bad_j} |",
            100.0 * tp as f64 / n_mixed as f64,
            100.0 * tp as f64 / (tp + fp).max(1) as f64,
            100.0 * any as f64 / n_mixed as f64,
            w * h - n_mixed
        );
        assert_eq!(
            fp_j, 0,
            "jump {jump}: the jump test masked {fp_j} clean pixels"
        );
        assert!(
            bad_j * 4 <= bad_off,
            "jump {jump}: the jump test keeps {bad_j} of {bad_off} bad pixels"
        );
        // No clean pixel is masked mixed, and the test never keeps more bad pixels.
        assert!(
            fp * 1000 <= w * h,
            "jump {jump}: {fp} clean pixels masked mixed"
        );
        assert!(bad_on <= bad_off, "jump {jump}: {bad_on} > {bad_off}");
    }
}

/// `gcls synth` of a plane under the paper's rig at its resolution (0.165 mm per camera px,
/// about 1.2 projector px per camera px) on a 160×120 crop, 2×2 samples, the default light
/// and sensor (noise on, 8 bits), with `patterns` and `extra` (scene TOML), rendered and
/// decoded on the CPU twins: coverage against the truth projector columns.
fn synth_row(name: &str, patterns: &str, effect: &str, extra: &str) -> Coverage {
    synth_row_of(
        name,
        patterns,
        effect,
        extra,
        "[[mesh]]\npart = \"plane\"\n",
    )
}

/// The paper's rig on a 160×120 crop at 2×2 samples per pixel with the scene `body` (TOML),
/// under noise seed `seed`: the parsed scene and its rendering on the CPU twins.
fn render_crop(seed: u32, body: &str) -> (gcls::scene::Scene, gcls::synth::Rendered) {
    let text = format!(
        "seed = {seed}\nsupersampling = 2\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = 160\n\
         height = 120\nfocal_px = [2970.85, 2970.85]\n{body}"
    );
    let s = gcls::scene::Scene::parse(
        &text,
        std::path::Path::new("effects.toml"),
        std::path::Path::new("."),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let r = gcls::synth::render(&s, None, &mut |_, _| {}).unwrap();
    (s, r)
}

/// [`synth_row`] of the scene's `meshes` (TOML) in place of the plane.
fn synth_row_of(name: &str, patterns: &str, effect: &str, extra: &str, meshes: &str) -> Coverage {
    let (s, r) = render_crop(3, &format!("{patterns}\n{extra}\n{meshes}"));
    let out = decode(
        &r.stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let truth: Vec<f32> = r.truth.projector_uv.iter().map(|uv| uv[0]).collect();
    let step = s.patterns.axes[0].decoded_step_px() as f32;
    let c = coverage(&out, Axis::Columns, step, &truth);
    println!(
        "| {name} | {effect} | {:.1} % | {:.1} % | {:.3} % | {:.3} | {:.2} % |",
        100.0 * c.valid_fraction,
        100.0 * c.kept_fraction,
        100.0 * c.outlier_fraction,
        c.rms_px,
        100.0 * c.off_fraction
    );
    c
}

/// Projector gamma (`[light] projector_gamma`) and camera vignetting (`[sensor] vignetting`)
/// at two strengths each, on synthesized scans (`synth_row`): printed for the table of
/// docs/robustness.md; GCLS keeps at most 0.1 % outliers under every one, and at most 0.1 % of
/// its valid pixels a stripe off (without inverses: the measured Gray edge level).
#[test]
fn projector_gamma_and_vignetting() {
    println!(
        "| stack | effect | valid | kept of agreeing | outliers | RMS (px) | valid > 4 px off |"
    );
    println!("|---|---|---|---|---|---|---|");
    let sets = [
        ("GCLS 8 px, inverses", "[patterns]\ninverse = true"),
        ("GCLS 8 px, no inverses", "[patterns]\ninverse = false"),
        (
            "pure Gray 1 px, no inverses",
            "[patterns]\ngray_only_unit_px = 1\ninverse = false",
        ),
    ];
    let effects = [
        ("none", ""),
        ("projector gamma 1.5", "[light]\nprojector_gamma = 1.5"),
        ("projector gamma 2.2", "[light]\nprojector_gamma = 2.2"),
        (
            "vignetting k1 = −0.3 (corner 70 %)",
            "[sensor]\nvignetting = [-0.3, 0.0]",
        ),
        (
            "vignetting k1 = −0.6 (corner 40 %)",
            "[sensor]\nvignetting = [-0.6, 0.0]",
        ),
    ];
    let mut failures = Vec::new();
    for (name, patterns) in sets {
        for (effect, extra) in effects {
            let c = synth_row(name, patterns, effect, extra);
            if name.starts_with("GCLS") && (c.outlier_fraction > 1e-3 || c.off_fraction > 1e-3) {
                failures.push(format!("{name}, {effect}: {c:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A synthesized plane without inverse frames under `extra` (TOML), GCLS or (`gray`) pure
/// Gray with 1-px stripes: its stack and the decode's edge level.
fn edge_level_of(
    extra: &str,
    gray: bool,
) -> (gcls::stack::Stack, gcls::decode::passes::edge::EdgeLevel) {
    let unit = if gray { "gray_only_unit_px = 1\n" } else { "" };
    let (_, r) = render_crop(
        5,
        &format!("[patterns]\ninverse = false\n{unit}{extra}\n[[mesh]]\npart = \"plane\"\n"),
    );
    let out = decode(
        &r.stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let level = out
        .gray_edge_level
        .clone()
        .expect("measured without inverses");
    (r.stack, level)
}

/// Without inverse frames the decode measures the Gray edge level, from the line shifts (GCLS)
/// or from the Gray bits' medians (pure Gray): about 0.5 for a linear projector (kept at 0.5),
/// well below it for a gamma of 2.2 (used). A camera pixel centred on an edge averages the
/// response over its footprint (about 1.2 projector px here, plus the 0.5-px projector blur),
/// which lifts the level above 0.5^γ = 0.218 (a box of ±0.6 px over the blurred step gives
/// 0.285); hence the window. A streamed decode (bands of 7 rows from PNG files) measures the
/// same pixels, reads the stack a second time at the level, and gives the in-memory result bit
/// for bit.
#[test]
fn gray_edge_level_is_measured_from_the_line_shifts() {
    for gray in [false, true] {
        let (_, linear) = edge_level_of("", gray);
        eprintln!("pure Gray {gray}, linear projector: {linear:?}");
        assert!((linear.measured.unwrap() - 0.5).abs() < 0.03, "{linear:?}");
        assert_eq!(linear.used, 0.5);
        let (_, gamma) = edge_level_of("[light]\nprojector_gamma = 2.2", gray);
        eprintln!("pure Gray {gray}, projector gamma 2.2: {gamma:?}");
        let m = gamma.measured.unwrap();
        assert!((0.22..0.32).contains(&m), "{gamma:?}");
        assert_eq!(gamma.used, m);
    }
    let (_, linear) = edge_level_of("", false);
    eprintln!("linear projector: {linear:?}");
    let m = linear.measured.expect("enough edge pixels");
    assert!((m - 0.5).abs() < 0.02, "{linear:?}");
    assert_eq!(linear.used, 0.5);
    assert_eq!(linear.passes, 1);

    let (stack, gamma) = edge_level_of("[light]\nprojector_gamma = 2.2", false);
    eprintln!("projector gamma 2.2: {gamma:?}");
    let m = gamma.measured.expect("enough edge pixels");
    assert!((0.22..0.32).contains(&m), "{gamma:?}");
    assert_eq!(gamma.used, m);
    assert!(gamma.samples >= gcls::decode::passes::edge::MIN_SAMPLES);

    let whole = decode(
        &stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let d = common::tempdir();
    stack.write(&d.path().join("s")).unwrap();
    let reader = gcls::stack::BandReader::open(&d.path().join("s")).unwrap();
    let (_, banded) = gcls::decode::decode_bands(
        reader,
        7,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
        &mut |_, _| {},
    )
    .unwrap();
    let level = banded.gray_edge_level.clone().unwrap();
    assert_eq!(level.measured, gamma.measured, "the same pixels measured");
    assert_eq!(level.passes, 2, "read again at the measured level");
    assert_eq!(banded.mask, whole.mask);
    for (a, b) in banded.axes.iter().zip(&whole.axes) {
        assert_eq!(a.stripe, b.stripe);
        assert!(a
            .coord_px
            .iter()
            .zip(&b.coord_px)
            .all(|(p, q)| p.to_bits() == q.to_bits()));
    }

    // A level given in the config is used as it is, and nothing is measured.
    let given = DecodeConfig {
        gray_edge_level: Some(0.3),
        ..DecodeConfig::default()
    };
    let out = decode(&stack, &given, None, &mut Timings::default()).unwrap();
    assert!(out.gray_edge_level.is_none());
}

/// Colour frames (`[sensor] color`, default channel gains [0.6, 1.0, 0.45]) on synthesized
/// scans (`synth_row`): RGB frames decoded through their luma (what the stack reader makes
/// of RGB PNGs), and a raw RGGB Bayer mosaic decoded as it is, without demosaicing (white and
/// black normalise every pixel by its own filter's gain). Printed for the table of
/// docs/robustness.md; GCLS keeps at most 0.1 % outliers under both.
#[test]
fn rgb_and_bayer_frames() {
    println!(
        "| stack | frames | valid | kept of agreeing | outliers | RMS (px) | valid > 4 px off |"
    );
    println!("|---|---|---|---|---|---|---|");
    let sets = [
        ("GCLS 8 px, inverses", "[patterns]\ninverse = true"),
        ("GCLS 8 px, no inverses", "[patterns]\ninverse = false"),
        (
            "pure Gray 1 px, no inverses",
            "[patterns]\ngray_only_unit_px = 1\ninverse = false",
        ),
    ];
    let colors = [
        ("gray", ""),
        ("rgb (luma)", "[sensor]\ncolor = \"rgb\""),
        (
            "bayer_rggb (raw mosaic)",
            "[sensor]\ncolor = \"bayer_rggb\"",
        ),
    ];
    let mut failures = Vec::new();
    for (name, patterns) in sets {
        for (color, extra) in colors {
            let c = synth_row(name, patterns, color, extra);
            if name.starts_with("GCLS") && c.outlier_fraction > 1e-3 {
                failures.push(format!("{name}, {color}: {c:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Subsurface scattering (`[material] subsurface = { fraction, radius_mm }`) at four
/// strengths on synthesized scans (`synth_row`): printed for the table of
/// docs/robustness.md. At every strength each stack keeps at least 90 % of the agreeing
/// pixels with at most 0.1 % outliers (docs/robustness.md's target), and puts no more than 0.1 % of its
/// valid pixels more than 4 px off: a stripe whose Gray bits are washed out is left
/// `inconsistent` by the kernel and settled from its neighbours (src/decode/passes/settle.rs), never
/// moved blind.
#[test]
fn subsurface_scattering() {
    println!(
        "| stack | effect | valid | kept of agreeing | outliers | RMS (px) | valid > 4 px off |"
    );
    println!("|---|---|---|---|---|---|---|");
    let sets = [
        ("GCLS 8 px, inverses", "[patterns]\ninverse = true"),
        ("GCLS 8 px, no inverses", "[patterns]\ninverse = false"),
        (
            "pure Gray 1 px, no inverses",
            "[patterns]\ngray_only_unit_px = 1\ninverse = false",
        ),
    ];
    let effects = [
        ("none", ""),
        (
            "subsurface 20 %, σ 0.5 mm",
            "[material]\nsubsurface = { fraction = 0.2, radius_mm = 0.5 }",
        ),
        (
            "subsurface 40 %, σ 1 mm",
            "[material]\nsubsurface = { fraction = 0.4, radius_mm = 1.0 }",
        ),
        (
            "subsurface 50 %, σ 2 mm",
            "[material]\nsubsurface = { fraction = 0.5, radius_mm = 2.0 }",
        ),
        (
            "subsurface 60 %, σ 2 mm",
            "[material]\nsubsurface = { fraction = 0.6, radius_mm = 2.0 }",
        ),
    ];
    let mut failures = Vec::new();
    for (name, patterns) in sets {
        for (effect, extra) in effects {
            let c = synth_row(name, patterns, effect, extra);
            if c.outlier_fraction > 1e-3 || c.kept_fraction < 0.9 {
                failures.push(format!("{name}, {effect}: {c:?}"));
            }
            // No silent errors: a washed-out stripe is masked, not moved (src/decode/mod.rs,
            // "Stripe boundaries").
            if c.off_fraction > 1e-3 {
                failures.push(format!("{name}, {effect}: {c:?}"));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// A V-groove under the crop of `synth_row`: two 12 × 30 mm faces at `angle_deg` from the
/// horizontal meeting along the Y axis at Z = 0, albedo 0.8.
fn groove(angle_deg: f64) -> String {
    let (c, s) = (angle_deg.to_radians().cos(), angle_deg.to_radians().sin());
    let (x, z) = (6.0 * c, 6.0 * s);
    format!(
        "[[mesh]]\npart = \"plane\"\nsize_mm = [12.0, 30.0]\nrotate_deg = [0.0, {a}, 0.0]\n\
         translate_mm = [{x}, 0.0, {z}]\n[[mesh]]\npart = \"plane\"\nsize_mm = [12.0, 30.0]\n\
         rotate_deg = [0.0, {b}, 0.0]\ntranslate_mm = [{nx}, 0.0, {z}]\n",
        a = -angle_deg,
        b = angle_deg,
        nx = -x
    )
}

/// One-bounce interreflection (`[material] interreflection = { samples = 32 }`) in V-grooves
/// of two opening angles (faces 20° and 40° from the horizontal), against the same grooves
/// without it: printed for the table of docs/robustness.md. Every row keeps at least 90 % of
/// the agreeing pixels, with at most 0.1 % outliers and 0.1 % of the valid pixels more than
/// 4 px off.
#[test]
fn interreflection_in_a_groove() {
    println!(
        "| stack | effect | valid | kept of agreeing | outliers | RMS (px) | valid > 4 px off |"
    );
    println!("|---|---|---|---|---|---|---|");
    let sets = [
        ("GCLS 8 px, inverses", "[patterns]\ninverse = true"),
        ("GCLS 8 px, no inverses", "[patterns]\ninverse = false"),
        (
            "pure Gray 1 px, no inverses",
            "[patterns]\ngray_only_unit_px = 1\ninverse = false",
        ),
    ];
    let on = "[material]\ninterreflection = { samples = 32 }";
    let mut failures = Vec::new();
    for (name, patterns) in sets {
        for angle in [20.0, 40.0] {
            let meshes = groove(angle);
            for (effect, extra) in [("none", ""), ("interreflection 32 rays", on)] {
                let effect = format!("groove {angle}°, {effect}");
                let c = synth_row_of(name, patterns, &effect, extra, &meshes);
                if c.kept_fraction < 0.9 || c.outlier_fraction > 1e-3 || c.off_fraction > 1e-3 {
                    failures.push(format!("{name}, {effect}: {c:?}"));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

/// The neighbourhood jump test (on by default) on smooth planes without a depth edge, from a
/// clean decode to a noisy one (modulation down to 10 %, noise up to 4 LSB): it masks at most
/// 0.1 % of the valid pixels, its thresholds growing with the decode's σ.
#[test]
fn jump_test_leaves_noisy_planes_alone() {
    let set = PatternSet::gcls(projector(), &[Axis::Columns], 8, 2, true).unwrap();
    for (modulation, noise) in [(0.5, 1.0), (0.2, 2.0), (0.1, 4.0)] {
        let (stack, tu, _) = generate(&set, &scene(0.6, modulation, noise));
        let off = DecodeConfig {
            edge_jump_px: 0.0,
            ..Default::default()
        };
        let plain = decode(&stack, &off, None, &mut Timings::default()).unwrap();
        let on = decode(
            &stack,
            &DecodeConfig::default(),
            None,
            &mut Timings::default(),
        )
        .unwrap();
        let valid = plain.mask.iter().filter(|&&m| m == 0).count();
        let masked = (0..plain.mask.len())
            .filter(|&i| plain.mask[i] == 0 && on.mask[i] == 7)
            .count();
        let c = &plain.axis(Axis::Columns).unwrap().coord_px;
        let s = &plain.axis(Axis::Columns).unwrap().sigma_px;
        let far = (0..plain.mask.len())
            .filter(|&i| plain.mask[i] == 0 && on.mask[i] == 7 && (c[i] - tu[i]).abs() > 1.0)
            .count();
        let err: Vec<f32> = (0..plain.mask.len())
            .filter(|&i| plain.mask[i] == 0)
            .map(|i| (c[i] - tu[i]).abs())
            .collect();
        let rms = (err.iter().map(|e| e * e).sum::<f32>() / err.len() as f32).sqrt();
        let sig = (0..plain.mask.len())
            .filter(|&i| plain.mask[i] == 0)
            .map(|i| s[i])
            .sum::<f32>()
            / valid.max(1) as f32;
        println!("modulation {modulation}, noise {noise} LSB: {masked} of {valid} masked, {far} of them > 1 px off; rms {rms}, mean sigma {sig}");
        assert!(valid > 0);
        assert!(
            masked * 1000 <= valid,
            "modulation {modulation}, noise {noise}: {masked} of {valid} valid pixels masked"
        );
    }
}
