//! Pattern sets: the code is checked exhaustively for several projector sizes (powers of two
//! and not), the GPU renderer is compared exactly with its CPU twin, and `gcls patterns`
//! writes a sequence whose round trip is tested.

mod common;

use gcls::pattern::*;

fn sizes() -> Vec<Projector> {
    [(1920, 1080), (1024, 768), (1000, 37), (37, 700), (1, 1)]
        .iter()
        .map(|&(width, height)| Projector { width, height })
        .collect()
}

/// Decodes projector pixel `c` along `code.axis` from the rendered roles alone.
fn decode_column(set: &PatternSet, code: &AxisCode, c: u32) -> u32 {
    let (x, y) = if code.axis == Axis::Columns {
        (c, 0)
    } else {
        (0, c)
    };
    let mut gray = 0;
    for bit in 0..code.gray_bits {
        let lit = set.is_lit(
            FrameRole::Gray {
                axis: code.axis,
                bit,
                inverse: false,
            },
            x,
            y,
        );
        if set.inverse {
            assert_ne!(
                lit,
                set.is_lit(
                    FrameRole::Gray {
                        axis: code.axis,
                        bit,
                        inverse: true
                    },
                    x,
                    y
                ),
                "inverse of bit {bit} at {c}"
            );
        }
        gray |= (lit as u32) << bit;
    }
    gray_decode(gray)
}

#[test]
fn gray_code_round_trips_for_every_column_and_row() {
    for projector in sizes() {
        for unit in [1, 8] {
            let set =
                PatternSet::gray_only(projector, &[Axis::Columns, Axis::Rows], unit, true).unwrap();
            for code in &set.axes {
                let extent = extent(projector, code.axis);
                assert!(set.stripes(code) <= 1 << code.gray_bits);
                let mut prev: Option<(u32, u32)> = None;
                for c in 0..extent {
                    let s = decode_column(&set, code, c);
                    assert_eq!(
                        s,
                        c / unit,
                        "{projector:?} {:?} unit {unit} column {c}",
                        code.axis
                    );
                    let g = gray_encode(s);
                    if let Some((ps, pg)) = prev {
                        if s != ps {
                            assert_eq!(s, ps + 1);
                            assert_eq!(
                                (g ^ pg).count_ones(),
                                1,
                                "adjacent stripes {ps},{s} differ in one bit"
                            );
                        }
                    }
                    prev = Some((s, g));
                }
            }
        }
    }
}

#[test]
fn gray_encode_decode_are_inverse() {
    for s in 0..(1 << 16) {
        assert_eq!(gray_decode(gray_encode(s)), s);
        assert_eq!((gray_encode(s) ^ gray_encode(s + 1)).count_ones(), 1);
    }
}

#[test]
fn line_shift_lights_each_column_once_per_period() {
    for projector in sizes() {
        for (period, width) in [(8, 1), (8, 2), (8, 4), (12, 3), (16, 2)] {
            let Ok(set) =
                PatternSet::gcls(projector, &[Axis::Columns, Axis::Rows], period, width, true)
            else {
                continue;
            };
            for code in &set.axes {
                let extent = extent(projector, code.axis);
                for c in 0..extent {
                    let (x, y) = if code.axis == Axis::Columns {
                        (c, 0)
                    } else {
                        (0, c)
                    };
                    let lit: Vec<u32> = (0..code.line_shifts)
                        .filter(|&k| {
                            set.is_lit(
                                FrameRole::Line {
                                    axis: code.axis,
                                    shift: k,
                                },
                                x,
                                y,
                            )
                        })
                        .collect();
                    assert_eq!(
                        lit.len() as u32,
                        width,
                        "column {c} lit in {lit:?} (period {period}, width {width})"
                    );
                    // The first shift that lights c is the one whose line starts at c - j.
                    assert!(lit.contains(&(c % period)));
                }
                // In every frame, each full period holds exactly one line of `width` columns.
                for k in 0..code.line_shifts {
                    for start in (0..extent.saturating_sub(period)).step_by(period as usize) {
                        let n = (start..start + period)
                            .filter(|&c| {
                                let (x, y) = if code.axis == Axis::Columns {
                                    (c, 0)
                                } else {
                                    (0, c)
                                };
                                set.is_lit(
                                    FrameRole::Line {
                                        axis: code.axis,
                                        shift: k,
                                    },
                                    x,
                                    y,
                                )
                            })
                            .count();
                        assert_eq!(n as u32, width);
                    }
                }
            }
        }
    }
}

#[test]
fn default_gcls_sequence_has_expected_frames() {
    let set = PatternSet::gcls(
        Projector {
            width: 1920,
            height: 1080,
        },
        &[Axis::Columns],
        8,
        2,
        true,
    )
    .unwrap();
    let frames = set.frames();
    assert_eq!(
        frames.len(),
        2 + 2 * 8 + 8,
        "white, black, 8 gray bits with inverses, 8 shifts"
    );
    assert_eq!(frames[0], FrameRole::White);
    assert_eq!(
        frames[2],
        FrameRole::Gray {
            axis: Axis::Columns,
            bit: 7,
            inverse: false
        },
        "MSB first"
    );
    assert_eq!(
        frames[3],
        FrameRole::Gray {
            axis: Axis::Columns,
            bit: 7,
            inverse: true
        }
    );
}

#[test]
fn invalid_pattern_parameters_are_refused_with_the_field_named() {
    let p = Projector {
        width: 1920,
        height: 1080,
    };
    let e = PatternSet::gcls(p, &[Axis::Columns], 8, 8, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("line_width_px"), "{e}");
    let e = PatternSet::gcls(p, &[Axis::Columns, Axis::Columns], 8, 2, true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("twice"), "{e}");
    let mut set = PatternSet::gcls(p, &[Axis::Columns], 8, 2, true).unwrap();
    set.axes[0].gray_bits = 7;
    let e = set.validate().unwrap_err().to_string();
    assert!(e.contains("gray_bits") && e.contains("240"), "{e}");
}

/// pattern: integer output, so GPU and CPU must agree exactly (tolerance: none).
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_pattern_matches_cpu_exactly() {
    let Some(ctx) = common::gpu() else { return };
    for projector in [
        Projector {
            width: 1920,
            height: 1080,
        },
        Projector {
            width: 37,
            height: 29,
        },
    ] {
        let set = PatternSet::gcls(projector, &[Axis::Columns, Axis::Rows], 8, 2, true).unwrap();
        for role in set.frames() {
            let gpu = gcls::pattern::gpu::render(ctx, &set, role, 250, 3).unwrap();
            let cpu = gcls::pattern::cpu::render(&set, role, 250, 3);
            assert_eq!(gpu.len(), cpu.len());
            if let Some(i) = gpu.iter().zip(&cpu).position(|(a, b)| a != b) {
                panic!(
                    "{role:?} {projector:?}: first difference at pixel {i}: gpu {} cpu {}",
                    gpu[i], cpu[i]
                );
            }
            // And both follow the reference definition.
            let w = projector.width;
            for (i, &v) in cpu.iter().enumerate().step_by(97) {
                let lit = set.is_lit(role, i as u32 % w, i as u32 / w);
                assert_eq!(v, if lit { 250 } else { 3 });
            }
        }
    }
}

/// Rendering in bands (forced small binding) gives the same image.
#[test]
#[cfg_attr(
    not(gcls_gpu_tests),
    ignore = "no GPU adapter; set GCLS_REQUIRE_GPU=1 to require one"
)]
fn gpu_pattern_in_bands() {
    let Some(_) = common::gpu() else { return };
    let mut ctx = gcls::gpu::GpuContext::open_required().unwrap();
    ctx.cap_binding_bytes(4096);
    let set = PatternSet::gcls(
        Projector {
            width: 300,
            height: 201,
        },
        &[Axis::Rows],
        8,
        2,
        false,
    )
    .unwrap();
    for role in set.frames() {
        assert_eq!(
            gcls::pattern::gpu::render(&ctx, &set, role, 255, 0).unwrap(),
            gcls::pattern::cpu::render(&set, role, 255, 0)
        );
    }
}

#[test]
fn cli_patterns_writes_frames_and_manifest_that_round_trip() {
    let dir = common::tempdir();
    let out = dir.path().join("pat");
    let status = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args([
            "patterns",
            "--projector",
            "200x100",
            "--axes",
            "columns,rows",
            "--period",
            "8",
            "--line-width",
            "2",
            "-o",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let manifest: PatternManifest =
        serde_json::from_str(&std::fs::read_to_string(out.join("patterns.json")).unwrap()).unwrap();
    assert_eq!(manifest.frames.len(), manifest.pattern.frames().len());
    for e in &manifest.frames {
        let img = image::open(out.join(&e.file)).unwrap().to_luma8();
        assert_eq!(img.dimensions(), (200, 100));
        for (x, y, p) in img.enumerate_pixels().step_by(13) {
            assert_eq!(
                p[0] == 255,
                manifest.pattern.is_lit(e.role, x, y),
                "{} at ({x},{y})",
                e.file
            );
        }
    }
    // Decoding the written images recovers every column.
    let code = manifest.pattern.axis(Axis::Columns).unwrap().clone();
    let imgs: Vec<_> = (0..code.gray_bits)
        .map(|b| {
            let f = manifest
                .frames
                .iter()
                .find(|f| {
                    f.role
                        == FrameRole::Gray {
                            axis: Axis::Columns,
                            bit: b,
                            inverse: false,
                        }
                })
                .unwrap();
            image::open(out.join(&f.file)).unwrap().to_luma8()
        })
        .collect();
    for x in 0..200 {
        let g = (0..code.gray_bits).fold(0, |g, b| {
            g | (((imgs[b as usize].get_pixel(x, 50)[0] == 255) as u32) << b)
        });
        assert_eq!(gray_decode(g), x / 8);
    }
}
