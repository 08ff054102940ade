//! Decode accuracy on analytically generated stacks with known truth (`gcls::synthetic`: the
//! exact blurred pattern, no renderer involved).

mod common;

use gcls::decode::{decode, DecodeConfig, DecodeOutput, Timings};
use gcls::pattern::*;
use gcls::stack::CameraInfo;
use gcls::synthetic::{generate, AnalyticScene};

fn scene(bit_depth: u32, blur_px: f64, noise_lsb: f64) -> AnalyticScene {
    AnalyticScene {
        camera: CameraInfo {
            width: 400,
            height: 120,
            bit_depth,
        },
        // About 0.61 projector px per camera px, slightly curved, so every phase is sampled.
        u: [13.37, 0.6123, 0.0517, 2e-5],
        v: [7.1, 0.013, 0.7083, 1e-4],
        // 50 % modulation: (white - black) / (white + black) = 0.5.
        black: 0.25,
        white: 0.75,
        blur_px,
        noise_lsb,
        seed: 42,
        shadows: vec![],
    }
}

struct Stats {
    rms: f64,
    max: f64,
    valid: f64,
    gray_errors: usize,
    rms_sigma: f64,
}

fn stats(out: &DecodeOutput, axis: Axis, truth: &[f32]) -> Stats {
    let a = gcls::decode::accuracy(out, axis, truth);
    Stats {
        rms: a.rms_error_px,
        max: a.max_error_px,
        valid: a.valid_fraction,
        gray_errors: a.period_errors as usize,
        rms_sigma: a.rms_sigma_px,
    }
}

fn run(
    set: &PatternSet,
    sc: &AnalyticScene,
) -> (DecodeOutput, Vec<f32>, Vec<f32>, gcls::stack::Stack) {
    run_with(set, sc, &DecodeConfig::default())
}

/// Decodes the analytic stack of `set` in `sc` under `config` on the CPU (and on the GPU, which
/// must give the same RMS error, where there is one).
fn run_with(
    set: &PatternSet,
    sc: &AnalyticScene,
    config: &DecodeConfig,
) -> (DecodeOutput, Vec<f32>, Vec<f32>, gcls::stack::Stack) {
    let (stack, tu, tv) = generate(set, sc);
    let out = decode(&stack, config, None, &mut Timings::default()).unwrap();
    if let Some(ctx) = common::gpu() {
        let g = decode(&stack, config, Some(ctx), &mut Timings::default()).unwrap();
        let sg = stats(
            &g,
            set.axes[0].axis,
            if set.axes[0].axis == Axis::Columns {
                &tu
            } else {
                &tv
            },
        );
        let sc = stats(
            &out,
            set.axes[0].axis,
            if set.axes[0].axis == Axis::Columns {
                &tu
            } else {
                &tv
            },
        );
        assert!(
            (sg.rms - sc.rms).abs() < 1e-4,
            "GPU rms {} vs CPU {}",
            sg.rms,
            sc.rms
        );
    }
    (out, tu, tv, stack)
}

/// The GCLS set of a 1920×1080 projector with period 8 px.
fn full_hd(axes: &[Axis], line_width_px: u32, inverse: bool) -> PatternSet {
    PatternSet::gcls(
        Projector {
            width: 1920,
            height: 1080,
        },
        axes,
        8,
        line_width_px,
        inverse,
    )
    .unwrap()
}

fn thin_lines() -> PatternSet {
    full_hd(&[Axis::Columns], 1, true)
}

/// The plain first-harmonic line-shift estimator, for comparison: v = -arg(X_1) p / 2 pi,
/// error taken modulo the period (so its Gray decoding is not at stake).
fn first_harmonic_rms(stack: &gcls::stack::Stack, truth: &[f32], valid: &[u8]) -> f64 {
    let code = &stack.manifest.pattern.axes[0];
    let roles = stack.manifest.roles();
    let p = code.line_period_px as f64;
    let n = code.line_shifts as usize;
    let (mut se, mut cnt) = (0f64, 0f64);
    for i in 0..truth.len() {
        if valid[i] != 0 {
            continue;
        }
        let (mut re, mut im) = (0f64, 0f64);
        for k in 0..n {
            let s = stack.frames[roles.line[0][k]].get(i) as f64;
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            re += s * a.cos();
            im -= s * a.sin();
        }
        let u = (-im.atan2(re) * p / std::f64::consts::TAU + code.line_width_px as f64 / 2.0)
            .rem_euclid(p);
        let e = (u - truth[i] as f64 + p / 2.0).rem_euclid(p) - p / 2.0;
        se += e * e;
        cnt += 1.0;
    }
    (se / cnt).sqrt()
}

#[test]
fn noise_free_rms_below_5_millipixels() {
    for (width, blur) in [(1, 0.5), (2, 0.5), (4, 0.7), (2, 1.0)] {
        let set = full_hd(&[Axis::Columns], width, true);
        let (out, tu, _, _) = run(&set, &scene(16, blur, 0.0));
        let s = stats(&out, Axis::Columns, &tu);
        eprintln!("noise-free, 16-bit, line width {width}, blur {blur}: rms {:.5} px, max {:.5} px, valid {:.3}", s.rms, s.max, s.valid);
        assert!(
            s.rms <= 0.005,
            "line width {width} blur {blur}: rms {} px",
            s.rms
        );
        assert_eq!(s.gray_errors, 0);
        assert!(s.valid > 0.99);
    }
}

#[test]
fn noisy_thin_lines_beat_the_first_harmonic_and_report_honest_uncertainty() {
    // sigma = 1 LSB at 8 bits, 50 % modulation, projector blur 0.5 px, 1-px lines every 8 px.
    let set = thin_lines();
    let (out, tu, _, stack) = run(&set, &scene(8, 0.5, 1.0));
    let s = stats(&out, Axis::Columns, &tu);
    let fh = first_harmonic_rms(&stack, &tu, &out.mask);
    eprintln!(
        "noisy thin lines: rms {:.4} px (first harmonic {:.4} px), reported sigma rms {:.4} px, max {:.4} px, valid {:.4}",
        s.rms, fh, s.rms_sigma, s.max, s.valid
    );
    assert!(s.rms <= 0.02, "rms {} px", s.rms);
    assert!(
        s.rms < fh,
        "gcls {} px is not better than the first harmonic {} px",
        s.rms,
        fh
    );
    let ratio = s.rms_sigma / s.rms;
    assert!(
        (1.0 / 1.5..=1.5).contains(&ratio),
        "reported/observed uncertainty {ratio}"
    );
    assert_eq!(
        s.gray_errors, 0,
        "Gray-code decoding errors on valid pixels"
    );
    assert!(s.valid > 0.99, "valid {}", s.valid);
}

#[test]
fn ramp_has_no_outliers_at_stripe_boundaries() {
    // A slow ramp crosses every stripe boundary at many sub-pixel phases.
    let set = full_hd(&[Axis::Columns], 2, true);
    let mut sc = scene(8, 0.6, 1.5);
    sc.camera = CameraInfo {
        width: 2000,
        height: 40,
        bit_depth: 8,
    };
    sc.u = [3.0, 0.9, 0.0131, 0.0];
    let (out, tu, _, _) = run(&set, &sc);
    let s = stats(&out, Axis::Columns, &tu);
    eprintln!(
        "ramp: rms {:.4} px, max {:.4} px, valid {:.4}",
        s.rms, s.max, s.valid
    );
    assert!(s.max < 0.15, "outlier of {} px", s.max);
    assert!(s.valid > 0.995, "boundary pixels masked: valid {}", s.valid);
}

#[test]
fn without_inverse_frames_the_midpoint_threshold_works() {
    let set = full_hd(&[Axis::Columns], 2, false);
    let (out, tu, _, _) = run(&set, &scene(8, 0.6, 1.0));
    let s = stats(&out, Axis::Columns, &tu);
    eprintln!("no inverse: rms {:.4} px, valid {:.4}", s.rms, s.valid);
    assert!(s.rms < 0.02 && s.gray_errors == 0 && s.valid > 0.98);
}

#[test]
fn gray_only_stacks_decode_to_integer_columns() {
    let set = PatternSet::gray_only(
        Projector {
            width: 1024,
            height: 768,
        },
        &[Axis::Columns],
        1,
        true,
    )
    .unwrap();
    // With the refinement disabled, the stripe centres of before.
    let config = DecodeConfig {
        gray_edge_blur_px: 0.0,
        ..Default::default()
    };
    let (out, tu, _, _) = run_with(&set, &scene(8, 0.3, 1.0), &config);
    let m = &out.axes[0];
    let mut valid = 0;
    for i in 0..out.mask.len() {
        if out.mask[i] == 0 {
            valid += 1;
            // At an edge (within the blur) either neighbour is a fair answer.
            let near_edge = (tu[i] - tu[i].round()).abs() < 0.3;
            let err = m.stripe[i] as i64 - tu[i].floor() as i64;
            assert!(
                err == 0 || (near_edge && err.abs() == 1),
                "pixel {i}: stripe {} truth {}",
                m.stripe[i],
                tu[i]
            );
            assert_eq!(m.coord_px[i], m.stripe[i] as f32 + 0.5);
            assert_eq!(m.sigma_px[i], 0.288_675_13);
        }
    }
    assert!(valid as f64 > 0.5 * out.mask.len() as f64, "valid {valid}");
}

#[test]
fn rows_and_columns_give_both_maps() {
    let set = full_hd(&[Axis::Columns, Axis::Rows], 2, true);
    let (out, tu, tv, _) = run(&set, &scene(8, 0.6, 1.0));
    for (axis, t) in [(Axis::Columns, &tu), (Axis::Rows, &tv)] {
        let s = stats(&out, axis, t);
        eprintln!("{axis:?}: rms {:.4} px, valid {:.4}", s.rms, s.valid);
        assert!(
            s.rms < 0.02 && s.gray_errors == 0 && s.valid > 0.98,
            "{axis:?}"
        );
    }
}

#[test]
fn twelve_bit_stacks_use_thresholds_relative_to_the_bit_depth() {
    let set = full_hd(&[Axis::Columns], 2, true);
    let (out, tu, _, _) = run(&set, &scene(12, 0.6, 16.0));
    let s = stats(&out, Axis::Columns, &tu);
    eprintln!(
        "12-bit: rms {:.4} px, sigma {:.4}, valid {:.4}",
        s.rms, s.rms_sigma, s.valid
    );
    assert!(s.rms < 0.02 && s.gray_errors == 0 && s.valid > 0.98);
    // Default thresholds scale: 3 % of 4095 for contrast.
    let t = DecodeConfig::default().thresholds(CameraInfo {
        width: 1,
        height: 1,
        bit_depth: 12,
    });
    assert!((t.min_contrast_lsb - 0.03 * 4095.0).abs() < 1e-3);
}

/// A pure Gray-code set of a 1024×768 projector, columns, `unit` px a stripe.
fn gray_set(unit: u32, inverse: bool) -> PatternSet {
    PatternSet::gray_only(
        Projector {
            width: 1024,
            height: 768,
        },
        &[Axis::Columns],
        unit,
        inverse,
    )
    .unwrap()
}

/// A pure Gray decode, refined (`gray_edge_blur_px` = `assumed`) and at the stripe centres
/// (refinement off), of the 8-bit analytic scene (50 % modulation) with projector blur `blur`
/// and noise `noise` LSB: their statistics, the valid pixels whose stripe is not the truth's,
/// and of those the ones more than `near` px from the nearest edge.
struct GrayCase {
    refined: Stats,
    centres: Stats,
    stripe_errors: usize,
    far_stripe_errors: usize,
}

fn gray_case(unit: u32, inverse: bool, blur: f64, noise: f64, assumed: f32, near: f32) -> GrayCase {
    let set = gray_set(unit, inverse);
    let sc = scene(8, blur, noise);
    let config = DecodeConfig {
        gray_edge_blur_px: assumed,
        ..Default::default()
    };
    let (out, tu, _, _) = run_with(&set, &sc, &config);
    let off = DecodeConfig {
        gray_edge_blur_px: 0.0,
        ..Default::default()
    };
    let (plain, _, _, _) = run_with(&set, &sc, &off);
    assert_eq!(out.mask, plain.mask, "the refinement changes no mask");
    assert_eq!(out.axes[0].stripe, plain.axes[0].stripe);
    let u = unit as f32;
    let (mut stripe_errors, mut far_stripe_errors) = (0, 0);
    for i in 0..out.mask.len() {
        if out.mask[i] == 0 && out.axes[0].stripe[i] != (tu[i] / u).floor() as u32 {
            stripe_errors += 1;
            let r = tu[i] / u;
            if (r - r.round()).abs() * u > near {
                far_stripe_errors += 1;
            }
        }
    }
    GrayCase {
        refined: stats(&out, Axis::Columns, &tu),
        centres: stats(&plain, Axis::Columns, &tu),
        stripe_errors,
        far_stripe_errors,
    }
}

#[test]
fn gray_only_refinement_noise_free() {
    // Noise-free 8-bit, projector blur 0.5 px (the default assumed blur), inverse frames.
    // Measured: unit 1: RMS 0.0037 px (max 0.010) against 0.283 px at the stripe centres;
    // unit 4: 0.262 px (max 0.74) against 1.149 px. With unit 4 the middle of a stripe lies
    // farther than ~3 σ_e from both edges, where both boundary bits saturate: it falls back to
    // the centre.
    for (unit, bound, ratio) in [(1, 0.01, 0.05), (4, 0.35, 0.35)] {
        let c = gray_case(unit, true, 0.5, 0.0, 0.5, 0.0);
        eprintln!(
            "gray-only noise-free, unit {unit}: refined rms {:.4} px (max {:.4}, sigma rms {:.4}), centres rms {:.4} px, valid {:.4}",
            c.refined.rms, c.refined.max, c.refined.rms_sigma, c.centres.rms, c.refined.valid
        );
        assert_eq!(c.stripe_errors, 0, "unit {unit}: Gray decoding errors");
        assert!(
            c.refined.valid > 0.97,
            "unit {unit}: valid {}",
            c.refined.valid
        );
        assert!(c.refined.rms < bound, "unit {unit}: rms {}", c.refined.rms);
        assert!(
            c.refined.rms < ratio * c.centres.rms,
            "unit {unit}: rms {} against {} at the centres",
            c.refined.rms,
            c.centres.rms
        );
    }
}

#[test]
fn gray_only_refinement_noisy_reports_honest_uncertainty() {
    // σ = 1 LSB at 8 bits, 50 % modulation, projector blur 0.5 px. Measured: unit 1 RMS
    // 0.0082 px, reported σ RMS 0.0086 px (centres 0.282 px); unit 4 0.394 px, σ 0.486 px
    // (centres 1.148 px); unit 1 without inverse frames 0.0140 px, σ 0.0140 px.
    for (unit, inverse, bound) in [(1, true, 0.015), (4, true, 0.5), (1, false, 0.025)] {
        let c = gray_case(unit, inverse, 0.5, 1.0, 0.5, 0.3);
        eprintln!(
            "gray-only noisy, unit {unit}, inverse {inverse}: refined rms {:.4} px (max {:.4}), reported sigma rms {:.4} px, centres rms {:.4} px, valid {:.4}, stripe errors {} ({} far from an edge)",
            c.refined.rms, c.refined.max, c.refined.rms_sigma, c.centres.rms, c.refined.valid, c.stripe_errors, c.far_stripe_errors
        );
        // Noise may flip a pixel within a few hundredths of a px of an edge to the neighbour.
        assert_eq!(c.far_stripe_errors, 0, "unit {unit}: Gray decoding errors");
        if unit == 1 {
            assert_eq!(c.refined.gray_errors, 0, "unit {unit}: errors over 0.5 px");
        }
        assert!(c.refined.rms < bound, "unit {unit}: rms {}", c.refined.rms);
        let ratio = c.refined.rms_sigma / c.refined.rms;
        assert!(
            (0.5..=2.0).contains(&ratio),
            "unit {unit}: reported/observed uncertainty {ratio}"
        );
    }
}

#[test]
fn gray_only_refinement_with_a_mismatched_blur() {
    // The true projector blur 0.35 or 0.7 px, the assumed one 0.5 px (noise-free, 8-bit).
    // Measured: unit 1: 0.087 px (true 0.35), 0.031 px (0.7); unit 4: 0.508 px, 0.264 px.
    for (unit, bound) in [(1, 0.15), (4, 0.75)] {
        for blur in [0.35, 0.7] {
            let c = gray_case(unit, true, blur, 0.0, 0.5, 0.0);
            eprintln!(
                "gray-only, true blur {blur}, assumed 0.5, unit {unit}: refined rms {:.4} px (max {:.4}), centres rms {:.4} px",
                c.refined.rms, c.refined.max, c.centres.rms
            );
            assert_eq!(c.stripe_errors, 0);
            assert!(
                c.refined.rms < bound,
                "unit {unit} blur {blur}: rms {}",
                c.refined.rms
            );
            assert!(
                c.refined.rms < 0.5 * c.centres.rms,
                "unit {unit} blur {blur}"
            );
        }
    }
}
