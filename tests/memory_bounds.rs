//! docs/limits.md's peak-memory formulas for `gcls decode`, `gcls calibrate` and `gcls measure`,
//! checked on the binary through `GCLS_PEAK_RSS_FILE` (src/mem.rs): each run's peak resident
//! set, less that of the same binary failing at once on a missing stack (the base), stays
//! within the formula plus [`SLACK`] for the code and thread stacks a run touches beyond the
//! base. At 1024 × 768 px the image terms are 40–80 MB against a base of about 6 MB.

mod common;

use std::ffi::OsStr;
use std::path::Path;

use gcls::pattern::{Axis, PatternSet};
use gcls::stack::Manifest;
use gcls::synthetic::PinholeRig;

/// What a run may use beyond its formula: the code, thread stacks and allocator arenas it
/// touches beyond the base. At 1024 × 768 a measure run uses 12 MB more than its formula
/// (docs/limits.md), a decode 8 MB less.
const SLACK: u64 = 16 << 20;
const W: u32 = 1024;
const H: u32 = 768;

/// The small rig scaled to `W × H` px (the same field of view).
fn rig() -> PinholeRig {
    let mut r = PinholeRig::small();
    r.camera_focal_px *= W as f64 / r.camera_width as f64;
    r.camera_width = W;
    r.camera_height = H;
    r
}

/// An 8-bit stack of `rig` looking at the plane Z = `h`, with truth/xyz.npy.
fn plane_stack(rig: &PinholeRig, set: &PatternSet, h: f64, dir: &Path) {
    let t = rig.plane(h);
    rig.clean_stack(set, &t.u, &t.v, 8).write(dir).unwrap();
    gcls::io::write_npy_nd(
        &dir.join("xyz.npy"),
        &[rig.camera_height as u64, rig.camera_width as u64, 3],
        &t.xyz,
    )
    .unwrap();
}

fn peak_rss(args: &[&OsStr], scratch: &Path, must_succeed: bool) -> u64 {
    let file = scratch.join("peak-rss.txt");
    let r = std::process::Command::new(env!("CARGO_BIN_EXE_gcls"))
        .args(args)
        .env(gcls::mem::PEAK_RSS_FILE_ENV, &file)
        .stdout(std::process::Stdio::null())
        .output()
        .unwrap();
    assert_eq!(
        r.status.success(),
        must_succeed,
        "gcls {args:?}: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    std::fs::read_to_string(&file)
        .unwrap()
        .trim()
        .parse()
        .unwrap()
}

/// docs/limits.md, calibrate: P planes of A coded axes (K = 4 + 4·A bytes a pixel kept of each
/// decode: code, σ, the other axis' code), X = 1 with XYZ; the largest of decoding the last
/// plane beside the maps of the others, fitting (the XYZ arrays and their X, Y; the CPU twin's
/// 36 bytes a pixel of results, split into the raw fit's 36, and the calibration's 18 + 25·X),
/// and writing (the calibration and its file, `2·G` for a file of G bytes).
fn calibrate_bound(decode_peak: u64, px: u64, planes: u64, axes: u64, xyz: u64, file: u64) -> u64 {
    let k = 4 + 4 * axes;
    [
        decode_peak + planes * k * px,
        px * (planes * k + xyz * 20 * planes + 72 + 18 + 25 * xyz),
        2 * file,
    ]
    .into_iter()
    .max()
    .unwrap()
}

/// docs/limits.md, measure: a stack of A axes, a calibration file of G bytes (X = 1 with
/// exploding vectors), I = 16 + 16·X bytes a pixel of kernel inputs; the largest of reading
/// the file, packing the inputs, decoding beside them and the white frame, the codes out of
/// the decode, the kernel and its unpacked output, and the outputs.
fn measure_bound(decode_peak: u64, px: u64, axes: u64, xyz: u64, file: u64) -> u64 {
    let i = 16 + 16 * xyz;
    [
        file + px * (4 + 8 * xyz),
        px * (13 + 25 * xyz + i),
        decode_peak + px * (i + 4),
        px * (i + 8 + 12 * axes + 10),
        px * (i + 8 + 16 + 5 + 12 * xyz),
        px * (4 + 5 + 12 * xyz + 8 + 2 + 16),
    ]
    .into_iter()
    .max()
    .unwrap()
}

#[cfg(target_os = "linux")]
#[test]
fn decode_calibrate_and_measure_stay_within_their_formulas() {
    let d = common::tempdir();
    let root = d.path();
    let rig = rig();
    let set = PatternSet::gcls(rig.projector, &[Axis::Columns], 8, 2, true).unwrap();
    let heights = [0.0, 10.0, 20.0, 30.0];
    let mut toml = String::from("axis = \"columns\"\n");
    for h in heights {
        let name = format!("h{h:02}");
        plane_stack(&rig, &set, h, &root.join(&name));
        toml += &format!(
            "[[plane]]\nstack = \"{name}\"\nheight_mm = {h:.1}\nxyz = \"{name}/xyz.npy\"\n"
        );
    }
    std::fs::write(root.join("cal.toml"), toml).unwrap();
    let part = root.join("part");
    plane_stack(&rig, &set, 17.5, &part);
    let px = (W * H) as u64;
    let (manifest, _) = Manifest::load(&part).unwrap();
    let decode_peak = manifest.decode_peak_bytes(0).unwrap();

    let missing = root.join("missing");
    let cpu: [&OsStr; 2] = ["--device".as_ref(), "cpu".as_ref()];
    let run = |args: &[&OsStr], ok: bool| {
        let all: Vec<&OsStr> = cpu.iter().copied().chain(args.iter().copied()).collect();
        peak_rss(&all, root, ok)
    };
    let base = run(
        &[
            "decode".as_ref(),
            missing.as_os_str(),
            "-o".as_ref(),
            missing.as_os_str(),
        ],
        false,
    );
    let check = |what: &str, peak: u64, bound: u64| {
        let used = peak.saturating_sub(base);
        eprintln!(
            "{what}: peak {:.1} MB, base {:.1} MB, used {:.1} MB, bound {:.1} MB",
            peak as f64 / 1e6,
            base as f64 / 1e6,
            used as f64 / 1e6,
            bound as f64 / 1e6
        );
        assert!(
            used <= bound + SLACK,
            "{what}: used {used} B (peak {peak}, base {base}), bound {bound} B + slack {SLACK}"
        );
    };

    let dec = root.join("dec");
    let peak = run(
        &[
            "decode".as_ref(),
            part.as_os_str(),
            "-o".as_ref(),
            dec.as_os_str(),
        ],
        true,
    );
    check("decode", peak, decode_peak);

    let cal = root.join("cal.gcal");
    let peak = run(
        &[
            "calibrate".as_ref(),
            root.join("cal.toml").as_os_str(),
            "-o".as_ref(),
            cal.as_os_str(),
        ],
        true,
    );
    let file = std::fs::metadata(&cal).unwrap().len();
    check(
        "calibrate",
        peak,
        calibrate_bound(decode_peak, px, heights.len() as u64, 1, 1, file),
    );

    let m = root.join("m");
    let peak = run(
        &[
            "measure".as_ref(),
            part.as_os_str(),
            "--calib".as_ref(),
            cal.as_os_str(),
            "-o".as_ref(),
            m.as_os_str(),
        ],
        true,
    );
    check("measure", peak, measure_bound(decode_peak, px, 1, 1, file));
}
