//! Calibration that knows geometry: plane heights that the decoded displacements cannot mean
//! are refused naming the plane (a 300-mm or 1e6-mm plane on a rig whose planes lie at 0–30 mm,
//! with four planes and with three), a fit with too few valid pixels is refused even with
//! `--force`, the good plane sets still calibrate without warnings, and a `.gcal` whose plane
//! table overlaps, repeats or invents planes is refused on load although its checksums match.

mod common;

use std::path::{Path, PathBuf};

use gcls::calibrate::{run_with, CalibOptions, Calibration, Header};
use gcls::pattern::{Axis, PatternSet};

/// Writes `dir` as the stack of the small pinhole rig (160×120 px, 300 mm standoff) looking at
/// the plane Z = `h` mm.
fn plane_stack(dir: &Path, h: f64) {
    let rig = gcls::synthetic::PinholeRig::small();
    let set = PatternSet::gcls(rig.projector, &[Axis::Columns], 8, 2, true).unwrap();
    let t = rig.plane(h);
    rig.clean_stack(&set, &t.u, &t.v, 16).write(dir).unwrap();
}

/// A config of the stacks `planes` (directory, height_mm as written in the TOML).
fn config(dir: &Path, planes: &[(&str, &str)]) -> PathBuf {
    let mut text = String::from("axis = \"columns\"\n");
    for (stack, h) in planes {
        text += &format!("[[plane]]\nstack = \"{stack}\"\nheight_mm = {h}\n");
    }
    let p = dir.join("cal.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn scans(root: &Path) {
    for (name, h) in [("h0", 0.0), ("h10", 10.0), ("h20", 20.0), ("h30", 30.0)] {
        plane_stack(&root.join(name), h);
    }
}

#[test]
fn heights_the_displacements_cannot_mean_are_refused() {
    let d = common::tempdir();
    let root = d.path();
    scans(root);
    let out = root.join("c.gcal");
    let strict = CalibOptions::default();
    // The good sets, four planes and three, calibrate without warnings.
    for planes in [
        vec![
            ("h0", "0.0"),
            ("h10", "10.0"),
            ("h20", "20.0"),
            ("h30", "30.0"),
        ],
        vec![("h0", "0.0"), ("h10", "10.0"), ("h20", "20.0")],
    ] {
        let (s, _) = run_with(&config(root, &planes), &out, None, &strict).unwrap();
        assert!(s.warnings.is_empty(), "{planes:?}: {:?}", s.warnings);
        assert!(s.valid_fraction > 0.8, "{planes:?}: {}", s.valid_fraction);
        std::fs::remove_file(&out).unwrap();
    }
    type Case<'a> = (Vec<(&'a str, &'a str)>, &'a [&'a str]);
    let cases: Vec<Case> = vec![
        // The plane at 30 mm written as 300 mm, and as 1e6 mm: the other three planes put it
        // back at 30 mm.
        (
            vec![
                ("h0", "0.0"),
                ("h10", "10.0"),
                ("h20", "20.0"),
                ("h30", "300.0"),
            ],
            &[
                "plane 4",
                "height_mm 300",
                "does not fit the other planes",
                "at 30.0",
            ],
        ),
        (
            vec![
                ("h0", "0.0"),
                ("h10", "10.0"),
                ("h20", "20.0"),
                ("h30", "1e6"),
            ],
            &[
                "plane 4",
                "height_mm 1000000",
                "does not fit the other planes",
                "at 30.0",
            ],
        ),
        // A wrong middle plane.
        (
            vec![
                ("h0", "0.0"),
                ("h10", "100.0"),
                ("h20", "20.0"),
                ("h30", "30.0"),
            ],
            &[
                "plane 2",
                "height_mm 100",
                "does not fit the other planes",
                "at 10.0",
            ],
        ),
        // Three planes fit any heights exactly, but not with the sensor beyond the planes.
        (
            vec![("h0", "0.0"), ("h10", "10.0"), ("h20", "300.0")],
            &[
                "plane 3 at 300 mm",
                "puts the sensor",
                "below the reference",
            ],
        ),
        (
            vec![("h0", "0.0"), ("h10", "10.0"), ("h20", "2000.0")],
            &["plane 3 at 2000 mm", "puts the sensor"],
        ),
    ];
    for (planes, wants) in cases {
        let cfg = config(root, &planes);
        let e = run_with(&cfg, &out, None, &strict).unwrap_err().to_string();
        for want in wants {
            assert!(
                e.contains(want) && e.contains("cal.toml") && e.contains("--force"),
                "{planes:?}: want '{want}' in {e}"
            );
        }
        assert!(!out.exists(), "{planes:?}: output written");
    }
}

#[test]
fn a_fit_with_too_few_valid_pixels_is_refused() {
    let d = common::tempdir();
    let root = d.path();
    scans(root);
    let out = root.join("c.gcal");
    // 1e20 mm overflows the f32 fit wherever that plane decoded: a few valid pixels (where
    // only the other planes did), refused, --force or not.
    let cfg = config(
        root,
        &[
            ("h0", "0.0"),
            ("h10", "10.0"),
            ("h20", "20.0"),
            ("h30", "1e20"),
        ],
    );
    for force in [false, true] {
        let e = run_with(&cfg, &out, None, &CalibOptions { force })
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("cal.toml")
                && e.contains("the fit is valid at ")
                && e.contains(" of 19200 pixels")
                && e.contains("non-finite")
                && e.contains("at least 100 pixels and 50 %"),
            "{e}"
        );
        assert!(!out.exists());
        assert!(!root.join("c.gcal.json").exists());
    }
}

/// FNV-1a 64 as `.gcal` files use it (8-byte words, then the remaining bytes).
fn fnv1a64(data: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf29ce484222325;
    let mut chunks = data.chunks_exact(8);
    for c in &mut chunks {
        h ^= u64::from_le_bytes(c.try_into().unwrap());
        h = h.wrapping_mul(0x100000001b3);
    }
    for &b in chunks.remainder() {
        h ^= b as u64;
        h = h.wrapping_mul(0x100000001b3);
    }
    h
}

/// A `.gcal` from a header and a data section, with both checksums recomputed.
fn rebuild(mut header: Header, data: &[u8]) -> Vec<u8> {
    let end = header
        .planes
        .iter()
        .map(|p| (p.offset + p.bytes).next_multiple_of(8))
        .max()
        .unwrap() as usize;
    header.data_fnv1a64 = format!("{:016x}", fnv1a64(&data[..end]));
    let mut json = serde_json::to_vec_pretty(&header).unwrap();
    while (20 + json.len()) % 8 != 0 {
        json.push(b' ');
    }
    let mut out = gcls::calibrate::MAGIC.to_vec();
    out.extend(gcls::calibrate::VERSION.to_le_bytes());
    out.extend((json.len() as u64).to_le_bytes());
    out.extend(&json);
    out.extend(&data[..end]);
    let sum = fnv1a64(&out);
    out.extend(sum.to_le_bytes());
    out
}

#[test]
fn gcal_plane_tables_are_validated_even_when_the_checksums_match() {
    let (w, h) = (4u32, 3u32);
    let n = (w * h) as usize;
    let cal = Calibration {
        width: w,
        height: h,
        axis: Some(Axis::Columns),
        d_px: vec![100.0; n],
        s_mm: vec![300.0; n],
        code_ref_px: vec![500.0; n],
        residual_mm: vec![0.0; n],
        planes_used: vec![3; n],
        reason: vec![0; n],
        meta: serde_json::json!({}),
        ..Default::default()
    };
    let bytes = cal.to_bytes();
    let hlen = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
    let header: Header = serde_json::from_slice(&bytes[20..20 + hlen]).unwrap();
    let data = bytes[20 + hlen..bytes.len() - 8].to_vec();
    // Rebuilding the untouched header gives a file that reads.
    assert_eq!(rebuild(header.clone(), &data), bytes);
    Calibration::from_bytes(&bytes).unwrap();
    let find = |name: &str| header.planes.iter().position(|p| p.name == name).unwrap();
    // S over d's bytes: heights from d.
    let mut overlap = header.clone();
    overlap.planes[find("S")].offset = overlap.planes[find("d")].offset;
    // An extra plane after the data: a second d, or a plane gcls does not know.
    let extra = |name: &str| {
        let mut hd = header.clone();
        let mut spec = hd.planes[find("d")].clone();
        spec.name = name.into();
        spec.offset = data.len() as u64;
        hd.planes.push(spec);
        let mut dd = data.clone();
        dd.extend(std::iter::repeat_n(0x3f, 4 * n));
        dd.resize(dd.len().next_multiple_of(8), 0);
        (hd, dd)
    };
    let (dup, dup_data) = extra("d");
    let (unknown, unknown_data) = extra("bogus");
    // theta without theta_reason.
    let (lone, lone_data) = extra("theta");
    let cases = [
        (rebuild(overlap, &data), "overlap"),
        (rebuild(dup, &dup_data), "plane d is listed twice"),
        (rebuild(unknown, &unknown_data), "unknown plane \"bogus\""),
        (
            rebuild(lone, &lone_data),
            "theta present without theta_reason",
        ),
    ];
    let d = common::tempdir();
    for (k, (file, want)) in cases.iter().enumerate() {
        let path = d.path().join(format!("t{k}.gcal"));
        std::fs::write(&path, file).unwrap();
        let e = Calibration::read(&path).unwrap_err().to_string();
        assert!(
            e.contains(want) && e.contains(&format!("t{k}.gcal")) && e.contains("header planes"),
            "want '{want}' in {e}"
        );
    }
}
