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
    let (stack, tu, tv) = generate(set, sc);
    let out = decode(
        &stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    if let Some(ctx) = common::gpu() {
        let g = decode(
            &stack,
            &DecodeConfig::default(),
            Some(ctx),
            &mut Timings::default(),
        )
        .unwrap();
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
    let (out, tu, _, _) = run(&set, &scene(8, 0.3, 1.0));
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
