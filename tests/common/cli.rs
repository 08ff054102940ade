//! Helpers of the tests that drive the release binary: run it, check its exit, find what it
//! left behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs `c` to completion.
pub fn run(c: &mut Command) -> Output {
    c.output().expect("spawn gcls")
}

/// Asserts that the run succeeded, showing its output otherwise.
pub fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "gcls failed: {}\n{}",
        String::from_utf8_lossy(&o.stderr),
        String::from_utf8_lossy(&o.stdout)
    );
}

/// Asserts that the run failed with exit 1 and `needle` in its stderr; returns stderr.
pub fn failed_with(o: &Output, needle: &str) -> String {
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "expected exit 1: {e}");
    assert!(e.contains(needle), "expected {needle:?} in: {e}");
    e
}

/// A plane scene at `z_mm` (mm) for a `w`×`h` (px) crop of the paper's camera.
pub fn scene_text(w: u32, h: u32, z_mm: f64) -> String {
    let f = 371.35 * w as f64 / 160.0;
    format!(
        "seed = 3\nsupersampling = 1\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = {w}\nheight = {h}\nfocal_px = [{f}, {f}]\n[[mesh]]\npart = \"plane\"\nsize_mm = [600.0, 500.0]\ntranslate_mm = [0.0, 0.0, {z_mm}]\n"
    )
}

/// Inputs made once per test binary in a temporary directory.
pub struct Fixture {
    /// Removes the directory when the test binary ends.
    pub _dir: tempfile::TempDir,
    /// The directory.
    pub root: PathBuf,
}

impl Fixture {
    /// The path `p` under the fixture's directory.
    pub fn path(&self, p: &str) -> PathBuf {
        self.root.join(p)
    }
}

/// Writes under `root` the inputs several reliability tests share, with `gcls` making each
/// command: plane stacks `p00`, `p10`, `p20` (0, 10, 20 mm, with XYZ truth), their calibration
/// `cal.toml` → `cal.gcal`, a part stack `part` (a plane at 7 mm) and its measurement `m`, all
/// on a 160×120 crop of the paper's camera.
pub fn plane_scans(root: &Path, gcls: &dyn Fn() -> Command) {
    let mut cfg = String::from("axis = \"columns\"\n");
    for z in [0.0, 10.0, 20.0] {
        let name = format!("p{z:02}");
        let scene = root.join(format!("{name}.toml"));
        std::fs::write(&scene, scene_text(160, 120, z)).unwrap();
        ok(&run(gcls()
            .arg("synth")
            .arg(&scene)
            .arg("-o")
            .arg(root.join(&name))));
        cfg += &format!(
            "[[plane]]\nstack = \"{name}\"\nheight_mm = {z:.1}\nxyz = \"{name}/truth/xyz.npy\"\n"
        );
    }
    std::fs::write(root.join("part.toml"), scene_text(160, 120, 7.0)).unwrap();
    ok(&run(gcls()
        .arg("synth")
        .arg(root.join("part.toml"))
        .arg("-o")
        .arg(root.join("part"))));
    std::fs::write(root.join("cal.toml"), cfg).unwrap();
    ok(&run(gcls()
        .arg("calibrate")
        .arg(root.join("cal.toml"))
        .arg("-o")
        .arg(root.join("cal.gcal"))));
    ok(&run(gcls()
        .arg("measure")
        .arg(root.join("part"))
        .arg("--calib")
        .arg(root.join("cal.gcal"))
        .arg("-o")
        .arg(root.join("m"))));
}

/// Every `.partial` left under `dir` (recursively).
pub fn partials(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in rd.flatten() {
        let p = e.path();
        if p.to_string_lossy().ends_with(".partial") {
            out.push(p.clone());
        }
        if e.file_type().map(|t| t.is_dir()).unwrap_or(false) {
            out.extend(partials(&p));
        }
    }
    out
}
