//! Frame layouts of other tools and the pattern sets real scanners project: each preset of
//! `gcls stack --layout` against an independent transcription of that tool's pattern
//! generator (frame by frame, projector pixel by projector pixel), stacks captured in the
//! tool's order decoded from disk through the CLI, Gray codes whose least significant bits
//! were not projected (the unit inferred from the manifest's frames), Gray codes finer than the
//! line period, and the errors of a layout that does not match the files.

mod common;

use gcls::decode::{decode, DecodeConfig, DecodeOutput, Timings};
use gcls::layout::Layout;
use gcls::pattern::*;
use gcls::stack::{CameraInfo, FrameEntry, Manifest, Stack, MANIFEST_NAME};
use gcls::synthetic::{generate, AnalyticScene};

/// OpenCV's `GrayCodePattern_Impl::generate` (graycodepattern.cpp), transcribed: whether
/// projector pixel (x, y) is lit in pattern image `index` (white and black appended, as in
/// samples/cap_pattern.cpp). The column loop derives each bit from `rem` and `prevRem` and
/// writes the light colour where `flag == 0` into image `2 nc − 2k − 2`, its complement into
/// the next.
fn opencv_lit(width: u32, height: u32, index: usize, x: u32, y: u32) -> bool {
    let nc = (width as f64).log2().ceil() as usize;
    let nr = (height as f64).log2().ceil() as usize;
    if index == 2 * nc + 2 * nr {
        return true; // white
    }
    if index == 2 * nc + 2 * nr + 1 {
        return false; // black
    }
    let flag_of = |j: u32, k: usize| {
        let mut num = j;
        let mut prev_rem = j % 2;
        let mut flag = 0;
        for _ in 0..=k {
            num /= 2;
            let rem = num % 2;
            flag = (rem != prev_rem) as u32;
            prev_rem = rem;
        }
        flag
    };
    if index < 2 * nc {
        let k = nc - 1 - index / 2;
        let light = flag_of(x, k) == 0;
        if index % 2 == 0 {
            light
        } else {
            !light
        }
    } else {
        let r = index - 2 * nc;
        let k = nr - 1 - r / 2;
        let light = flag_of(y, k) == 0;
        if r % 2 == 0 {
            light
        } else {
            !light
        }
    }
}

/// SLStudio's `EncoderGrayCode` (src/codec/CodecGrayCode.cpp), transcribed: on, off, then
/// `Nhorz` column patterns `get_bit(binaryToGray(j), NbitsHorz − p)` and `Nvert` row patterns.
fn slstudio_lit(width: u32, height: u32, index: usize, x: u32, y: u32) -> bool {
    let (nhorz, nvert) = (10usize, 6usize);
    let nbits_h = (width as f32).log2().ceil() as i32;
    let nbits_v = (height as f32).log2().ceil() as i32;
    let get_bit = |d: u32, n: i32| (d >> (n - 1)) & 1 == 1;
    match index {
        0 => true,
        1 => false,
        i if i < 2 + nhorz => get_bit(x ^ (x >> 1), nbits_h - (i - 2) as i32),
        i => {
            assert!(i < 2 + nhorz + nvert);
            get_bit(y ^ (y >> 1), nbits_v - (i - 2 - nhorz) as i32)
        }
    }
}

/// 3DUNDERWORLD's `GrayCode::generateGrayCode` (src/lib/GrayCode/GrayCode.cpp), transcribed:
/// image 0 white, image 1 black (left at zero), column bit k at `2 nc − 2k` (lit where the
/// bit is set) and its complement at `2 nc − 2k + 1`, row bit k at `2 nr − 2k + 2 nc`.
fn underworld_lit(width: u32, height: u32, index: usize, x: u32, y: u32) -> bool {
    let nc = (width as f32).log2().ceil() as usize;
    let nr = (height as f32).log2().ceil() as usize;
    let gray = |j: u32, k: usize| ((j ^ (j >> 1)) >> k) & 1 == 1;
    match index {
        0 => true,
        1 => false,
        i if i < 2 + 2 * nc => {
            let k = nc - (i - 2) / 2 - 1;
            let on = gray(x, k);
            if i % 2 == 0 {
                on
            } else {
                !on
            }
        }
        i => {
            let r = i - 2 - 2 * nc;
            let k = nr - r / 2 - 1;
            let on = gray(y, k);
            if i % 2 == 0 {
                on
            } else {
                !on
            }
        }
    }
}

type ToolLit = fn(u32, u32, usize, u32, u32) -> bool;

/// Every frame of `layout`'s order for `projector` equals the tool's own image `i`, at every
/// projector pixel.
fn check_against_tool(layout: Layout, projector: Projector, tool: ToolLit) -> PatternSet {
    let set = layout
        .pattern(projector, &[Axis::Columns, Axis::Rows])
        .unwrap();
    let roles = layout.frames(&set);
    for (i, role) in roles.iter().enumerate() {
        for y in 0..projector.height {
            for x in 0..projector.width {
                assert_eq!(
                    set.is_lit(*role, x, y),
                    tool(projector.width, projector.height, i, x, y),
                    "{}: frame {i} ({}) at projector pixel ({x}, {y})",
                    layout.name(),
                    role.file_stem()
                );
            }
        }
    }
    set
}

#[test]
fn presets_match_each_tools_pattern_generator() {
    // Not powers of two, columns and rows of different lengths.
    let p = Projector {
        width: 1000,
        height: 600,
    };
    let set = check_against_tool(Layout::Opencv, p, opencv_lit);
    assert_eq!(Layout::Opencv.frames(&set).len(), 2 * 10 + 2 * 10 + 2);
    let set = check_against_tool(Layout::Underworld, p, underworld_lit);
    assert_eq!(Layout::Underworld.frames(&set).len(), 2 + 2 * 10 + 2 * 10);
    // SLStudio: an 1824-px projector needs 11 column bits, of which the top 10 are projected;
    // 1140 rows need 11 bits, of which the top 6.
    let p = Projector {
        width: 1824,
        height: 1140,
    };
    let set = check_against_tool(Layout::Slstudio, p, slstudio_lit);
    let cols = set.axis(Axis::Columns).unwrap();
    let rows = set.axis(Axis::Rows).unwrap();
    assert_eq!((cols.gray_bits, cols.gray_lowest_bit), (11, 1));
    assert_eq!((rows.gray_bits, rows.gray_lowest_bit), (11, 5));
    assert_eq!(
        (cols.projected_unit_px(), rows.projected_unit_px()),
        (2, 32)
    );
    assert_eq!(Layout::Slstudio.frames(&set).len(), 2 + 10 + 6);
}

/// Writes `stack`'s frames as PNG files named by `name(i)` in the order `roles` (no manifest).
fn write_in_order(
    dir: &std::path::Path,
    stack: &Stack,
    roles: &[FrameRole],
    name: impl Fn(usize) -> String,
) {
    let cam = stack.manifest.camera;
    for (i, role) in roles.iter().enumerate() {
        let f = stack
            .manifest
            .frames
            .iter()
            .position(|e| e.role == *role)
            .expect("role in stack");
        let gcls::stack::Samples::U8(v) = &stack.frames[f] else {
            panic!("8-bit stack")
        };
        gcls::io::write_png_gray8(&dir.join(name(i)), cam.width, cam.height, v).unwrap();
    }
}

fn scene(camera: CameraInfo, u: [f64; 4], v: [f64; 4], blur: f64, noise: f64) -> AnalyticScene {
    AnalyticScene {
        camera,
        u,
        v,
        black: 0.05,
        white: 0.8,
        blur_px: blur,
        noise_lsb: noise,
        seed: 11,
        shadows: vec![],
    }
}

fn gcls_cli(args: &[&std::ffi::OsStr]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(["--device", "cpu"])
        .args(args)
        .output()
        .unwrap()
}

/// A stack captured in the tool's order, `gcls stack --layout NAME --projector WxH`, decoded
/// from disk: equal to the decode of the same frames in gcls's order, and at every valid
/// pixel within the finest projected stripe of the truth.
fn captured_in_tool_order(layout: Layout, projector: Projector, name: fn(usize) -> String) {
    let set = layout
        .pattern(projector, &[Axis::Columns, Axis::Rows])
        .unwrap();
    let cam = CameraInfo {
        width: 48,
        height: 24,
        bit_depth: 8,
    };
    // Each camera pixel sees about 5.3 projector columns and 7.1 rows, slightly rotated.
    let sc = scene(cam, [3.0, 5.3, 0.4, 0.0], [2.0, 0.3, 7.1, 0.0], 0.4, 0.5);
    let (stack, tu, tv) = generate(&set, &sc);
    let d = common::tempdir();
    let dir = d.path().join("scan");
    std::fs::create_dir(&dir).unwrap();
    write_in_order(&dir, &stack, &layout.frames(&set), name);
    let size = format!("{}x{}", projector.width, projector.height);
    let r = gcls_cli(&[
        "stack".as_ref(),
        dir.as_os_str(),
        "--layout".as_ref(),
        layout.name().as_ref(),
        "--projector".as_ref(),
        size.as_ref(),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let read = Stack::read(&dir).unwrap();
    assert_eq!(read.manifest.pattern, set);
    let config = DecodeConfig::default();
    let from_disk = decode(&read, &config, None, &mut Timings::default()).unwrap();
    let in_memory = decode(&stack, &config, None, &mut Timings::default()).unwrap();
    assert_eq!(from_disk.mask, in_memory.mask, "{}: masks", layout.name());
    let valid = from_disk.mask.iter().filter(|&&m| m == 0).count();
    assert!(
        valid * 10 >= from_disk.mask.len() * 8,
        "{}: {valid} of {} pixels valid",
        layout.name(),
        from_disk.mask.len()
    );
    for (truth, axis) in [(&tu, Axis::Columns), (&tv, Axis::Rows)] {
        let unit = set.axis(axis).unwrap().projected_unit_px() as f32;
        let (a, b) = (from_disk.axis(axis).unwrap(), in_memory.axis(axis).unwrap());
        for i in 0..from_disk.mask.len() {
            if from_disk.mask[i] != 0 {
                continue;
            }
            assert_eq!(a.coord_px[i], b.coord_px[i]);
            assert!(
                (a.coord_px[i] - truth[i]).abs() <= unit,
                "{} {:?} pixel {i}: decoded {} truth {} (stripe {unit} px)",
                layout.name(),
                axis,
                a.coord_px[i],
                truth[i]
            );
        }
    }
}

#[test]
fn opencv_capture_decodes_from_disk() {
    // cap_pattern.cpp's names: pattern_cam1_im1.png … (natural order).
    captured_in_tool_order(
        Layout::Opencv,
        Projector {
            width: 300,
            height: 200,
        },
        |i| format!("pattern_cam1_im{}.png", i + 1),
    );
}

#[test]
fn slstudio_capture_decodes_from_disk() {
    captured_in_tool_order(
        Layout::Slstudio,
        Projector {
            width: 1824,
            height: 1140,
        },
        |i| format!("frame_{i}.png"),
    );
}

#[test]
fn underworld_capture_decodes_from_disk() {
    captured_in_tool_order(
        Layout::Underworld,
        Projector {
            width: 300,
            height: 200,
        },
        |i| format!("{:04}.png", i + 1),
    );
}

/// A manifest that lists only Gray bits 10..1 of an 11-bit code, without `gray_lowest_bit`:
/// gcls infers it (unit 2 px) and decodes as if the manifest had said so.
#[test]
fn missing_least_significant_bits_are_inferred_from_the_manifest() {
    let projector = Projector {
        width: 1824,
        height: 8,
    };
    let mut set = PatternSet::gray_only(projector, &[Axis::Columns], 1, false).unwrap();
    assert_eq!(set.axes[0].gray_bits, 11);
    set.axes[0].gray_lowest_bit = 1;
    set.validate().unwrap();
    let cam = CameraInfo {
        width: 64,
        height: 8,
        bit_depth: 8,
    };
    let sc = scene(cam, [100.0, 25.0, 0.0, 0.0], [4.0, 0.0, 0.0, 0.0], 0.5, 0.5);
    let (stack, tu, _) = generate(&set, &sc);
    assert_eq!(stack.manifest.frames.len(), 2 + 10);
    let d = common::tempdir();
    let dir = stack.write(&d.path().join("s")).unwrap();
    // The manifest as another tool would write it: no gray_lowest_bit.
    let path = dir.join(MANIFEST_NAME);
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert!(json["pattern"]["axes"][0].get("gray_lowest_bit").is_some());
    json["pattern"]["axes"][0]
        .as_object_mut()
        .unwrap()
        .remove("gray_lowest_bit");
    std::fs::write(&path, serde_json::to_string(&json).unwrap()).unwrap();
    let (m, _) = Manifest::load(&dir).unwrap();
    assert_eq!(m.pattern.axes[0].gray_lowest_bit, 1);
    assert_eq!(m.pattern, set);
    let read = Stack::read(&dir).unwrap();
    let out = decode(
        &read,
        &DecodeConfig::default(),
        None,
        &mut Timings::default(),
    )
    .unwrap();
    let c = out.axis(Axis::Columns).unwrap();
    let mut valid = 0;
    for i in 0..out.mask.len() {
        if out.mask[i] == 0 {
            valid += 1;
            // Stripes of 2 px: the refined position lies within the stripe of the truth.
            assert!(
                (c.coord_px[i] - tu[i]).abs() <= 2.0,
                "pixel {i}: {} against {}",
                c.coord_px[i],
                tu[i]
            );
            assert_eq!(c.stripe[i], (tu[i] / 2.0).floor() as u32, "pixel {i}");
        }
    }
    assert!(valid * 10 >= out.mask.len() * 8, "{valid} valid");
    // A frame below an explicit gray_lowest_bit is refused, naming it.
    let mut bad = m.clone();
    bad.frames.push(FrameEntry {
        file: "extra.png".into(),
        role: FrameRole::Gray {
            axis: Axis::Columns,
            bit: 0,
            inverse: false,
        },
    });
    let e = bad.validate(&path).unwrap_err().to_string();
    assert!(
        e.contains("extra.png") && e.contains("gray_lowest_bit 1"),
        "{e}"
    );
}

fn fine_set(inverse: bool) -> PatternSet {
    // A full Gray code down to 1 px and a line shift with an 8-px period, 2-px lines.
    let projector = Projector {
        width: 1000,
        height: 600,
    };
    let mut set = PatternSet::gcls(projector, &[Axis::Columns], 8, 2, inverse).unwrap();
    set.axes[0].gray_unit_px = 1;
    set.axes[0].gray_bits = bits_for(projector.width);
    set.validate().unwrap();
    set
}

fn accuracy_valid(out: &DecodeOutput, truth: &[f32]) -> (usize, usize, f64) {
    let c = out.axis(Axis::Columns).unwrap();
    let (mut valid, mut wrong, mut se) = (0, 0, 0.0);
    for i in 0..out.mask.len() {
        if out.mask[i] == 0 {
            valid += 1;
            let e = (c.coord_px[i] - truth[i]) as f64;
            se += e * e;
            if e.abs() > 0.5 {
                wrong += 1;
            }
        }
    }
    (valid, wrong, (se / valid.max(1) as f64).sqrt())
}

/// The common "full Gray code + line shift" layout: Gray bits down to 1 px and an 8-px
/// line period. It validates, decodes as accurately as gcls's own set of the same scene and
/// keeps as many pixels (the finer bits never drop a pixel whose bits are weak), and where a
/// period bit is wrong with full strength the finer bits catch it.
#[test]
fn gray_code_finer_than_the_line_period() {
    for inverse in [true, false] {
        let fine = fine_set(inverse);
        assert_eq!(fine.axes[0].fine_bits(), 3);
        assert_eq!(fine.frames().len(), 2 + 10 * (1 + inverse as usize) + 8);
        let own = PatternSet::gcls(fine.projector, &[Axis::Columns], 8, 2, inverse).unwrap();
        let cam = CameraInfo {
            width: 120,
            height: 16,
            bit_depth: 8,
        };
        // A ramp across 0.9 projector px per camera pixel: every stripe edge is crossed.
        let sc = scene(cam, [13.0, 0.9, 0.37, 0.0], [5.0, 0.0, 1.0, 0.0], 0.5, 1.0);
        let config = DecodeConfig::default();
        let (fs, tu, _) = generate(&fine, &sc);
        let (os, _, _) = generate(&own, &sc);
        let fo = decode(&fs, &config, None, &mut Timings::default()).unwrap();
        let oo = decode(&os, &config, None, &mut Timings::default()).unwrap();
        let (fv, fw, frms) = accuracy_valid(&fo, &tu);
        let (ov, ow, orms) = accuracy_valid(&oo, &tu);
        eprintln!(
            "inverse {inverse}: fine code {fv} valid, {fw} wrong, RMS {frms:.4} px; \
             gcls's own {ov} valid, {ow} wrong, RMS {orms:.4} px"
        );
        assert_eq!(fw, 0, "no period errors with the finer code");
        // Within 1 % of gcls's own set's valid count; RMS within 20 % (the same line shift).
        assert!(fv * 100 >= ov * 99, "{fv} against {ov}");
        assert!(frms <= orms * 1.2 + 1e-3, "{frms} against {orms}");

        // A period bit (the period code's bit 2 = Gray bit 5) reads wrong at full strength in
        // columns 40..80 of the camera: swap its frames (with inverses) or replace the frame by
        // its complement (without).
        let corrupt = |stack: &mut Stack, bit: u32| {
            let m = &stack.manifest;
            let find = |inv: bool| {
                m.frames
                    .iter()
                    .position(|e| {
                        e.role
                            == FrameRole::Gray {
                                axis: Axis::Columns,
                                bit,
                                inverse: inv,
                            }
                    })
                    .unwrap()
            };
            let (p, q) = (find(false), if m.pattern.inverse { find(true) } else { 0 });
            let (wi, bi) = (m.roles().white, m.roles().black);
            let w = m.camera.width as usize;
            let frames = &mut stack.frames;
            let get = |f: &gcls::stack::Samples, i: usize| f.get(i) as u8;
            for i in 0..frames[p].as_bytes().len() {
                if !(40..80).contains(&(i % w)) {
                    continue;
                }
                let (a, b) = if m.pattern.inverse {
                    (get(&frames[q], i), get(&frames[p], i))
                } else {
                    // The complement: white + black − I.
                    let v = get(&frames[wi], i) as i32 + get(&frames[bi], i) as i32
                        - get(&frames[p], i) as i32;
                    (v.clamp(0, 255) as u8, 0)
                };
                if let gcls::stack::Samples::U8(v) = &mut frames[p] {
                    v[i] = a;
                }
                if m.pattern.inverse {
                    if let gcls::stack::Samples::U8(v) = &mut frames[q] {
                        v[i] = b;
                    }
                }
            }
        };
        let (mut fs2, mut os2) = (fs.clone(), os.clone());
        corrupt(&mut fs2, 5);
        corrupt(&mut os2, 2);
        let fo2 = decode(&fs2, &config, None, &mut Timings::default()).unwrap();
        let oo2 = decode(&os2, &config, None, &mut Timings::default()).unwrap();
        let (_, fw2, _) = accuracy_valid(&fo2, &tu);
        let (_, ow2, _) = accuracy_valid(&oo2, &tu);
        eprintln!("a wrong period bit: {fw2} wrong pixels kept with the finer code, {ow2} without");
        assert!(ow2 > 200, "the corruption makes period errors: {ow2}");
        // The mirror position lies within one fine stripe of the truth in 2 of the 8 fine
        // stripes of a period (the check's tolerance), so about 3/4 are caught.
        assert!(fw2 * 2 <= ow2, "the finer bits catch most: {fw2} of {ow2}");
    }
}

/// Files that do not match the layout: the error names the layout, the expected count and the
/// whole order; nothing is written.
#[test]
fn mismatched_layout_names_the_expected_count_and_order() {
    let d = common::tempdir();
    let dir = d.path();
    for i in 0..5 {
        gcls::io::write_png_gray8(&dir.join(format!("img{i}.png")), 4, 4, &[0u8; 16]).unwrap();
    }
    let r = gcls_cli(&[
        "stack".as_ref(),
        dir.as_os_str(),
        "--layout".as_ref(),
        "opencv".as_ref(),
        "--projector".as_ref(),
        "16x8".as_ref(),
    ]);
    assert!(!r.status.success());
    let e = String::from_utf8_lossy(&r.stderr);
    assert!(
        e.contains("5 image files")
            && e.contains("layout opencv expects 16 frames")
            && e.contains("1 columns_gray3_inv, 2 columns_gray3")
            && e.contains("15 white, 16 black"),
        "{e}"
    );
    assert!(!dir.join(MANIFEST_NAME).exists());
    // The gcls layout without --patterns, and a preset with --patterns, are refused by name.
    let r = gcls_cli(&["stack".as_ref(), dir.as_os_str()]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--patterns"));
    let r = gcls_cli(&[
        "stack".as_ref(),
        dir.as_os_str(),
        "--layout".as_ref(),
        "slstudio".as_ref(),
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--projector"));
}

/// A manifest that misses a frame names it and the expected count and order.
#[test]
fn manifest_missing_a_frame_names_the_order() {
    let set = PatternSet::gray_only(
        Projector {
            width: 16,
            height: 8,
        },
        &[Axis::Columns],
        1,
        true,
    )
    .unwrap();
    let mut m = Manifest::for_pattern(
        &set,
        CameraInfo {
            width: 4,
            height: 4,
            bit_depth: 8,
        },
    );
    m.frames.remove(3);
    let e = m
        .validate(std::path::Path::new("x/stack.json"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("columns_gray3_inv") && e.contains("10 frames, 9 listed"),
        "{e}"
    );
}
