//! Decode: GPU against its CPU twin on many random stacks and on stacks read from disk, in
//! bands; mask reasons on hand-made pixels; the CLI's outputs.
//!
//! Tolerances (decode kernel): masks and stripe indices exact; coordinates within 1e-3 px.
//! f32 `sqrt`/`exp`/`log`/`sin` differ between the GPU and the CPU by an ulp or so (the kernel
//! avoids them where it can: its atan2 is a polynomial both sides share); a pixel whose
//! coordinate lands within 1e-3 px of a branch point of the boundary rule (a period's wrap or a
//! quarter) may legitimately go either way. Such pixels are counted and must stay below 0.1 %.

mod common;

use gcls::decode::{decode, DecodeConfig, DecodeOutput, Timings};
use gcls::pattern::*;
use gcls::stack::{CameraInfo, Manifest, Samples, Stack};
use gcls::synthetic::{generate, AnalyticScene};

use common::Lcg;

const COORD_TOLERANCE_PX: f32 = 1e-3;
/// AVX2 against portable CPU lanes: same operations, last-bit differences only.
const LANES_TOLERANCE_PX: f32 = 1e-4;

fn random_case(seed: u64) -> Stack {
    let mut r = Lcg(seed * 7919 + 13);
    let axes = r.pick(&[
        &[Axis::Columns][..],
        &[Axis::Rows],
        &[Axis::Columns, Axis::Rows],
    ]);
    let projector = Projector {
        width: r.pick(&[640, 1000, 1920]),
        height: r.pick(&[480, 333, 1080]),
    };
    let (period, width) = r.pick(&[(8, 1), (8, 2), (8, 4), (6, 2), (12, 3), (16, 5)]);
    let inverse = r.next() < 0.7;
    let set = if r.next() < 0.15 {
        PatternSet::gray_only(projector, axes, r.pick(&[1, 4]), inverse).unwrap()
    } else {
        PatternSet::gcls(projector, axes, period, width, inverse).unwrap()
    };
    let bit_depth = r.pick(&[8, 8, 12, 16]);
    let scene = AnalyticScene {
        camera: CameraInfo {
            width: 61 + (r.next() * 40.0) as u32,
            height: 17 + (r.next() * 20.0) as u32,
            bit_depth,
        },
        u: [
            r.next() * 50.0,
            0.3 + r.next() * 3.0,
            r.next() * 0.5,
            r.next() * 1e-3,
        ],
        v: [
            r.next() * 50.0,
            r.next() * 0.5,
            0.3 + r.next() * 3.0,
            r.next() * 1e-3,
        ],
        black: 0.02 + r.next() * 0.2,
        white: 0.3 + r.next() * 0.75,
        blur_px: r.next() * 1.5,
        noise_lsb: r.next() * 3.0 * (1u64 << (bit_depth - 8)) as f64,
        seed,
        shadows: vec![[r.next() * 60.0, r.next() * 20.0, r.next() * 8.0]],
    };
    let (mut stack, _, _) = generate(&set, &scene);
    if seed % 5 == 0 {
        // Pure noise in some frames: exercises every mask reason and branch.
        for f in stack.frames.iter_mut().skip(2).step_by(3) {
            match f {
                Samples::U8(v) => v.iter_mut().for_each(|p| *p = (r.next() * 256.0) as u8),
                Samples::U16(v) => v
                    .iter_mut()
                    .for_each(|p| *p = (r.next() * ((1u64 << bit_depth) as f64)) as u16),
            }
        }
    }
    stack
}

/// Compares two decodes: returns the number of pixels excused as branch points.
fn compare(a: &DecodeOutput, b: &DecodeOutput, m: &Manifest, what: &str) -> usize {
    let n = a.mask.len();
    let mut excused = vec![false; n];
    for (ma, code) in a.axes.iter().zip(&m.pattern.axes) {
        if !code.has_line_shift() {
            continue;
        }
        let p = code.line_period_px as f32;
        for i in 0..n {
            for c in [ma.coord_px[i], b.axis(ma.axis).unwrap().coord_px[i]] {
                if c.is_finite() {
                    let r = c.rem_euclid(p);
                    let d = [0.0, 0.25 * p, 0.75 * p, p]
                        .iter()
                        .map(|q| (r - q).abs())
                        .fold(f32::MAX, f32::min);
                    if d < COORD_TOLERANCE_PX {
                        excused[i] = true;
                    }
                }
            }
        }
    }
    for i in 0..n {
        if excused[i] {
            continue;
        }
        assert_eq!(
            a.mask[i],
            b.mask[i],
            "{what}: mask differs at pixel {i} ({}, {})",
            i as u32 % a.width,
            i as u32 / a.width
        );
        assert_eq!(
            a.modulation_lsb[i], b.modulation_lsb[i],
            "{what}: modulation at {i}"
        );
        for (ma, mb) in a.axes.iter().zip(&b.axes) {
            assert_eq!(
                ma.stripe[i], mb.stripe[i],
                "{what}: {:?} stripe differs at pixel {i}",
                ma.axis
            );
            let (x, y) = (ma.coord_px[i], mb.coord_px[i]);
            assert_eq!(x.is_nan(), y.is_nan(), "{what}: NaN mismatch at {i}");
            if x.is_finite() {
                assert!(
                    (x - y).abs() <= COORD_TOLERANCE_PX,
                    "{what}: {:?} coord at pixel {i}: gpu {x} cpu {y}",
                    ma.axis
                );
                assert!(
                    (ma.sigma_px[i] - mb.sigma_px[i]).abs() <= 1e-3 * ma.sigma_px[i].max(1e-3),
                    "{what}: sigma at {i}"
                );
            }
        }
    }
    excused.iter().filter(|&&e| e).count()
}

fn both(stack: &Stack, ctx: &gcls::gpu::GpuContext) -> (DecodeOutput, DecodeOutput) {
    let config = DecodeConfig::default();
    let gpu = decode(stack, &config, Some(ctx), &mut Timings::default()).unwrap();
    let cpu = decode(stack, &config, None, &mut Timings::default()).unwrap();
    (gpu, cpu)
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_on_many_random_stacks() {
    let Some(ctx) = common::gpu() else { return };
    let (mut excused, mut total) = (0, 0);
    let (mut gray_only, mut gray_valid, mut gray_refined) = (0, 0, 0);
    let mut reasons = [0u64; 8];
    let mut wide = 0;
    for seed in 0..60 {
        let stack = random_case(seed);
        wide += (stack.manifest.camera.bit_depth > 8) as usize;
        let (g, c) = both(&stack, ctx);
        excused += compare(&g, &c, &stack.manifest, &format!("random stack {seed}"));
        if !stack.manifest.pattern.axes[0].has_line_shift() {
            gray_only += 1;
            let unit = stack.manifest.pattern.axes[0].gray_unit_px as f32;
            let m = &c.axes[0];
            let valid = c.mask.iter().filter(|&&r| r == 0).count();
            let refined = (0..c.mask.len())
                .filter(|&i| {
                    c.mask[i] == 0
                        && (m.coord_px[i] - (m.stripe[i] as f32 + 0.5) * unit).abs() > 1e-3
                })
                .count();
            eprintln!("random stack {seed}: pure Gray, unit {unit}, {refined} of {valid} valid pixels off the stripe centres");
            gray_refined += refined;
            gray_valid += valid;
        }
        total += stack.pixels();
        for (r, n) in reasons.iter_mut().zip(c.counts()) {
            *r += n;
        }
    }
    assert!(
        excused * 1000 < total,
        "{excused} of {total} pixels at branch points"
    );
    // Both decode kernels ran: 8-bit frames (`DECODE`) and wider ones (`DECODE_16`).
    assert!(
        0 < wide && wide < 60,
        "{wide} of 60 stacks wider than 8 bits"
    );
    // The default config refines pure Gray stripes (most pixels off the stripe centres).
    assert!(gray_only >= 3, "{gray_only} pure Gray stacks");
    assert!(
        2 * gray_refined > gray_valid,
        "{gray_refined} of {gray_valid} pure Gray pixels refined"
    );
    // The random set reaches every mask reason but "saturated" at least once ("mixed" is off
    // by default: tests/robustness.rs compares GPU and CPU with it on).
    for (k, &n) in reasons.iter().enumerate() {
        if k != 2 && k != 7 {
            assert!(n > 0, "mask reason {k} never produced: {reasons:?}");
        }
    }
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_at_other_gray_edge_levels() {
    // Without inverses the Gray bits are read against black + e·contrast and, where e ≠ 0.5,
    // the boundary bits are linearised (`linear_diff`, ln_poly and exp_poly): the same
    // masks and stripes on both twins, coordinates within the kernel tolerance (`compare`).
    let Some(ctx) = common::gpu() else { return };
    let (mut stacks, mut excused, mut total) = (0, 0, 0);
    for seed in 0..60 {
        let stack = random_case(seed);
        if stack.manifest.pattern.inverse {
            continue;
        }
        stacks += 1;
        for e in [0.22, 0.65] {
            let config = DecodeConfig {
                gray_edge_level: Some(e),
                ..DecodeConfig::default()
            };
            let g = decode(&stack, &config, Some(ctx), &mut Timings::default()).unwrap();
            let c = decode(&stack, &config, None, &mut Timings::default()).unwrap();
            excused += compare(
                &g,
                &c,
                &stack.manifest,
                &format!("stack {seed}, edge level {e}"),
            );
            total += stack.pixels();
        }
    }
    assert!(stacks >= 8, "{stacks} stacks without inverses");
    assert!(
        excused * 1000 < total,
        "{excused} of {total} pixels at branch points"
    );
}

#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_matches_cpu_on_a_stack_read_from_disk_and_in_bands() {
    let Some(ctx) = common::gpu() else { return };
    let stack = random_case(3);
    let d = common::tempdir();
    stack.write(&d.path().join("s")).unwrap();
    let read = Stack::read(&d.path().join("s")).unwrap();
    assert_eq!(read.frames, stack.frames, "PNG round trip is lossless");
    let (g, c) = both(&read, ctx);
    compare(&g, &c, &read.manifest, "from disk");
    // Force many bands: the result must not change.
    let mut small = gcls::gpu::GpuContext::open_required().unwrap();
    small.cap_binding_bytes(16 * 1024);
    let mut t = Timings::default();
    let banded = decode(&read, &DecodeConfig::default(), Some(&small), &mut t).unwrap();
    assert!(t.bands > 3, "expected several bands, got {}", t.bands);
    compare(&banded, &c, &read.manifest, "banded");
}

#[test]
fn streamed_decode_equals_in_memory_decode_band_for_band() {
    // Frames read a few rows at a time from disk, decoded band by band, reading overlapping
    // decoding: exactly the in-memory result, on the CPU and on the GPU; also where most
    // pixels are settled from windows that reach across bands.
    for stack in [
        random_case(7),
        washed_out_stack(true, &[Axis::Columns, Axis::Rows]).0,
    ] {
        streamed_equals_in_memory(&stack);
    }
}

fn streamed_equals_in_memory(stack: &Stack) {
    let d = common::tempdir();
    stack.write(&d.path().join("s")).unwrap();
    let config = DecodeConfig::default();
    for gpu in &[None, common::gpu()] {
        let whole = decode(stack, &config, *gpu, &mut Timings::default()).unwrap();
        for rows in [1, 5, 1000] {
            let reader = gcls::stack::BandReader::open(&d.path().join("s")).unwrap();
            let mut t = Timings::default();
            let (m, banded) =
                gcls::decode::decode_bands(reader, rows, &config, *gpu, &mut t, &mut |_, _| {})
                    .unwrap();
            assert_eq!(m, stack.manifest);
            let h = stack.manifest.camera.height;
            assert_eq!(t.bands, h.div_ceil(rows), "bands of {rows} rows");
            assert_same_decode(
                &banded,
                &whole,
                &format!("gpu {} rows {rows}", gpu.is_some()),
            );
        }
    }
}

/// `a` and `b` bit for bit: masks, modulation, stripes, coordinates and σ.
fn assert_same_decode(a: &DecodeOutput, b: &DecodeOutput, what: &str) {
    assert_eq!(a.mask, b.mask, "{what}: mask");
    assert_eq!(a.modulation_lsb, b.modulation_lsb, "{what}: modulation");
    let same = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits());
    for (a, b) in a.axes.iter().zip(&b.axes) {
        assert_eq!(a.stripe, b.stripe, "{what}: stripes");
        assert!(same(&a.coord_px, &b.coord_px), "{what}: coordinates");
        assert!(same(&a.sigma_px, &b.sigma_px), "{what}: sigma");
    }
}

#[test]
fn whole_frames_are_decoded_in_one_band() {
    // JPEG frames are decoded whole when the stack is opened: a streamed decode hands them to
    // the kernel in one band, whatever band height it is asked for, and gives exactly the
    // in-memory decode of the same files, on the CPU and on the GPU.
    let stack = random_case(7);
    let d = common::tempdir();
    let dir = d.path().join("jpg");
    gcls::app::bench::files::write_jpeg_stack(&stack, &dir, 90).unwrap();
    let read = Stack::read(&dir).unwrap();
    let config = DecodeConfig::default();
    for gpu in &[None, common::gpu()] {
        let whole = decode(&read, &config, *gpu, &mut Timings::default()).unwrap();
        let reader = gcls::stack::BandReader::open(&dir).unwrap();
        assert!(reader.frames_whole());
        let mut t = Timings::default();
        let (_, banded) =
            gcls::decode::decode_bands(reader, 5, &config, *gpu, &mut t, &mut |band, row0| {
                assert_eq!((row0, band.manifest.camera), (0, read.manifest.camera));
            })
            .unwrap();
        let what = format!("gpu {}", gpu.is_some());
        assert_eq!(t.bands, 1, "{what}");
        assert_same_decode(&banded, &whole, &what);
    }
    // A PNG stack is streamed in bands of the height asked for.
    stack.write(&d.path().join("png")).unwrap();
    assert!(!gcls::stack::BandReader::open(&d.path().join("png"))
        .unwrap()
        .frames_whole());
}

/// A 4×1-pixel stack built by hand: each pixel shows one mask reason.
#[test]
fn mask_reasons_on_hand_made_pixels() {
    let set = PatternSet::gcls(
        Projector {
            width: 1000,
            height: 10,
        },
        &[Axis::Columns],
        8,
        2,
        true,
    )
    .unwrap();
    assert_eq!(set.stripes(&set.axes[0]), 125);
    let camera = CameraInfo {
        width: 4,
        height: 1,
        bit_depth: 8,
    };
    let manifest = Manifest::for_pattern(&set, camera);
    // Pixel 0: no signal; 1: saturated; 2: gray code of stripe 127 (out of range); 3: bit 4 tied.
    let frames = manifest
        .frames
        .iter()
        .map(|f| {
            let px = |p: usize| -> u8 {
                match (p, f.role) {
                    (0, FrameRole::White) => 60,
                    (0, _) => 55,
                    (1, FrameRole::White) => 255,
                    (_, FrameRole::White) => 220,
                    (_, FrameRole::Black) => 20,
                    (2, FrameRole::Gray { bit, inverse, .. }) => {
                        if (bit == 6) != inverse {
                            200
                        } else {
                            40
                        }
                    }
                    (3, FrameRole::Gray { bit: 4, .. }) => 120,
                    (_, FrameRole::Gray { bit, inverse, .. }) => {
                        if (bit == 0) != inverse {
                            200
                        } else {
                            40
                        }
                    }
                    (_, FrameRole::Line { shift, .. }) => {
                        if shift == 3 {
                            200
                        } else {
                            30
                        }
                    }
                }
            };
            Samples::U8((0..4).map(px).collect())
        })
        .collect();
    let stack = Stack { manifest, frames };
    let out = decode(
        &stack,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    assert_eq!(
        out.mask,
        vec![1, 2, 3, 4],
        "no_signal, saturated, out_of_range, ambiguous_bit"
    );
    assert!(out.axes[0].coord_px.iter().all(|c| c.is_nan()));
    if let Some(ctx) = common::gpu() {
        let g = decode(
            &stack,
            &DecodeConfig::default(),
            Some(ctx),
            &mut Timings::default(),
        )
        .unwrap();
        assert_eq!(g.mask, out.mask);
    }
}

#[test]
fn cli_decode_writes_every_output() {
    let stack = random_case(1);
    let d = common::tempdir();
    stack.write(&d.path().join("s")).unwrap();
    let out = d.path().join("out");
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .arg("decode")
        .arg(d.path().join("s"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for key in [
        "valid_fraction",
        "counts",
        "timings_s",
        "device",
        "thresholds",
    ] {
        assert!(summary.get(key).is_some(), "summary lacks {key}");
    }
    for key in ["read_s", "upload_s", "kernel_s", "readback_s", "write_s"] {
        assert!(summary["timings_s"][key].is_number(), "timings lack {key}");
    }
    let (w, h) = (stack.manifest.camera.width, stack.manifest.camera.height);
    for code in &stack.manifest.pattern.axes {
        let name = code.axis.name();
        for f in [
            format!("{name}_coord.tiff"),
            format!("{name}_coord.npy"),
            format!("{name}_sigma.tiff"),
            format!("{name}_stripe.npy"),
        ] {
            assert!(out.join(&f).exists(), "{f} missing");
        }
        let npy = std::fs::read(out.join(format!("{name}_coord.npy"))).unwrap();
        let arr = npyz::NpyFile::new(&npy[..]).unwrap();
        assert_eq!(arr.shape(), &[h as u64, w as u64]);
        let tiff = image::open(out.join(format!("{name}_coord.tiff")));
        // The image crate reads 32-bit float gray TIFF as Luma32F or refuses; check the header.
        let bytes = std::fs::read(out.join(format!("{name}_coord.tiff"))).unwrap();
        assert!(
            bytes.starts_with(b"II*\0") || bytes.starts_with(b"MM\0*"),
            "not a TIFF"
        );
        let _ = tiff;
    }
    let mask = image::open(out.join("mask.png")).unwrap().to_luma8();
    assert_eq!(mask.dimensions(), (w, h));
    assert!(image::open(out.join("preview.png")).is_ok());
    let counts = summary["counts"].as_object().unwrap();
    let total: u64 = counts.values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(total, (w * h) as u64);
}

#[test]
fn portable_cpu_lanes_match_the_avx2_lanes() {
    // The CPU twin has two lane types (AVX2 + FMA, and portable arrays that `GCLS_CPU_PORTABLE`
    // forces). Masks and stripes must be identical; coordinates and σ may differ in the last
    // bits (measured: ≤ 8e-6 px), within LANES_TOLERANCE_PX. Run as two
    // CLI processes, since the choice is made once per process.
    let d = common::tempdir();
    // Stack 13 is pure Gray code (unit 1): the sub-pixel refinement.
    assert!(!random_case(13).manifest.pattern.axes[0].has_line_shift());
    for seed in [2, 5, 13] {
        let stack = random_case(seed);
        let dir = d.path().join(format!("s{seed}"));
        stack.write(&dir).unwrap();
        let run = |portable: bool| {
            let out = d.path().join(format!("out{seed}{portable}"));
            let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"));
            c.args(["--device", "cpu", "decode"])
                .arg(&dir)
                .arg("-o")
                .arg(&out);
            if portable {
                c.env("GCLS_CPU_PORTABLE", "1");
            } else {
                c.env_remove("GCLS_CPU_PORTABLE");
            }
            let r = c.output().unwrap();
            assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
            out
        };
        let (a, b) = (run(false), run(true));
        let mut files = vec!["mask.png".to_string()];
        for code in &stack.manifest.pattern.axes {
            let name = code.axis.name();
            files.extend([
                format!("{name}_coord.npy"),
                format!("{name}_sigma.npy"),
                format!("{name}_stripe.npy"),
            ]);
        }
        let floats = |p: std::path::PathBuf| -> Vec<f32> {
            let bytes = std::fs::read(p).unwrap();
            npyz::NpyFile::new(&bytes[..]).unwrap().into_vec().unwrap()
        };
        for f in files {
            if f.ends_with("_coord.npy") || f.ends_with("_sigma.npy") {
                let (x, y) = (floats(a.join(&f)), floats(b.join(&f)));
                let worst = x
                    .iter()
                    .zip(&y)
                    .filter(|(p, q)| !(p.is_nan() && q.is_nan()))
                    .map(|(p, q)| (p - q).abs())
                    .fold(0.0f32, f32::max);
                eprintln!("stack {seed}: {f} max |AVX2 - portable| {worst:e}");
                assert!(
                    worst <= LANES_TOLERANCE_PX,
                    "stack {seed}: {f} differs by {worst}"
                );
            } else {
                let (x, y) = (
                    std::fs::read(a.join(&f)).unwrap(),
                    std::fs::read(b.join(&f)).unwrap(),
                );
                assert!(
                    x == y,
                    "stack {seed}: {f} differs between the AVX2 and portable lanes"
                );
            }
        }
    }
}

#[test]
fn cli_gray_edge_blur_flag_reaches_the_kernel() {
    // Stack 13 is pure Gray code (unit 1): by default its coordinates are refined and
    // summary.json records the edge blur; `--gray-edge-blur 0` gives the stripe centres.
    let stack = random_case(13);
    let code = &stack.manifest.pattern.axes[0];
    assert!(!code.has_line_shift());
    let unit = code.gray_unit_px as f32;
    let d = common::tempdir();
    stack.write(&d.path().join("s")).unwrap();
    let run = |extra: &[&str], name: &str| {
        let out = d.path().join(name);
        let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
            .args(["--device", "cpu", "decode"])
            .arg(d.path().join("s"))
            .arg("-o")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap())
                .unwrap();
        let bytes = std::fs::read(out.join(format!("{}_coord.npy", code.axis.name()))).unwrap();
        let coord: Vec<f32> = npyz::NpyFile::new(&bytes[..]).unwrap().into_vec().unwrap();
        let stripe_bytes =
            std::fs::read(out.join(format!("{}_stripe.npy", code.axis.name()))).unwrap();
        let stripe: Vec<u32> = npyz::NpyFile::new(&stripe_bytes[..])
            .unwrap()
            .into_vec()
            .unwrap();
        (
            summary["config"]["gray_edge_blur_px"].as_f64().unwrap(),
            coord,
            stripe,
        )
    };
    let (blur, refined, stripes) = run(&[], "default");
    assert_eq!(blur, 0.5);
    let off_centre = refined
        .iter()
        .zip(&stripes)
        .filter(|(c, &s)| c.is_finite() && (**c - (s as f32 + 0.5) * unit).abs() > 1e-3)
        .count();
    assert!(off_centre > 100, "{off_centre} refined pixels");
    let (blur, centres, stripes) = run(&["--gray-edge-blur", "0"], "off");
    assert_eq!(blur, 0.0);
    for (c, &s) in centres.iter().zip(&stripes) {
        if c.is_finite() {
            assert_eq!(*c, (s as f32 + 0.5) * unit);
        }
    }
}

#[test]
fn summary_median_is_the_sorted_median() {
    // `median_where` (parallel histogram + select) against a full sort, on values with
    // duplicates, negatives, zeros of both signs and a clustered bulk, under a keep mask;
    // 700,003 values span several of its chunks, with runs of equal values across their ends.
    let mut rng = common::Lcg(9);
    for n in [0usize, 1, 2, 3, 10, 1000, 200_001, 700_003] {
        // Half the values repeat the one before, in runs of any length.
        let mut prev = 0.5f32;
        let v: Vec<f32> = (0..n)
            .map(|_| {
                prev = match rng.pick(&[0, 1, 2, 3, 4, 4, 4, 4]) {
                    0 => 0.01 + 1e-6 * (rng.next() * 1000.0).floor() as f32,
                    1 => -(rng.next() as f32) * 5.0,
                    2 => rng.pick(&[0.0f32, -0.0, 1.0]),
                    3 => (rng.next() * 1e6) as f32,
                    _ => prev,
                };
                prev
            })
            .collect();
        let keep: Vec<bool> = (0..n).map(|_| rng.next() < 0.7).collect();
        let mut kept: Vec<f32> = v.iter().zip(&keep).filter(|p| *p.1).map(|p| *p.0).collect();
        kept.sort_by(f32::total_cmp);
        let got = gcls::decode::median_where(&v, |i| keep[i]);
        match kept.get(kept.len() / 2) {
            Some(&m) => assert_eq!(got.to_bits(), m.to_bits(), "n {n}"),
            None => assert!(got.is_nan(), "n {n}"),
        }
    }
}

/// The layouts other tools project (docs/layouts.md): a Gray code finer than the line period
/// (bits down to 1 or 2 px with 8- and 16-px periods), Gray codes whose least significant bits
/// were not projected (SLStudio's), column and row codes of different lengths: GPU == CPU,
/// masks and stripes exact, coordinates within `COORD_TOLERANCE_PX`, also where frames hold
/// pure noise (every mask reason, including the finer bits' inconsistency).
#[test]
fn gpu_matches_cpu_on_other_tools_layouts() {
    let Some(ctx) = common::gpu() else { return };
    let projector = Projector {
        width: 1000,
        height: 600,
    };
    let mut sets = Vec::new();
    for (period, width, unit, inverse) in [(8, 2, 1, true), (8, 1, 2, false), (16, 5, 1, true)] {
        let mut set = PatternSet::gcls(
            projector,
            &[Axis::Columns, Axis::Rows],
            period,
            width,
            inverse,
        )
        .unwrap();
        for a in set.axes.iter_mut() {
            a.gray_unit_px = unit;
            a.gray_bits = bits_for(extent(projector, a.axis).div_ceil(unit));
        }
        set.validate().unwrap();
        sets.push(set);
    }
    // Gray bits finer than the period, with the least significant one not projected.
    let mut set = PatternSet::gcls(projector, &[Axis::Columns], 8, 2, true).unwrap();
    set.axes[0].gray_unit_px = 1;
    set.axes[0].gray_bits = 10;
    set.axes[0].gray_lowest_bit = 1;
    set.validate().unwrap();
    sets.push(set);
    for layout in [gcls::layout::Layout::Slstudio, gcls::layout::Layout::Opencv] {
        sets.push(
            layout
                .pattern(
                    Projector {
                        width: 1824,
                        height: 1140,
                    },
                    &[Axis::Columns, Axis::Rows],
                )
                .unwrap(),
        );
    }
    let mut excused = 0;
    let mut total = 0;
    for (k, set) in sets.iter().enumerate() {
        for noisy in [false, true] {
            let scene = AnalyticScene {
                camera: CameraInfo {
                    width: 77,
                    height: 21,
                    bit_depth: 8,
                },
                u: [17.0, 2.3, 0.4, 1e-3],
                v: [9.0, 0.2, 3.1, 1e-3],
                black: 0.05,
                white: 0.7,
                blur_px: 0.6,
                noise_lsb: 1.5,
                seed: k as u64,
                shadows: vec![[30.0, 10.0, 4.0]],
            };
            let (mut stack, _, _) = generate(set, &scene);
            if noisy {
                let mut r = Lcg(k as u64 + 99);
                for f in stack.frames.iter_mut().skip(2).step_by(3) {
                    if let Samples::U8(v) = f {
                        v.iter_mut().for_each(|p| *p = (r.next() * 256.0) as u8);
                    }
                }
            }
            let (g, c) = both(&stack, ctx);
            excused += compare(
                &g,
                &c,
                &stack.manifest,
                &format!("layout {k} noisy {noisy}"),
            );
            total += g.mask.len();
        }
    }
    assert!(excused * 1000 <= total, "{excused} of {total} excused");
}

#[test]
fn gray_code_read_on_bytes_matches_the_f32_lanes() {
    // With 8-bit samples the CPU twin reads the Gray code on 32 byte lanes (with inverse frames
    // `d = I - I_inv` is exact in bytes; without, per-pixel byte thresholds give the f32 tests
    // against `black + e·contrast`), else in f32 lanes sample by sample. The two readers must
    // give the same outputs bit for bit (masks, stripes, coordinates and σ), on the AVX2 lanes
    // and on the portable ones, at margins on, between and beyond the byte values, and without
    // inverses at Gray edge levels on and off 0.5.
    use gcls::decode::cpu::{decode_view_with, KernelChoice};
    use gcls::decode::params::DecodeParams;
    let projector = Projector {
        width: 1000,
        height: 600,
    };
    let mut sets = Vec::new();
    for inverse in [true, false] {
        sets.push(
            PatternSet::gcls(projector, &[Axis::Columns, Axis::Rows], 8, 2, inverse).unwrap(),
        );
        sets.push(PatternSet::gray_only(projector, &[Axis::Columns], 1, inverse).unwrap());
        // Gray bits finer than the period, the least significant one not projected.
        let mut set = PatternSet::gcls(projector, &[Axis::Columns], 8, 2, inverse).unwrap();
        set.axes[0].gray_unit_px = 1;
        set.axes[0].gray_bits = 10;
        set.axes[0].gray_lowest_bit = 1;
        set.validate().unwrap();
        sets.push(set);
    }
    let mut stacks = Vec::new();
    for (k, set) in sets.iter().enumerate() {
        let scene = AnalyticScene {
            camera: CameraInfo {
                width: 77,
                height: 21,
                bit_depth: 8,
            },
            u: [17.0, 2.3, 0.4, 1e-3],
            v: [9.0, 0.2, 3.1, 1e-3],
            black: 0.05,
            white: 0.7,
            blur_px: 0.6,
            noise_lsb: 1.5,
            seed: k as u64,
            shadows: vec![[30.0, 10.0, 4.0]],
        };
        stacks.push(generate(set, &scene).0);
    }
    stacks.extend(
        (0..40)
            .map(random_case)
            .filter(|s| s.manifest.camera.bit_depth == 8),
    );
    let without = stacks
        .iter()
        .filter(|s| !s.manifest.pattern.inverse)
        .count();
    assert!(
        stacks.len() - without > 6 && without > 6,
        "too few 8-bit stacks: {without} without inverses of {}",
        stacks.len()
    );
    let mut fine = 0;
    for (k, stack) in stacks.iter().enumerate() {
        fine += stack
            .manifest
            .pattern
            .axes
            .iter()
            .filter(|a| a.fine_bits() > 0)
            .count();
        let levels: &[Option<f32>] = if stack.manifest.pattern.inverse {
            &[None]
        } else {
            &[None, Some(0.26), Some(0.7)]
        };
        for (margin, level) in [None, Some(0.0), Some(2.5), Some(3.0), Some(300.0)]
            .into_iter()
            .flat_map(|m| levels.iter().map(move |&e| (m, e)))
        {
            let config = DecodeConfig {
                min_bit_margin_lsb: margin,
                gray_edge_level: level,
                ..Default::default()
            };
            let params = DecodeParams::new(&stack.manifest, &config);
            let mut outs = Vec::new();
            for portable in [false, true] {
                for f32_gray in [false, true] {
                    let mut out = DecodeOutput::empty(&stack.manifest);
                    let choice = KernelChoice {
                        portable,
                        f32_gray,
                        one_register: false,
                    };
                    decode_view_with(&stack.view(), &params, &mut out, 0, choice);
                    outs.push(out);
                }
            }
            for (bytes, f32s) in [(&outs[0], &outs[1]), (&outs[2], &outs[3])] {
                assert_eq!(
                    bytes.mask, f32s.mask,
                    "stack {k}, margin {margin:?}, level {level:?}"
                );
                if margin.is_none() {
                    assert!(bytes.mask.contains(&0), "stack {k}: nothing decoded");
                }
                for (a, b) in bytes.axes.iter().zip(&f32s.axes) {
                    assert_eq!(
                        a.stripe, b.stripe,
                        "stack {k}, margin {margin:?}, {level:?}"
                    );
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&a.coord_px), bits(&b.coord_px), "stack {k}");
                    assert_eq!(bits(&a.sigma_px), bits(&b.sigma_px), "stack {k}");
                }
            }
        }
    }
    assert!(fine > 0, "no stack with Gray bits finer than the period");
}

#[test]
fn the_avx2_lanes_give_the_same_bits_one_register_wide_or_two() {
    // The AVX2 twin runs two registers (16 pixels) a step by default and one (8 pixels) on
    // request; every lane is the same intrinsic on the same values, so every output must be
    // the same bits: masks, stripes, coordinates, σ and modulation. Random stacks of 8, 12 and
    // 16 bits with widths that are no multiple of 16 (partial steps at the end of each chunk),
    // with and without inverses, GCLS and pure Gray, Gray on bytes and in f32 lanes.
    use gcls::decode::cpu::{decode_view_with, KernelChoice};
    use gcls::decode::params::DecodeParams;
    let avx2 = KernelChoice {
        portable: false,
        ..KernelChoice::auto()
    };
    if avx2.lanes() == "portable" {
        // A CPU without AVX2 and FMA runs the portable lanes either way: nothing to compare.
        return;
    }
    let (mut compared, mut decoded) = (0, 0);
    for seed in 0..40 {
        let stack = random_case(seed);
        for config in [
            DecodeConfig::default(),
            DecodeConfig {
                gray_edge_level: Some(0.3),
                ..Default::default()
            },
        ] {
            let params = DecodeParams::new(&stack.manifest, &config);
            for f32_gray in [false, true] {
                let run = |one_register: bool| {
                    let mut out = DecodeOutput::empty(&stack.manifest);
                    let choice = KernelChoice {
                        portable: false,
                        f32_gray,
                        one_register,
                    };
                    decode_view_with(&stack.view(), &params, &mut out, 0, choice);
                    out
                };
                let (one, two) = (run(true), run(false));
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(one.mask, two.mask, "stack {seed}");
                assert_eq!(
                    bits(&one.modulation_lsb),
                    bits(&two.modulation_lsb),
                    "stack {seed}"
                );
                for (a, b) in one.axes.iter().zip(&two.axes) {
                    assert_eq!(a.stripe, b.stripe, "stack {seed}");
                    assert_eq!(bits(&a.coord_px), bits(&b.coord_px), "stack {seed}");
                    assert_eq!(bits(&a.sigma_px), bits(&b.sigma_px), "stack {seed}");
                }
                decoded += one.mask.contains(&0) as usize;
                compared += 1;
            }
        }
    }
    assert_eq!(compared, 160);
    assert!(decoded > 140, "only {decoded} of 160 decodes kept a pixel");
    // Some of these stacks end in a partial step of 16 pixels.
    assert!((0..40).any(|s| random_case(s).pixels() % 16 != 0));
    // The two-register lanes are also compiled for 8 line shifts (the default period): both
    // that kernel and the general one were compared.
    let shifts = |s: u64| {
        let set = &random_case(s).manifest.pattern;
        set.axes.iter().map(|a| a.line_shifts).max().unwrap_or(0)
    };
    assert!((0..40).any(|s| shifts(s) == 8));
    assert!((0..40).any(|s| shifts(s) > 0 && shifts(s) != 8));
}

/// A GCLS 8-px column stack (400-px projector, 160×40 camera, about 1.1 projector px per camera
/// px) whose Gray bits lose contrast as under subsurface scattering: 65 % of the light spread
/// by a Gaussian of σ = 14.5 projector px, which keeps `exp(−2π²σ²/P²)` of a bit of period `P`
/// (the three finest keep 35–58 % of their contrast, bit 3 86 %). At the stripe edges both
/// boundary bits read weak, and the kernel leaves the pixels `inconsistent` for the settling
/// pass. With the true column per pixel.
fn washed_out_stack(inverse: bool, axes: &[Axis]) -> (Stack, Vec<f32>) {
    let set = PatternSet::gcls(
        Projector {
            width: 400,
            height: 100,
        },
        axes,
        8,
        2,
        inverse,
    )
    .unwrap();
    let scene = AnalyticScene {
        camera: CameraInfo {
            width: 160,
            height: 40,
            bit_depth: 8,
        },
        u: [20.0, 1.1, 0.05, 0.0],
        v: [10.0, 0.02, 1.0, 0.0],
        black: 0.05,
        white: 0.8,
        blur_px: 0.5,
        noise_lsb: 1.0,
        seed: 7,
        shadows: vec![],
    };
    let (mut stack, u, _) = generate(&set, &scene);
    let roles = stack.manifest.roles();
    let (white, black) = (
        stack.frames[roles.white].clone(),
        stack.frames[roles.black].clone(),
    );
    let (fraction, sigma) = (0.65f64, 14.5f64);
    let mut washed: Vec<(usize, f64)> = Vec::new();
    for a in axes.iter().map(|a| a.index()) {
        for (bit, &f) in roles.gray[a].iter().enumerate() {
            let period = 16.0 * (1u32 << bit) as f64;
            let mtf = (-2.0 * (std::f64::consts::PI * sigma / period).powi(2)).exp();
            let keep = 1.0 - fraction + fraction * mtf;
            washed.push((f, keep));
            if inverse {
                washed.push((roles.gray_inverse[a][bit], keep));
            }
        }
    }
    for (f, keep) in washed {
        let Samples::U8(v) = &mut stack.frames[f] else {
            unreachable!("8-bit stack")
        };
        for (i, p) in v.iter_mut().enumerate() {
            let mid = 0.5 * (white.get(i) + black.get(i)) as f64;
            *p = (mid + keep * (*p as f64 - mid)).round() as u8;
        }
    }
    (stack, u)
}

/// The kernels leave the same pixels to settle: masks and flagged stripes exact, the flagged
/// pixels' coordinates within `COORD_TOLERANCE_PX`; and the settled decodes of both devices
/// agree the same way.
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_and_cpu_kernels_leave_the_same_pixels_to_settle() {
    use gcls::decode::{params::DecodeParams, passes::settle};
    let Some(ctx) = common::gpu() else { return };
    for (inverse, axes) in [
        (true, &[Axis::Columns][..]),
        (false, &[Axis::Columns]),
        (true, &[Axis::Columns, Axis::Rows]),
    ] {
        let (stack, _) = washed_out_stack(inverse, axes);
        let n = (stack.manifest.camera.width * stack.manifest.camera.height) as usize;
        let config = DecodeConfig::default();
        let what = format!("washed-out stack, inverse {inverse}, axes {axes:?}");
        let gpu =
            gcls::decode::gpu::decode_view(ctx, &stack.view(), &config, &mut Timings::default())
                .unwrap();
        let params = DecodeParams::new(&stack.manifest, &config);
        let mut cpu = DecodeOutput::empty(&stack.manifest);
        gcls::decode::cpu::decode(&stack, &params, &mut cpu, 0);
        let flagged = (0..n)
            .filter(|&i| cpu.axes.iter().any(|m| settle::unsettled(m.stripe[i])))
            .count();
        assert!(
            flagged > n / 5,
            "{what}: only {flagged} of {n} pixels left to settle"
        );
        let excused = compare(&gpu, &cpu, &stack.manifest, &format!("{what}, raw kernels"));
        assert!(excused <= n / 1000, "{what}: {excused} branch-point pixels");
        let (g, c) = both(&stack, ctx);
        let excused = compare(&g, &c, &stack.manifest, &format!("{what}, settled"));
        assert!(
            g.settled_pixels.abs_diff(c.settled_pixels) <= excused as u64,
            "{what}: settled {} on the GPU, {} on the CPU",
            g.settled_pixels,
            c.settled_pixels
        );
        assert!(
            c.settled_pixels as usize > flagged * 9 / 10,
            "{what}: {c:?}",
            c = c.settled_pixels
        );
    }
}

/// Settling on the CPU: the washed-out stack loses about a third of its pixels without it and
/// keeps at least 95 % with it, every settled pixel within 0.1 px of the truth; no flag leaves
/// the decode, and every pixel left `inconsistent` has NaN coordinates.
#[test]
fn settling_recovers_washed_out_stripes_from_the_neighbours() {
    for inverse in [true, false] {
        let (stack, truth) = washed_out_stack(inverse, &[Axis::Columns]);
        let n = truth.len();
        let off = DecodeConfig {
            settle_radius_px: 0,
            ..Default::default()
        };
        let raw = decode(&stack, &off, None, &mut Timings::default()).unwrap();
        let out = decode(
            &stack,
            &DecodeConfig::default(),
            None,
            &mut Timings::default(),
        )
        .unwrap();
        let valid = |o: &DecodeOutput| o.mask.iter().filter(|&&m| m == 0).count();
        let what = format!("inverse {inverse}");
        assert_eq!(raw.settled_pixels, 0);
        assert!(
            valid(&raw) < n * 8 / 10,
            "{what}: {} valid unsettled",
            valid(&raw)
        );
        assert!(
            valid(&out) >= n * 95 / 100,
            "{what}: {} of {n} valid",
            valid(&out)
        );
        assert_eq!(
            valid(&out) - valid(&raw),
            out.settled_pixels as usize,
            "{what}"
        );
        let (ma, mb) = (&raw.axes[0], &out.axes[0]);
        let mut off_px = [0usize; 2];
        for i in 0..n {
            assert!(
                !gcls::decode::passes::settle::unsettled(ma.stripe[i]),
                "{what}: flag left at {i}"
            );
            assert!(
                !gcls::decode::passes::settle::unsettled(mb.stripe[i]),
                "{what}: flag left at {i}"
            );
            for (k, o) in [&raw, &out].into_iter().enumerate() {
                let m = &o.axes[0];
                if o.mask[i] == 0 {
                    off_px[k] += ((m.coord_px[i] - truth[i]).abs() > 4.0) as usize;
                    assert_eq!(
                        m.stripe[i],
                        (m.coord_px[i] / 8.0).floor() as u32,
                        "{what}: {i}"
                    );
                } else if o.mask[i] == gcls::decode::MaskReason::Inconsistent as u8 {
                    assert!(
                        m.coord_px[i].is_nan() && m.sigma_px[i].is_nan(),
                        "{what}: {i}"
                    );
                }
            }
            if raw.mask[i] != 0 && out.mask[i] == 0 {
                let e = (mb.coord_px[i] - truth[i]).abs();
                assert!(e < 0.1, "{what}: settled pixel {i} is {e} px off");
            }
        }
        // The kernel's own stripe errors (valid before settling) are not the pass's to undo;
        // it adds none.
        assert_eq!(off_px[0], off_px[1], "{what}: pixels more than 4 px off");
        println!(
            "{what}: valid {:.1} % without settling, {:.1} % with; valid more than 4 px off: {:.2} %",
            100.0 * valid(&raw) as f64 / n as f64,
            100.0 * valid(&out) as f64 / n as f64,
            100.0 * off_px[1] as f64 / valid(&out) as f64
        );
    }
}

/// The settling pass on hand-made kernel outputs: a plane of valid pixels decides a flagged
/// pixel whose Gray stripe is one off; a line-shift error (no candidate near the plane), a
/// window across a depth edge, a pixel masked for another reason and a radius of 0 do not
/// settle, and each leaves NaN coordinates and no flag.
#[test]
fn settling_decides_only_from_a_plane_the_neighbours_agree_on() {
    use gcls::decode::params::{DecodeParams, UNSETTLED_STRIPE};
    use gcls::decode::{passes::settle, MaskReason};
    let set = PatternSet::gcls(
        Projector {
            width: 400,
            height: 100,
        },
        &[Axis::Columns],
        8,
        2,
        true,
    )
    .unwrap();
    let (w, h) = (24u32, 9u32);
    let manifest = Manifest::for_pattern(
        &set,
        CameraInfo {
            width: w,
            height: h,
            bit_depth: 8,
        },
    );
    let truth =
        |x: u32, y: u32| 100.0 + 1.2 * x as f32 + 0.1 * y as f32 + if x >= 16 { 20.0 } else { 0.0 };
    let kernel_output = || {
        let mut out = DecodeOutput::empty(&manifest);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let c = truth(x, y);
                out.axes[0].coord_px[i] = c;
                out.axes[0].sigma_px[i] = 0.01;
                out.axes[0].stripe[i] = (c / 8.0).floor() as u32;
            }
        }
        // (x, y, coordinate offset, mask): Gray stripe one up; a line-shift error of 3 px; a
        // window across the depth edge at x = 16; masked ambiguous with a flag.
        for (x, y, dc, mask) in [
            (6, 4, 8.0, MaskReason::Inconsistent),
            (3, 6, 3.0, MaskReason::Inconsistent),
            (15, 4, 0.0, MaskReason::Inconsistent),
            (9, 1, 8.0, MaskReason::AmbiguousBit),
        ] {
            let i = (y * w + x) as usize;
            let c = truth(x, y) + dc;
            out.axes[0].coord_px[i] = c;
            out.axes[0].stripe[i] = (c / 8.0).floor() as u32 | UNSETTLED_STRIPE;
            out.mask[i] = mask as u8;
        }
        out
    };
    let at = |x: u32, y: u32| (y * w + x) as usize;
    let config = DecodeConfig::default();
    let params = DecodeParams::new(&manifest, &config);
    let mut out = kernel_output();
    assert_eq!(settle::settle(&mut out, &params, &config), 1);
    assert_eq!(out.settled_pixels, 1);
    let i = at(6, 4);
    assert_eq!(out.mask[i], 0);
    assert!((out.axes[0].coord_px[i] - truth(6, 4)).abs() < 1e-4);
    assert_eq!(out.axes[0].stripe[i], (truth(6, 4) / 8.0).floor() as u32);
    for (x, y, mask) in [
        (3, 6, MaskReason::Inconsistent),
        (15, 4, MaskReason::Inconsistent),
        (9, 1, MaskReason::AmbiguousBit),
    ] {
        let i = at(x, y);
        assert_eq!(out.mask[i], mask as u8, "({x}, {y})");
        assert!(out.axes[0].coord_px[i].is_nan(), "({x}, {y})");
        assert!(out.axes[0].sigma_px[i].is_nan(), "({x}, {y})");
    }
    assert!(out.axes[0].stripe.iter().all(|&s| !settle::unsettled(s)));
    // Radius 0: nothing settles, and the flags are still cleared.
    let off = DecodeConfig {
        settle_radius_px: 0,
        ..Default::default()
    };
    let mut out = kernel_output();
    assert_eq!(settle::settle(&mut out, &params, &off), 0);
    assert_eq!(out.mask[at(6, 4)], MaskReason::Inconsistent as u8);
    assert!(out.axes[0].coord_px[at(6, 4)].is_nan());
    assert!(out.axes[0].stripe.iter().all(|&s| !settle::unsettled(s)));
}
