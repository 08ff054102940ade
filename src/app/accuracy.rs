//! The accuracy study: synthesize scans with the paper's rig, calibrate from
//! reference planes with their truth XYZ (exploding vectors), measure known parts and compare with
//! their nominal geometry:
//! - (a) flat planes (default 20, 50, 80 mm): height bias (mean of h − H), RMS and standard
//!   deviation per pixel, the standard error of the bias, and the lateral (X, Y) RMS error of the
//!   exploded points against the truth;
//! - (b) a sphere on the reference plane's origin: least-squares sphere fit (algebraic start,
//!   then Gauss–Newton on the geometric distances) of the measured points, radius against nominal,
//!   and the signed point-to-mesh error ([`crate::errormap`]);
//! - (c) the paper's gauge block (slots 32, 24, 14, 6 µm): each slot's depth as the mean height
//!   of the block top beside it (a land of `land_mm` on each side) minus the mean of its floor,
//!   both `margin_mm` away from every edge, against nominal, with the standard error.
//!
//! Every case (nominal rig; strong distortion and camera roll) has its own calibration, every scan
//! its own noise seed. Regions are chosen from the ground truth of the pixel centres (which part
//! and where), intersected with the pixels the measurement kept, and eroded by 2 px so mixed
//! pixels at depth edges, which the decoder does not always mask, stay out of the statistics.

use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use crate::calibrate::{fit_planes, FitPlane};
use crate::decode::{DecodeConfig, Timings};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::measure::params::HeightTimings;
use crate::measure::{measure_codes, HeightInputs, MeasureOutput};
use crate::mesh::GaugeSpec;
use crate::pattern::Axis;
use crate::scene::Scene;
use crate::synth::Rendered;

/// One rig variant of the study.
#[derive(Clone, Debug, Serialize)]
pub struct StudyCase {
    /// Name in the table.
    pub name: String,
    /// Camera radial distortion k1.
    pub k1: f32,
    /// Camera roll about its optical axis (degrees).
    pub roll_deg: f32,
}

/// What the study scans and how.
#[derive(Clone, Debug, Serialize)]
pub struct AccuracyOptions {
    /// Camera size (px): the paper preset's focal length and a centred principal point, so a
    /// smaller size is a centred crop of the 1280×960 camera.
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Samples per pixel along each axis.
    pub supersampling: u32,
    /// Calibration planes (mm), one at 0.
    pub calibration_heights_mm: Vec<f64>,
    /// Flat test planes (mm).
    pub plane_heights_mm: Vec<f64>,
    /// Sphere radius (mm), centred on the origin; `None` skips the sphere.
    pub sphere_radius_mm: Option<f32>,
    /// Icosphere subdivisions (7: 328 k triangles, facets within 0.3 µm of the sphere at 25 mm).
    pub sphere_subdivisions: u32,
    /// Scan the gauge block (default [`GaugeSpec`] on a plane).
    pub gauge: bool,
    /// Rig variants.
    pub cases: Vec<StudyCase>,
    /// Base noise seed; scan k of case c gets `seed + 100·c + k`.
    pub seed: u64,
    /// Distance kept from every edge of a gauge region (mm).
    pub margin_mm: f32,
    /// Width of the top land beside a slot on each side (mm).
    pub land_mm: f32,
    /// Print a line per scan to stderr.
    pub verbose: bool,
    /// Keep each case's calibration (`calibration_<case>.gcal`) and its gauge and sphere stacks
    /// (`gauge_<case>/`, `sphere_<case>/`, with truth) in this directory.
    #[serde(skip)]
    pub save_dir: Option<std::path::PathBuf>,
}

impl AccuracyOptions {
    /// The full study: the paper's 1280×960 rig, planes 0/30/60/90 mm, tests at 20/50/80 mm, a
    /// 25 mm sphere, the gauge; nominal, and k1 = −0.2 with a 5° roll.
    pub fn paper() -> Self {
        AccuracyOptions {
            width: 1280,
            height: 960,
            supersampling: 1,
            calibration_heights_mm: vec![0.0, 30.0, 60.0, 90.0],
            plane_heights_mm: vec![20.0, 50.0, 80.0],
            sphere_radius_mm: Some(25.0),
            sphere_subdivisions: 7,
            gauge: true,
            cases: vec![
                StudyCase {
                    name: "nominal".into(),
                    k1: 0.0,
                    roll_deg: 0.0,
                },
                StudyCase {
                    name: "k1 -0.2, roll 5 deg".into(),
                    k1: -0.2,
                    roll_deg: 5.0,
                },
            ],
            seed: 1000,
            margin_mm: 1.5,
            land_mm: 4.0,
            verbose: false,
            save_dir: None,
        }
    }

    /// The cheap configuration of tests/accuracy.rs: a centred 320×240 crop of the paper camera
    /// (53 × 40 mm field: the gauge's two middle slots, 24 and 14 µm, are in view), planes
    /// 0/45/90 mm, one test plane at 50 mm, a 12 mm sphere (6 subdivisions). The distorted case
    /// uses k1 = −3, which gives the crop's corner (r = 0.067) about the fractional radial
    /// displacement that k1 = −0.2 gives the full frame's corner (r = 0.27): k1·r² ≈ −1.4 %.
    pub fn quick() -> Self {
        let mut o = AccuracyOptions::paper();
        o.width = 320;
        o.height = 240;
        o.calibration_heights_mm = vec![0.0, 45.0, 90.0];
        o.plane_heights_mm = vec![50.0];
        o.sphere_radius_mm = Some(12.0);
        o.sphere_subdivisions = 6;
        o.cases[1] = StudyCase {
            name: "k1 -3 (crop), roll 5 deg".into(),
            k1: -3.0,
            roll_deg: 5.0,
        };
        o
    }

    /// The study `gcls accuracy` flags name: [`AccuracyOptions::quick`] with `quick` (camera
    /// and supersampling ignored), else [`AccuracyOptions::paper`] at `camera` (W × H px) and
    /// `supersampling`; `nominal_only` keeps the first case; verbose.
    pub fn from_flags(
        quick: bool,
        camera: (u32, u32),
        supersampling: u32,
        nominal_only: bool,
        seed: u64,
    ) -> Self {
        let mut opts = if quick {
            AccuracyOptions::quick()
        } else {
            let mut o = AccuracyOptions::paper();
            (o.width, o.height) = camera;
            o.supersampling = supersampling;
            o
        };
        if nominal_only {
            opts.cases.truncate(1);
        }
        opts.seed = seed;
        opts.verbose = true;
        opts
    }
}

/// A flat plane's result.
#[derive(Clone, Debug, Serialize)]
pub struct PlaneResult {
    /// The plane's true height H (mm).
    pub nominal_mm: f64,
    /// Mean of h − H (mm).
    pub bias_mm: f64,
    /// Standard deviation of h − H (mm).
    pub std_mm: f64,
    /// RMS of h − H (mm).
    pub rms_mm: f64,
    /// Standard error of the bias, std/√n (mm).
    pub se_mm: f64,
    /// RMS of the lateral error |(X, Y) − truth| of the exploded points (mm).
    pub xy_rms_mm: f64,
    /// Pixels measured on the plane.
    pub pixels: u64,
    /// Fraction of the camera pixels measured.
    pub valid_fraction: f64,
}

/// The sphere's result.
#[derive(Clone, Debug, Serialize)]
pub struct SphereResult {
    /// The sphere's true radius (mm).
    pub nominal_radius_mm: f64,
    /// Radius of the least-squares sphere through the points (mm).
    pub radius_mm: f64,
    /// Fitted minus true radius (mm).
    pub radius_error_mm: f64,
    /// Distance of the fitted centre from the nominal one (mm).
    pub centre_error_mm: f64,
    /// RMS of the geometric fit residuals (mm).
    pub fit_rms_mm: f64,
    /// Signed point-to-mesh error: mean and RMS (mm).
    pub mesh_bias_mm: f64,
    /// RMS of the signed point-to-mesh error (mm).
    pub mesh_rms_mm: f64,
    /// Points on the sphere.
    pub points: u64,
}

/// One gauge slot's result.
#[derive(Clone, Debug, Serialize)]
pub struct SlotResult {
    /// The slot's centre along the gauge's x axis (mm).
    pub centre_x_mm: f64,
    /// The slot's true depth (mm).
    pub nominal_depth_mm: f64,
    /// mean(top lands) − mean(floor) (mm).
    pub depth_mm: f64,
    /// Measured minus true depth (mm).
    pub error_mm: f64,
    /// Standard error of the depth, √(s²_top/n_top + s²_floor/n_floor) (mm).
    pub se_mm: f64,
    /// Mean height of the lands minus the nominal top (mm).
    pub top_bias_mm: f64,
    /// Per-pixel height standard deviation on the floor (mm).
    pub floor_std_mm: f64,
    /// Pixels on the slot's floor.
    pub floor_pixels: u64,
    /// Pixels on the lands beside the slot.
    pub top_pixels: u64,
}

/// The calibration of a case.
#[derive(Clone, Debug, Serialize)]
pub struct CalibrationResult {
    /// Heights of the calibration planes (mm).
    pub heights_mm: Vec<f64>,
    /// Fraction of the camera pixels with a valid calibration.
    pub valid_fraction: f64,
    /// RMS of the per-pixel fit residuals (mm).
    pub residual_rms_mm: f64,
}

/// One case's results.
#[derive(Clone, Debug, Serialize)]
pub struct CaseReport {
    /// The case (rig and part) scanned.
    pub case: StudyCase,
    /// Its calibration.
    pub calibration: CalibrationResult,
    /// The flat test planes.
    pub planes: Vec<PlaneResult>,
    /// The sphere, where the case has one.
    pub sphere: Option<SphereResult>,
    /// Slots in view (with enough pixels on the floor and the lands).
    pub slots: Vec<SlotResult>,
    /// Wall-clock time of the case (s).
    pub seconds: f64,
}

/// The study's report.
#[derive(Clone, Debug, Serialize)]
pub struct AccuracyReport {
    /// What was scanned and how.
    pub options: AccuracyOptions,
    /// The device that ran the kernels (`gpu` or `cpu`).
    pub device: String,
    /// Every case's results.
    pub cases: Vec<CaseReport>,
    /// Wall-clock time of the whole study (s).
    pub total_s: f64,
}

fn um(v: f64) -> String {
    format!("{:+.2} µm", v * 1e3)
}

/// The Markdown table `gcls accuracy` prints ([`AccuracyReport::table`]).
/// How the study's Markdown table begins, whatever its figures and run time: what tells a
/// table gcls wrote from another file at the `.md` output ([`crate::io::FileKind::Header`]).
pub const TABLE_HEADER: &str = "Accuracy study: paper rig,";

impl std::fmt::Display for AccuracyReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.table())
    }
}

impl AccuracyReport {
    /// The results as a Markdown table.
    pub fn table(&self) -> String {
        let o = &self.options;
        let mut s = format!(
            "{TABLE_HEADER} camera {}x{} px, supersampling {}, 8-bit, calibration planes {:?} mm, {} ({:.0} s)\n\n",
            o.width, o.height, o.supersampling, o.calibration_heights_mm, self.device, self.total_s
        );
        s += "| case | object | nominal | measured | error | noise | pixels |\n";
        s += "|---|---|---|---|---|---|---|\n";
        for c in &self.cases {
            let name = &c.case.name;
            s += &format!(
                "| {name} | calibration | {} planes | {:.1} % valid | | residual RMS {:.2} µm | |\n",
                c.calibration.heights_mm.len(),
                100.0 * c.calibration.valid_fraction,
                c.calibration.residual_rms_mm * 1e3
            );
            for p in &c.planes {
                s += &format!(
                    "| {name} | plane | {:.3} mm | {:.4} mm | bias {} | RMS {:.2} µm, SE {:.3} µm, XY RMS {:.2} µm | {} |\n",
                    p.nominal_mm,
                    p.nominal_mm + p.bias_mm,
                    um(p.bias_mm),
                    p.rms_mm * 1e3,
                    p.se_mm * 1e3,
                    p.xy_rms_mm * 1e3,
                    p.pixels
                );
            }
            if let Some(sp) = &c.sphere {
                s += &format!(
                    "| {name} | sphere radius | {:.3} mm | {:.4} mm | {} | fit RMS {:.2} µm; centre off {:.2} µm; to mesh bias {}, RMS {:.2} µm | {} |\n",
                    sp.nominal_radius_mm,
                    sp.radius_mm,
                    um(sp.radius_error_mm),
                    sp.fit_rms_mm * 1e3,
                    sp.centre_error_mm * 1e3,
                    um(sp.mesh_bias_mm),
                    sp.mesh_rms_mm * 1e3,
                    sp.points
                );
            }
            for g in &c.slots {
                s += &format!(
                    "| {name} | slot at x = {:+.1} mm | {:.1} µm | {:.2} µm | {} | SE {:.3} µm; floor σ {:.2} µm; top bias {} | {} / {} |\n",
                    g.centre_x_mm,
                    g.nominal_depth_mm * 1e3,
                    g.depth_mm * 1e3,
                    um(g.error_mm),
                    g.se_mm * 1e3,
                    g.floor_std_mm * 1e3,
                    um(g.top_bias_mm),
                    g.floor_pixels,
                    g.top_pixels
                );
            }
        }
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Geometry helpers.

/// A least-squares sphere.
#[derive(Clone, Copy, Debug)]
pub struct SphereFit {
    /// Centre (mm).
    pub centre: [f64; 3],
    /// Radius (mm).
    pub radius: f64,
    /// RMS of the geometric residuals |p − c| − r.
    pub rms: f64,
}

/// Solves the n×n system `a x = b` (row-major) by Gaussian elimination with partial pivoting.
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for k in 0..N {
        let p = (k..N).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        if a[p][k].abs() < 1e-300 {
            return None;
        }
        a.swap(k, p);
        b.swap(k, p);
        for i in k + 1..N {
            let f = a[i][k] / a[k][k];
            for j in k..N {
                a[i][j] -= f * a[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0f64; N];
    for k in (0..N).rev() {
        let s: f64 = (k + 1..N).map(|j| a[k][j] * x[j]).sum();
        x[k] = (b[k] - s) / a[k][k];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Fits a sphere to `points`: the algebraic fit `|p|² = 2 c·p + d` on centred data, then
/// Gauss–Newton on the geometric residuals `|p − c| − r`. `None` for fewer than 4 points or a
/// degenerate set.
pub fn fit_sphere(points: &[[f64; 3]]) -> Option<SphereFit> {
    if points.len() < 4 {
        return None;
    }
    let n = points.len() as f64;
    let mut m = [0f64; 3];
    for p in points {
        for a in 0..3 {
            m[a] += p[a] / n;
        }
    }
    let q: Vec<[f64; 3]> = points
        .iter()
        .map(|p| [p[0] - m[0], p[1] - m[1], p[2] - m[2]])
        .collect();
    let mut ata = [[0f64; 4]; 4];
    let mut atb = [0f64; 4];
    for p in &q {
        let row = [2.0 * p[0], 2.0 * p[1], 2.0 * p[2], 1.0];
        let r = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
        for i in 0..4 {
            for j in 0..4 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * r;
        }
    }
    let s = solve(ata, atb)?;
    let mut c = [s[0], s[1], s[2]];
    let mut r = (s[3] + c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    for _ in 0..20 {
        let mut jtj = [[0f64; 4]; 4];
        let mut jtr = [0f64; 4];
        for p in &q {
            let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-12);
            let res = l - r;
            let j = [-d[0] / l, -d[1] / l, -d[2] / l, -1.0];
            for a in 0..4 {
                for b in 0..4 {
                    jtj[a][b] += j[a] * j[b];
                }
                jtr[a] -= j[a] * res;
            }
        }
        let Some(step) = solve(jtj, jtr) else { break };
        for a in 0..3 {
            c[a] += step[a];
        }
        r += step[3];
        if step.iter().map(|v| v.abs()).fold(0.0, f64::max) < 1e-12 {
            break;
        }
    }
    let ss: f64 = q
        .iter()
        .map(|p| {
            let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
            let e = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() - r;
            e * e
        })
        .sum();
    r.is_finite().then_some(SphereFit {
        centre: [c[0] + m[0], c[1] + m[1], c[2] + m[2]],
        radius: r,
        rms: (ss / n).sqrt(),
    })
}

/// Pixels where `ok` holds on the whole (2r+1)² window around them (false at the border).
pub fn erode(width: u32, height: u32, ok: &[bool], r: u32) -> Vec<bool> {
    let (w, h, r) = (width as i64, height as i64, r as i64);
    (0..(w * h))
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x < r || y < r || x >= w - r || y >= h - r {
                return false;
            }
            (-r..=r).all(|dy| (-r..=r).all(|dx| ok[((y + dy) * w + x + dx) as usize]))
        })
        .collect()
}

/// Mean, standard deviation and count of `v`.
fn mean_std(v: impl Iterator<Item = f64>) -> (f64, f64, u64) {
    let (mut n, mut s, mut s2) = (0u64, 0f64, 0f64);
    for x in v {
        n += 1;
        s += x;
        s2 += x * x;
    }
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let m = s / n as f64;
    (m, (s2 / n as f64 - m * m).max(0.0).sqrt(), n)
}

// ---------------------------------------------------------------------------------------------
// Scans.

struct Scan {
    rendered: Rendered,
    code: Vec<f32>,
}

fn scene_text(o: &AccuracyOptions, case: &StudyCase, seed: u64, meshes: &str) -> String {
    format!(
        r#"seed = {seed}
supersampling = {ss}
[rig]
preset = "paper"
[rig.camera]
width = {w}
height = {h}
[rig.camera.distortion]
k1 = {k1:?}
[rig.camera.pose]
roll_deg = {roll:?}
[sensor]
bit_depth = 8
{meshes}
"#,
        ss = o.supersampling,
        w = o.width,
        h = o.height,
        k1 = case.k1,
        roll = case.roll_deg,
    )
}

fn plane_mesh(z: f64, albedo: f32) -> String {
    format!(
        "[[mesh]]\npart = \"plane\"\nsize_mm = [400.0, 300.0]\ntranslate_mm = [0.0, 0.0, {z:?}]\nalbedo = {albedo:?}\n"
    )
}

fn scan(
    text: &str,
    what: &str,
    verbose: bool,
    gpu: Option<&GpuContext>,
    save: Option<std::path::PathBuf>,
) -> Result<Scan> {
    let t = Instant::now();
    let scene = Scene::parse(text, Path::new("accuracy-study.toml"), Path::new("."))?;
    let rendered = crate::synth::render(&scene, gpu, &mut |_, _| {})?;
    crate::interrupt::check()?;
    if let Some(dir) = save {
        crate::synth::write(&rendered, &scene, &dir)?;
        // The scene beside its stack, so `gcls errormap --mesh` can read the nominal mesh.
        let toml_path = dir.join("scene.toml");
        let text = toml::to_string(&scene.file).map_err(|e| {
            Error::param(
                "scene",
                format!("cannot write {}: {e}", toml_path.display()),
            )
        })?;
        crate::io::write_atomic(&toml_path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())
                .map_err(|e| Error::io(&toml_path, e))
        })?;
    }
    let dec = crate::decode::decode(
        &rendered.stack,
        &DecodeConfig::default(),
        gpu,
        &mut Timings::default(),
    )?;
    let maps = dec
        .axis(Axis::Columns)
        .ok_or_else(|| Error::param("patterns", "the study needs a columns axis"))?;
    let code = (0..dec.mask.len())
        .into_par_iter()
        .map(|i| {
            if dec.mask[i] == 0 {
                maps.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect();
    if verbose {
        crate::progress::say(&format!(
            "  {what}: {:.1} s ({} valid px)",
            t.elapsed().as_secs_f64(),
            dec.counts()[0]
        ));
    }
    crate::interrupt::check()?;
    Ok(Scan { rendered, code })
}

/// Runs the study on `gpu` (or the CPU twins).
pub fn run_study(opts: &AccuracyOptions, gpu: Option<&GpuContext>) -> Result<AccuracyReport> {
    let t_all = Instant::now();
    let heights = &opts.calibration_heights_mm;
    if heights.len() < 3 || heights.iter().filter(|&&h| h == 0.0).count() != 1 {
        return Err(Error::param(
            "calibration_heights_mm",
            "at least 3 planes, exactly one at 0 mm",
        ));
    }
    crate::limits::check_count("--supersampling", opts.supersampling as u64, 1, 8)?;
    crate::limits::check_count("calibration_heights_mm", heights.len() as u64, 3, 16)?;
    // Each calibration scan is kept (its 8-bit frames, truth and code: about 70 bytes per px)
    // until the fit; a test scan and its measurement take about 400 bytes per px more.
    let px = crate::limits::check_pixels("--camera", opts.width, opts.height)?;
    crate::limits::check_items_memory(
        "--camera",
        &format!(
            "the accuracy study at {}x{} px with {} calibration planes",
            opts.width,
            opts.height,
            heights.len()
        ),
        px,
        70 * heights.len() as u64 + 400,
    )?;
    let mut cases = Vec::new();
    let task = crate::progress::Task::new("accuracy study", "cases", opts.cases.len() as u64);
    for (ci, case) in opts.cases.iter().enumerate() {
        task.step(&case.name);
        let t_case = Instant::now();
        let mut seed = opts.seed + 100 * ci as u64;
        let mut next_seed = || {
            seed += 1;
            seed
        };
        if opts.verbose {
            crate::progress::say(&format!("case {}:", case.name));
        }
        let text = |meshes: &str, seed: u64| scene_text(opts, case, seed, meshes);
        // Calibration.
        let cal_scans: Vec<Scan> = heights
            .iter()
            .map(|&h| {
                scan(
                    &text(&plane_mesh(h, 0.6), next_seed()),
                    &format!("calibration plane {h} mm"),
                    opts.verbose,
                    gpu,
                    None,
                )
            })
            .collect::<Result<_>>()?;
        let (w, h) = (opts.width, opts.height);
        let n = (w * h) as usize;
        let xyz: Vec<Vec<f32>> = cal_scans
            .iter()
            .map(|s| s.rendered.truth.xyz.iter().flatten().copied().collect())
            .collect();
        let fit: Vec<FitPlane> = cal_scans
            .iter()
            .zip(heights)
            .zip(&xyz)
            .map(|((s, &hh), x)| FitPlane {
                height_mm: hh as f32,
                code: &s.code,
                xyz: Some(x),
            })
            .collect();
        let ref_plane = heights.iter().position(|&h| h == 0.0).expect("checked");
        let (mut cal, _) = fit_planes(w, h, &fit, ref_plane, gpu)?;
        cal.axis = Some(Axis::Columns);
        if let Some(dir) = &opts.save_dir {
            cal.write(&dir.join(format!("calibration_{ci}.gcal")))?;
        }
        drop(cal_scans);
        let (res, _, _) = mean_std(
            (0..n)
                .filter(|&i| cal.reason[i] == 0)
                .map(|i| (cal.residual_mm[i] as f64).powi(2)),
        );
        let calibration = CalibrationResult {
            heights_mm: heights.clone(),
            valid_fraction: cal.valid_fraction(),
            residual_rms_mm: res.sqrt(),
        };
        let inputs = HeightInputs::new(&cal);
        let measure = |s: &Scan| -> Result<MeasureOutput> {
            measure_codes(w, h, &inputs, &s.code, gpu, &mut HeightTimings::default())
        };

        // (a) Flat planes.
        let mut planes = Vec::new();
        for &ph in &opts.plane_heights_mm {
            let s = scan(
                &text(&plane_mesh(ph, 0.6), next_seed()),
                &format!("plane {ph} mm"),
                opts.verbose,
                gpu,
                None,
            )?;
            let m = measure(&s)?;
            let t = &s.rendered.truth;
            let xyz = m.xyz_mm.as_ref().expect("exploding vectors");
            let sel: Vec<usize> = (0..n)
                .filter(|&i| m.mask[i] == 0 && t.lit(i) && m.height_mm[i].is_finite())
                .collect();
            let (bias, std, count) = mean_std(sel.iter().map(|&i| m.height_mm[i] as f64 - ph));
            let (ms, _, _) = mean_std(sel.iter().map(|&i| (m.height_mm[i] as f64 - ph).powi(2)));
            let (xy, _, _) = mean_std(sel.iter().filter(|&&i| xyz[3 * i].is_finite()).map(|&i| {
                let dx = xyz[3 * i] as f64 - t.xyz[i][0] as f64;
                let dy = xyz[3 * i + 1] as f64 - t.xyz[i][1] as f64;
                dx * dx + dy * dy
            }));
            planes.push(PlaneResult {
                nominal_mm: ph,
                bias_mm: bias,
                std_mm: std,
                rms_mm: ms.sqrt(),
                se_mm: std / (count.max(1) as f64).sqrt(),
                xy_rms_mm: xy.sqrt(),
                pixels: count,
                valid_fraction: count as f64 / n as f64,
            });
        }

        // (b) The sphere.
        let mut sphere = None;
        if let Some(radius) = opts.sphere_radius_mm {
            let meshes = format!(
                "[[mesh]]\npart = \"sphere\"\nradius_mm = {radius:?}\nsubdivisions = {}\nalbedo = 0.8\n",
                opts.sphere_subdivisions
            );
            let sc_text = text(&meshes, next_seed());
            let s = scan(
                &sc_text,
                "sphere",
                opts.verbose,
                gpu,
                opts.save_dir
                    .as_ref()
                    .map(|d| d.join(format!("sphere_{ci}"))),
            )?;
            let m = measure(&s)?;
            let t = &s.rendered.truth;
            let xyz = m.xyz_mm.as_ref().expect("exploding vectors");
            let good: Vec<bool> = (0..n)
                .map(|i| {
                    m.mask[i] == 0
                        && t.lit(i)
                        && xyz[3 * i].is_finite()
                        && xyz[3 * i + 1].is_finite()
                        && t.normal[i][2] >= 0.5
                })
                .collect();
            let inner = erode(w, h, &good, 2);
            let pts: Vec<[f32; 3]> = (0..n)
                .filter(|&i| inner[i])
                .map(|i| [xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]])
                .collect();
            let p64: Vec<[f64; 3]> = pts.iter().map(|p| p.map(f64::from)).collect();
            let f = fit_sphere(&p64).ok_or_else(|| {
                Error::param("sphere", "too few measured sphere points for a fit")
            })?;
            let scene = Scene::parse(&sc_text, Path::new("accuracy-study.toml"), Path::new("."))?;
            let bvh = crate::errormap::distance_bvh(&scene.mesh);
            let e = crate::errormap::ErrorStats::of(&crate::errormap::signed_distances(&bvh, &pts));
            let c = f.centre;
            sphere = Some(SphereResult {
                nominal_radius_mm: radius as f64,
                radius_mm: f.radius,
                radius_error_mm: f.radius - radius as f64,
                centre_error_mm: (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt(),
                fit_rms_mm: f.rms,
                mesh_bias_mm: e.mean_mm,
                mesh_rms_mm: e.rms_mm,
                points: pts.len() as u64,
            });
        }

        // (c) The gauge block.
        let mut slots = Vec::new();
        if opts.gauge {
            let g = GaugeSpec::default();
            let meshes = format!(
                "{}[[mesh]]\npart = \"gauge\"\nalbedo = 0.8\n",
                plane_mesh(0.0, 0.5)
            );
            let s = scan(
                &text(&meshes, next_seed()),
                "gauge",
                opts.verbose,
                gpu,
                opts.save_dir
                    .as_ref()
                    .map(|d| d.join(format!("gauge_{ci}"))),
            )?;
            let m = measure(&s)?;
            let t = &s.rendered.truth;
            let top = g.size_mm[2] as f64;
            let good: Vec<bool> = (0..n)
                .map(|i| {
                    m.mask[i] == 0
                        && t.lit(i)
                        && m.height_mm[i].is_finite()
                        && (t.xyz[i][2] as f64) > top - 1.0
                })
                .collect();
            let inner = erode(w, h, &good, 2);
            let (mg, land) = (opts.margin_mm as f64, opts.land_mm as f64);
            let half_y = g.size_mm[1] as f64 / 2.0 - mg;
            let half_x = g.size_mm[0] as f64 / 2.0 - mg;
            let slot_iv: Vec<(f64, f64)> = g
                .slot_centres_mm
                .iter()
                .zip(&g.slot_widths_mm)
                .map(|(&c, &sw)| (c as f64 - sw as f64 / 2.0, c as f64 + sw as f64 / 2.0))
                .collect();
            // Away (by the margin) from every slot's edges and on the block.
            let on_top_land =
                |x: f64| x.abs() < half_x && slot_iv.iter().all(|&(a, b)| x < a - mg || x > b + mg);
            for (k, &(a, b)) in slot_iv.iter().enumerate() {
                let depth = g.slot_depths_mm[k] as f64;
                let (mut floor, mut lands) = (Vec::new(), Vec::new());
                for i in (0..n).filter(|&i| inner[i]) {
                    let (x, y) = (t.xyz[i][0] as f64, t.xyz[i][1] as f64);
                    if y.abs() >= half_y {
                        continue;
                    }
                    let hm = m.height_mm[i] as f64;
                    if x > a + mg && x < b - mg {
                        floor.push(hm);
                    } else if on_top_land(x)
                        && ((x > a - mg - land && x < a - mg) || (x > b + mg && x < b + mg + land))
                    {
                        lands.push(hm);
                    }
                }
                if floor.len() < 50 || lands.len() < 50 {
                    continue;
                }
                let (mf, sf, nf) = mean_std(floor.iter().copied());
                let (mt, st, nt) = mean_std(lands.iter().copied());
                let d = mt - mf;
                slots.push(SlotResult {
                    centre_x_mm: (a + b) / 2.0,
                    nominal_depth_mm: depth,
                    depth_mm: d,
                    error_mm: d - depth,
                    se_mm: (st * st / nt as f64 + sf * sf / nf as f64).sqrt(),
                    top_bias_mm: mt - top,
                    floor_std_mm: sf,
                    floor_pixels: nf,
                    top_pixels: nt,
                });
            }
        }
        cases.push(CaseReport {
            case: case.clone(),
            calibration,
            planes,
            sphere,
            slots,
            seconds: t_case.elapsed().as_secs_f64(),
        });
    }
    let device = gpu
        .map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
    Ok(AccuracyReport {
        options: opts.clone(),
        device,
        cases,
        total_s: t_all.elapsed().as_secs_f64(),
    })
}
