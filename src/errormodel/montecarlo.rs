//! The error model for gcls's own sensor, checked by a Monte-Carlo through synthesis (issue
//! items 5–6). This is the only module of the stage that uses the rest of the library
//! (`scene`, `render`, `decode`, `calibrate`, `measure`, `rig`).
//!
//! The sensor (camera and projector, rigidly joined) is calibrated once at its nominal pose
//! from flat planes with their truth XYZ (exploding vectors), then "placed by a robot" N times:
//! every scan moves the whole sensor by the planned setting (a standoff change and a tilt
//! about the world Y axis through the field centre) and by a pose error drawn from the model's
//! σ, applied in the camera frame as in paper 000 (Q' = Trans·Rot_x·Rot_y·Rot_z·Q). Each scan is
//! synthesized, decoded and measured; the measured points (sensor frame) are mapped to the
//! world by the planned pose, as a robot cell does. On the stepped part (`part = "stepped"`):
//! - the step length (the +10 mm step, 20 mm along x), from its edges in the centre image row:
//!   the pixels whose height is above the mid-level count (point sampling at the pixel centre
//!   is exactly the half-covered rule for an edge along the columns), L = X_last − X_first + r;
//! - the step height (its top minus the base top on its right) and the slot depth (the 4 mm
//!   slot: the base top beside it minus its floor), from region means.
//!
//! The prediction for each quantity: lateral quantization with the pixel footprint r from the
//! calibration's exploding vectors (the paper's triangular law on [−r, r]; for a segment of
//! known length, the two-point law the half-covered rule really gives), the depth noise (the
//! decoder's σ propagated through h = L·S/(d + L), over a region mean), and the displacement
//! (the first-order effect of the six pose errors on the quantity, from the truth points of the
//! nominal scan).

use std::path::Path;

use glam::{DMat4, DVec3, DVec4};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::params::PoseSigma;
use super::stats::{self, ChiSquareTest};
use crate::calibrate::{fit_planes, Calibration, FitPlane};
use crate::decode::{DecodeConfig, Timings};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::limits::{check_count, check_items_memory};
use crate::measure::params::HeightTimings;
use crate::measure::{measure_codes, HeightInputs};
use crate::pattern::Axis;
use crate::rig::{Pose, Preset, PAPER_STANDOFF_MM};
use crate::scene::Scene;

/// A planned sensor setting of the sweep: relative to the nominal pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepSetting {
    /// Name in tables.
    pub name: String,
    /// Sensor moved along world Z (mm; negative: closer to the part).
    pub standoff_change_mm: f64,
    /// Sensor tilted about the world Y axis through the field centre at Z = 0 (degrees).
    pub tilt_deg: f64,
}

/// The Monte-Carlo through synthesis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthesisOptions {
    /// Scans per setting (the paper's 50 robot placements).
    pub scans: usize,
    /// Camera size (px) over the paper rig's field (the focal length scales with the width).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Pose σ of every placement (the model's).
    pub pose: PoseSigma,
    /// Shift the part along x by a uniform random fraction of a pixel footprint per scan: the
    /// unknown placement the quantization model assumes.
    pub randomize_phase: bool,
    /// Calibration plane heights (mm), one at 0.
    pub calibration_heights_mm: Vec<f64>,
    /// Tolerances of the likelihood table: step length, step height and slot depth (mm).
    pub tolerance_length_mm: f64,
    /// Tolerance of step height and slot depth (mm).
    pub tolerance_height_mm: f64,
    /// Settings; the first is the one of the P-P, Q-Q, chi-square and KS comparisons.
    pub settings: Vec<SweepSetting>,
    /// Distance of region edges from every feature edge (mm).
    pub margin_mm: f64,
}

impl Default for SynthesisOptions {
    /// 50 scans at 640×480 (0.33 mm per px at Z = 0), the paper's σ (0.03 mm, 0.0003 rad),
    /// planes 0/12.5/25 mm, the nominal setting only.
    fn default() -> Self {
        SynthesisOptions {
            scans: 50,
            width: 640,
            height: 480,
            pose: PoseSigma::paper(),
            randomize_phase: true,
            calibration_heights_mm: vec![0.0, 12.5, 25.0],
            tolerance_length_mm: 0.15,
            tolerance_height_mm: 0.006,
            settings: vec![SweepSetting {
                name: "nominal".into(),
                standoff_change_mm: 0.0,
                tilt_deg: 0.0,
            }],
            margin_mm: 1.5,
        }
    }
}

impl SynthesisOptions {
    /// The CI size: 4 scans at 200×150 (1.06 mm per px).
    pub fn quick() -> Self {
        SynthesisOptions {
            scans: 4,
            width: 200,
            height: 150,
            ..Default::default()
        }
    }

    /// Checks every field; errors name it.
    pub fn validate(&self) -> Result<()> {
        check_count("synthesis.scans", self.scans as u64, 2, MAX_SCANS as u64)?;
        if self.width < 64 || self.height < 48 || self.width > 4096 || self.height > 3072 {
            return Err(Error::param(
                "synthesis.width/height",
                format!(
                    "camera must be within 64x48..4096x3072 px, got {}x{}",
                    self.width, self.height
                ),
            ));
        }
        self.pose.validate()?;
        let h = &self.calibration_heights_mm;
        check_count(
            "synthesis.calibration_heights_mm",
            h.len() as u64,
            3,
            MAX_CALIBRATION_PLANES as u64,
        )?;
        let [lo, hi] = CALIBRATION_HEIGHT_RANGE_MM;
        for (k, &z) in h.iter().enumerate() {
            if !(z.is_finite() && (lo..=hi).contains(&z)) {
                return Err(Error::param(
                    &format!("synthesis.calibration_heights_mm[{k}]"),
                    format!(
                        "{z} mm is not a finite height within {lo}..={hi} mm (the paper rig's view)"
                    ),
                ));
            }
            if let Some(j) = h[..k].iter().position(|&y| y == z) {
                return Err(Error::param(
                    &format!("synthesis.calibration_heights_mm[{k}]"),
                    format!(
                        "{z} mm repeats calibration_heights_mm[{j}]: every plane needs its own height"
                    ),
                ));
            }
        }
        if h.iter().filter(|&&v| v == 0.0).count() != 1 {
            return Err(Error::param(
                "synthesis.calibration_heights_mm",
                format!("at least 3 planes, exactly one at 0 mm, got {h:?}"),
            ));
        }
        for (name, v) in [
            ("tolerance_length_mm", self.tolerance_length_mm),
            ("tolerance_height_mm", self.tolerance_height_mm),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::param(
                    &format!("synthesis.{name}"),
                    format!("must be positive and finite, got {v} mm"),
                ));
            }
        }
        if self.settings.is_empty() {
            return Err(Error::param("synthesis.settings", "at least one setting"));
        }
        check_count(
            "synthesis.settings",
            self.settings.len() as u64,
            1,
            MAX_SWEEP_SETTINGS as u64,
        )?;
        // The calibration keeps each plane's code and truth XYZ (16 bytes per px); a scan
        // renders, decodes and measures one stack at a time.
        let px = self.width as u64 * self.height as u64;
        check_items_memory(
            "synthesis.width/height",
            &format!(
                "the synthesis Monte-Carlo at {}x{} px with {} calibration planes",
                self.width,
                self.height,
                h.len()
            ),
            px,
            16 * h.len() as u64 + SCAN_BYTES_PER_PX,
        )?;
        for (i, s) in self.settings.iter().enumerate() {
            if !(s.standoff_change_mm.abs() <= 200.0) {
                return Err(Error::param(
                    &format!("synthesis.settings[{i}].standoff_change_mm"),
                    format!("must be within ±200 mm, got {} mm", s.standoff_change_mm),
                ));
            }
            if !(s.tilt_deg.abs() <= 30.0) {
                return Err(Error::param(
                    &format!("synthesis.settings[{i}].tilt_deg"),
                    format!("must be within ±30°, got {}°", s.tilt_deg),
                ));
            }
        }
        if !(self.margin_mm >= 0.0 && self.margin_mm < 5.0) {
            return Err(Error::param(
                "synthesis.margin_mm",
                "must be within [0, 5) mm",
            ));
        }
        Ok(())
    }
}

/// The most scans per setting (`synthesis.scans`): each is a synthesis, a decode and a
/// measurement, about 0.1–1 s.
pub const MAX_SCANS: usize = 10_000;
/// The most calibration planes (`synthesis.calibration_heights_mm`).
pub const MAX_CALIBRATION_PLANES: usize = 16;
/// The most settings of the sweep (`synthesis.settings`).
pub const MAX_SWEEP_SETTINGS: usize = 64;
/// Calibration plane heights (mm) the paper rig sees whole: the stepped part's 0–20 mm and
/// room around it, inside the calibrated volume.
pub const CALIBRATION_HEIGHT_RANGE_MM: [f64; 2] = [-50.0, 100.0];
/// Memory per camera pixel of one scan (bytes): the synthesized frames and truth, the decoded
/// maps, the measurement, the calibration.
pub const SCAN_BYTES_PER_PX: u64 = 400;

/// The stepped part's features measured (the default `SteppedSpec`).
const STEP: (f64, f64, f64) = (0.0, 20.0, 10.0); // x range (mm) and height above the base top
const BASE_TOP_MM: f64 = 10.0;
const SLOT: (f64, f64, f64) = (35.0, 45.0, 4.0); // x range (mm) and depth
const LAND_RIGHT_OF_STEP: (f64, f64) = (20.0, 35.0);
const LAND_RIGHT_OF_SLOT: (f64, f64) = (45.0, 60.0);

/// One measured quantity over the scans, and its prediction.
#[derive(Clone, Debug, Serialize)]
pub struct QuantityReport {
    /// The quantity's name.
    pub name: String,
    /// Its nominal value (mm).
    pub nominal_mm: f64,
    /// Measured value minus nominal, per scan (mm).
    pub errors_mm: Vec<f64>,
    /// Mean error (mm).
    pub mean_mm: f64,
    /// Standard deviation of the errors (mm).
    pub std_mm: f64,
    /// Predicted components (mm): displacement σ (first order), depth-noise σ, quantization
    /// half-range r (lengths only) and the known-length two-point law's probability of the
    /// longer count.
    pub sigma_displacement_mm: f64,
    /// Predicted depth-noise σ (mm).
    pub sigma_noise_mm: f64,
    /// Predicted quantization half-range r (mm; lengths only).
    pub quantization_r_mm: f64,
    /// Probability of the longer count under the two-point law (lengths only).
    pub two_point_p_long: f64,
    /// The nominal scan's error (no pose error, no shift): the bias of the measurement
    /// itself, about which the errors are compared with the law. 0 by construction for the
    /// step length: its nominal scan's error is one draw of the quantization law (the pixel
    /// phase at zero shift), not a bias, so the law is centred on 0.
    pub nominal_scan_error_mm: f64,
    /// Predicted σ of the error (the paper's model).
    pub sigma_predicted_mm: f64,
    /// KS distance of the errors (centred on the nominal scan's error) from the prediction,
    /// with the 0.05 critical value for this many scans.
    pub ks: f64,
    /// KS distance exceeded with probability 0.05 for this many scans.
    pub ks_critical_0_05: f64,
    /// p-value of the KS distance.
    pub ks_p_value: f64,
    /// KS of lengths against the known-length two-point law (lengths only).
    pub ks_two_point: Option<f64>,
    /// The two-point law's probability of the tolerance (lengths only).
    pub predicted_within_two_point: Option<f64>,
    /// The paper's chi-square: 9 classes of width σ_predicted/2 about the nominal error.
    pub chi_square: ChiSquareTest,
    /// P-P and Q-Q points.
    pub pp: Vec<(f64, f64)>,
    /// Q-Q points.
    pub qq: Vec<(f64, f64)>,
    /// Measured fraction of scans within the tolerance, and the predicted probability.
    pub tolerance_mm: f64,
    /// Measured fraction of scans within the tolerance.
    pub measured_within: f64,
    /// Predicted probability of the tolerance.
    pub predicted_within: f64,
}

/// One setting of the sweep.
#[derive(Clone, Debug, Serialize)]
pub struct SettingReport {
    /// The setting.
    pub setting: SweepSetting,
    /// Its quantities.
    pub quantities: Vec<QuantityReport>,
    /// Scans synthesized.
    pub scans: usize,
    /// Wall-clock time of the setting (s).
    pub seconds: f64,
}

/// The Monte-Carlo's report.
#[derive(Clone, Debug, Serialize)]
pub struct SynthesisReport {
    /// The options it ran with.
    pub options: SynthesisOptions,
    /// The device that ran the kernels (`gpu` or `cpu`).
    pub device: String,
    /// Calibration: fraction of valid pixels.
    pub calibration_valid_fraction: f64,
    /// Every setting's report.
    pub settings: Vec<SettingReport>,
    /// Wall-clock time of the Monte-Carlo (s).
    pub total_s: f64,
}

/// Device-to-world matrix of a pose.
fn frame_matrix(pose: &Pose, field: &str) -> Result<DMat4> {
    let f = pose.frame(field)?;
    let c = |v: glam::Vec3, w: f64| DVec4::new(v.x as f64, v.y as f64, v.z as f64, w);
    Ok(DMat4::from_cols(
        c(f.x, 0.0),
        c(f.y, 0.0),
        c(f.z, 0.0),
        c(f.origin, 1.0),
    ))
}

fn matrix_pose(m: &DMat4) -> Pose {
    let a = m.to_cols_array_2d();
    Pose::Matrix {
        matrix: a.map(|col| col.map(|v| v as f32)),
    }
}

/// The camera-frame perturbation D = Trans(d)·Rot_x·Rot_y·Rot_z of eq. 7.
fn perturbation(e: &[f64; 6]) -> DMat4 {
    DMat4::from_translation(DVec3::new(e[0], e[1], e[2]))
        * DMat4::from_rotation_x(e[3])
        * DMat4::from_rotation_y(e[4])
        * DMat4::from_rotation_z(e[5])
}

/// The planned world motion of the sensor.
fn planned(s: &SweepSetting) -> DMat4 {
    DMat4::from_translation(DVec3::new(0.0, 0.0, s.standoff_change_mm))
        * DMat4::from_rotation_y(s.tilt_deg.to_radians())
}

/// The nominal device-to-world poses of the paper rig.
struct Rig0 {
    camera: DMat4,
    projector: DMat4,
}

fn base_scene_text(o: &SynthesisOptions, seed: u64, meshes: &str) -> String {
    let f = PAPER_STANDOFF_MM as f64 / crate::rig::PAPER_MM_PER_PX as f64 * o.width as f64 / 1280.0;
    format!(
        "seed = {seed}\nsupersampling = 1\n[rig]\npreset = \"paper\"\n[rig.camera]\nwidth = {}\nheight = {}\nfocal_px = [{f:?}, {f:?}]\n[sensor]\nbit_depth = 8\n{meshes}",
        o.width, o.height
    )
}

fn plane_mesh(z: f64) -> String {
    format!("[[mesh]]\npart = \"plane\"\nsize_mm = [400.0, 300.0]\ntranslate_mm = [0.0, 0.0, {z:?}]\nalbedo = 0.6\n")
}

fn stepped_mesh(shift_x: f64) -> String {
    format!(
        "{}[[mesh]]\npart = \"stepped\"\ntranslate_mm = [{shift_x:?}, 0.0, 0.0]\nalbedo = 0.8\n",
        plane_mesh(0.0)
    )
}

/// A scene with the sensor moved by the world transform `g`.
fn scene_with(rig0: &Rig0, text: &str, g: &DMat4) -> Result<Scene> {
    let mut scene = Scene::parse(text, Path::new("errormodel.toml"), Path::new("."))?;
    scene.file.rig.camera.pose = matrix_pose(&(*g * rig0.camera));
    scene.file.rig.projector.pose = matrix_pose(&(*g * rig0.projector));
    Scene::from_file(scene.file, Path::new("."))
}

struct Scan {
    truth_xyz: Vec<[f32; 3]>,
    lit: Vec<bool>,
    /// World points (mm) by the planned pose, NaN where not measured.
    xyz: Vec<[f64; 3]>,
    /// σ of the height (mm) from the decoder's σ.
    sigma_h: Vec<f64>,
}

fn scan(
    scene: &Scene,
    cal: &Calibration,
    inputs: &HeightInputs,
    plan: &DMat4,
    gpu: Option<&GpuContext>,
) -> Result<Scan> {
    let rendered = crate::synth::render(scene, gpu, &mut |_, _| {})?;
    crate::interrupt::check()?;
    let dec = crate::decode::decode(
        &rendered.stack,
        &DecodeConfig::default(),
        gpu,
        &mut Timings::default(),
    )?;
    let maps = dec
        .axis(Axis::Columns)
        .ok_or_else(|| Error::param("patterns", "the Monte-Carlo needs a columns axis"))?;
    let n = dec.mask.len();
    let code: Vec<f32> = (0..n)
        .map(|i| {
            if dec.mask[i] == 0 {
                maps.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect();
    let (w, h) = (cal.width, cal.height);
    let m = measure_codes(w, h, inputs, &code, gpu, &mut HeightTimings::default())?;
    let xyz_s = m
        .xyz_mm
        .as_ref()
        .ok_or_else(|| Error::param("calibration", "no exploding vectors"))?;
    let t = &rendered.truth;
    let xyz = (0..n)
        .into_par_iter()
        .map(|i| {
            let hm = m.height_mm[i] as f64;
            if m.mask[i] != 0 || !hm.is_finite() || !xyz_s[3 * i].is_finite() {
                return [f64::NAN; 3];
            }
            let p =
                plan.transform_point3(DVec3::new(xyz_s[3 * i] as f64, xyz_s[3 * i + 1] as f64, hm));
            [p.x, p.y, p.z]
        })
        .collect();
    let sigma_h = (0..n)
        .map(|i| {
            let (d, s, c0) = (
                cal.d_px[i] as f64,
                cal.s_mm[i] as f64,
                cal.code_ref_px[i] as f64,
            );
            let l = code[i] as f64 - c0;
            let sl = maps.sigma_px[i] as f64;
            (s * d / ((d + l) * (d + l))).abs() * sl
        })
        .collect();
    Ok(Scan {
        truth_xyz: t.xyz.clone(),
        lit: (0..n).map(|i| t.lit(i)).collect(),
        xyz,
        sigma_h,
    })
}

/// The measured quantities of one scan, and what the prediction needs.
struct Measured {
    length_mm: f64,
    step_height_mm: f64,
    slot_depth_mm: f64,
    /// Truth points of each region (for the displacement Jacobian) and σ of each region mean.
    regions: [(Vec<[f64; 3]>, f64); 5],
    /// Left and right edge truth points of the length, and their pixels.
    edge_points: [[f64; 3]; 2],
    edge_pixels: [usize; 2],
    /// Pixels counted on the step in the centre row.
    count: usize,
}

/// Pixels where `ok` holds on the whole (2r+1)² window.
fn erode(w: usize, h: usize, ok: &[bool], r: usize) -> Vec<bool> {
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x < r || y < r || x + r >= w || y + r >= h {
                return false;
            }
            (y - r..=y + r).all(|yy| (x - r..=x + r).all(|xx| ok[yy * w + xx]))
        })
        .collect()
}

fn measure_scan(s: &Scan, w: usize, h: usize, shift: f64, margin: f64) -> Result<Measured> {
    let n = w * h;
    let ok: Vec<bool> = (0..n)
        .map(|i| s.lit[i] && s.xyz[i][2].is_finite())
        .collect();
    let inner = erode(w, h, &ok, 2);
    let region = |lo: f64, hi: f64, z: f64| -> (Vec<usize>, f64) {
        let idx: Vec<usize> = (0..n)
            .filter(|&i| {
                let t = s.truth_xyz[i];
                let x = t[0] as f64 - shift;
                inner[i]
                    && x > lo + margin
                    && x < hi - margin
                    && (t[1] as f64).abs() < 30.0 - margin
                    && (t[2] as f64 - z).abs() < 0.5
            })
            .collect();
        let v: f64 = idx.iter().map(|&i| s.sigma_h[i] * s.sigma_h[i]).sum();
        let sig = v.sqrt() / idx.len().max(1) as f64;
        (idx, sig)
    };
    let mean_z = |idx: &[usize]| idx.iter().map(|&i| s.xyz[i][2]).sum::<f64>() / idx.len() as f64;
    let top = BASE_TOP_MM + STEP.2;
    let r_step = region(STEP.0, STEP.1, top);
    let r_land1 = region(LAND_RIGHT_OF_STEP.0, LAND_RIGHT_OF_STEP.1, BASE_TOP_MM);
    let r_floor = region(SLOT.0, SLOT.1, BASE_TOP_MM - SLOT.2);
    let r_land2 = region(LAND_RIGHT_OF_SLOT.0, LAND_RIGHT_OF_SLOT.1, BASE_TOP_MM);
    for (name, r) in [
        ("step top", &r_step),
        ("base top right of the step", &r_land1),
        ("slot floor", &r_floor),
        ("base top right of the slot", &r_land2),
    ] {
        if r.0.len() < 20 {
            return Err(Error::param(
                "synthesis.width/height",
                format!(
                    "only {} measured pixels on the {name}: the camera is too coarse or the setting hides it",
                    r.0.len()
                ),
            ));
        }
    }
    let step_height = mean_z(&r_step.0) - mean_z(&r_land1.0);
    let lands: Vec<usize> = r_land1.0.iter().chain(&r_land2.0).copied().collect();
    let slot_depth = mean_z(&lands) - mean_z(&r_floor.0);
    // The step length in the image row closest to the part's centre line (truth y = 0).
    let row = (0..h)
        .min_by(|&a, &b| {
            let ya = s.truth_xyz[a * w + w / 2][1].abs();
            let yb = s.truth_xyz[b * w + w / 2][1].abs();
            ya.total_cmp(&yb)
        })
        .unwrap_or(h / 2);
    let mid = BASE_TOP_MM + 0.5 * STEP.2;
    let on_step: Vec<usize> = (0..w)
        .map(|x| row * w + x)
        .filter(|&i| {
            let tx = s.truth_xyz[i][0] as f64 - shift;
            tx > STEP.0 - 5.0 && tx < STEP.1 + 5.0 && s.xyz[i][2] > mid
        })
        .collect();
    let (first, last) = match (on_step.first(), on_step.last()) {
        (Some(&a), Some(&b)) if on_step.len() >= 3 => (a, b),
        _ => {
            return Err(Error::param(
                "synthesis.width/height",
                "the step's centre row has fewer than 3 measured pixels above mid-level",
            ))
        }
    };
    if last - first + 1 != on_step.len() {
        return Err(Error::param(
            "synthesis",
            format!(
                "the step's centre row (row {row}) has a gap: {} pixels above mid-level between columns {} and {}",
                on_step.len(),
                first - row * w,
                last - row * w
            ),
        ));
    }
    let count = on_step.len() as f64;
    let r = (s.xyz[last][0] - s.xyz[first][0]) / (count - 1.0);
    let length = s.xyz[last][0] - s.xyz[first][0] + r;
    let pts = |idx: &[usize]| -> Vec<[f64; 3]> {
        idx.iter()
            .map(|&i| s.truth_xyz[i].map(|v| v as f64))
            .collect()
    };
    let tp = |i: usize| s.truth_xyz[i].map(|v| v as f64);
    Ok(Measured {
        length_mm: length,
        step_height_mm: step_height,
        slot_depth_mm: slot_depth,
        regions: [
            (pts(&r_step.0), r_step.1),
            (pts(&r_land1.0), r_land1.1),
            (pts(&r_floor.0), r_floor.1),
            (pts(&r_land2.0), r_land2.1),
            (pts(&lands), 0.0),
        ],
        edge_points: [tp(first), tp(last)],
        edge_pixels: [first, last],
        count: on_step.len(),
    })
}

/// First-order sensitivity of the three quantities to the six pose errors: the sensor
/// reports P as M·D·M⁻¹·P (M the planned camera pose), evaluated on the nominal scan's truth
/// points by central differences.
fn jacobian(m: &Measured, cam: &DMat4) -> [[f64; 6]; 3] {
    let inv = cam.inverse();
    let moved = |e: &[f64; 6], p: &[f64; 3]| -> DVec3 {
        (*cam * perturbation(e) * inv).transform_point3(DVec3::from(*p))
    };
    let mean_z = |e: &[f64; 6], pts: &[[f64; 3]]| {
        pts.iter().map(|p| moved(e, p).z).sum::<f64>() / pts.len() as f64
    };
    let q = |e: &[f64; 6]| -> [f64; 3] {
        let [(step, _), (land1, _), (floor, _), _, (lands, _)] = &m.regions;
        let a = moved(e, &m.edge_points[0]);
        let b = moved(e, &m.edge_points[1]);
        [
            b.x - a.x,
            mean_z(e, step) - mean_z(e, land1),
            mean_z(e, lands) - mean_z(e, floor),
        ]
    };
    let mut j = [[0.0; 6]; 3];
    for k in 0..6 {
        let h = if k < 3 { 1e-3 } else { 1e-6 };
        let mut ep = [0.0; 6];
        let mut em = [0.0; 6];
        ep[k] = h;
        em[k] = -h;
        let (a, b) = (q(&ep), q(&em));
        for i in 0..3 {
            j[i][k] = (a[i] - b[i]) / (2.0 * h);
        }
    }
    j
}

/// A predicted law: normal(σ) convolved with the triangular law on [−r, r] (r = 0: normal),
/// or with the two-point law {−f·r w.p. 1 − f... } of a known length.
#[derive(Clone, Copy)]
enum Law {
    Normal(f64),
    Triangular {
        r: f64,
        sigma: f64,
    },
    TwoPoint {
        lo: f64,
        hi: f64,
        p_hi: f64,
        sigma: f64,
    },
}

impl Law {
    fn cdf(&self, x: f64) -> f64 {
        match *self {
            Law::Normal(s) => step_or_normal(x, s),
            Law::Triangular { r, sigma } => {
                // ∫ triang(t) Φ((x − t)/σ) dt by Simpson on 400 intervals.
                if sigma == 0.0 {
                    let t = x.clamp(-r, r);
                    return if t < 0.0 {
                        (t + r).powi(2) / (2.0 * r * r)
                    } else {
                        1.0 - (r - t).powi(2) / (2.0 * r * r)
                    };
                }
                let steps = 400;
                let hh = 2.0 * r / steps as f64;
                let f = |t: f64| {
                    super::quantization::triangular_pdf(t, r) * step_or_normal(x - t, sigma)
                };
                let mut acc = f(-r) + f(r);
                for k in 1..steps {
                    acc += if k % 2 == 1 { 4.0 } else { 2.0 } * f(-r + k as f64 * hh);
                }
                acc * hh / 3.0
            }
            Law::TwoPoint {
                lo,
                hi,
                p_hi,
                sigma,
            } => {
                (1.0 - p_hi) * step_or_normal(x - lo, sigma) + p_hi * step_or_normal(x - hi, sigma)
            }
        }
    }

    fn quantile(&self, q: f64) -> f64 {
        let (mut lo, mut hi) = (-10.0, 10.0);
        for _ in 0..80 {
            let m = 0.5 * (lo + hi);
            if self.cdf(m) < q {
                lo = m;
            } else {
                hi = m;
            }
        }
        0.5 * (lo + hi)
    }

    fn sigma(&self) -> f64 {
        match *self {
            Law::Normal(s) => s,
            Law::Triangular { r, sigma } => (r * r / 6.0 + sigma * sigma).sqrt(),
            Law::TwoPoint {
                lo,
                hi,
                p_hi,
                sigma,
            } => {
                let m = (1.0 - p_hi) * lo + p_hi * hi;
                ((1.0 - p_hi) * (lo - m).powi(2) + p_hi * (hi - m).powi(2) + sigma * sigma).sqrt()
            }
        }
    }
}

fn step_or_normal(x: f64, s: f64) -> f64 {
    if s > 0.0 {
        stats::normal_cdf(x / s)
    } else if x >= 0.0 {
        1.0
    } else {
        0.0
    }
}

#[expect(
    clippy::too_many_arguments,
    reason = "one quantity of the report: its name, values, laws, components and tolerance"
)]
fn quantity(
    name: &str,
    nominal: f64,
    values: &[f64],
    nominal_value: f64,
    law: Law,
    two_point: Option<Law>,
    comps: (f64, f64, f64, f64),
    tolerance: f64,
) -> QuantityReport {
    let errors: Vec<f64> = values.iter().map(|v| v - nominal).collect();
    let bias = nominal_value - nominal;
    let (mean, std) = stats::mean_std(&errors);
    let mut centred: Vec<f64> = errors.iter().map(|e| e - bias).collect();
    let ks = stats::ks_distance(&mut centred, |x| law.cdf(x));
    let ks_two_point = two_point.map(|l| stats::ks_distance(&mut centred, |x| l.cdf(x)));
    let sp = law.sigma();
    let chi = stats::chi_square_test(&centred, |x| law.cdf(x), 0.0, 0.5 * sp, 9, 2);
    let pp = stats::pp_points(&centred, |x| law.cdf(x));
    let qq = stats::qq_points(&centred, |q| law.quantile(q));
    let n = errors.len();
    QuantityReport {
        name: name.into(),
        nominal_mm: nominal,
        mean_mm: mean,
        std_mm: std,
        sigma_displacement_mm: comps.0,
        sigma_noise_mm: comps.1,
        quantization_r_mm: comps.2,
        two_point_p_long: comps.3,
        nominal_scan_error_mm: bias,
        sigma_predicted_mm: sp,
        ks,
        ks_critical_0_05: stats::ks_critical(n, 0.05),
        ks_p_value: stats::ks_p_value(ks, n),
        ks_two_point,
        predicted_within_two_point: two_point
            .map(|l| l.cdf(tolerance - bias) - l.cdf(-tolerance - bias)),
        chi_square: chi,
        pp,
        qq,
        tolerance_mm: tolerance,
        measured_within: errors.iter().filter(|e| e.abs() <= tolerance).count() as f64 / n as f64,
        predicted_within: law.cdf(tolerance - bias) - law.cdf(-tolerance - bias),
        errors_mm: errors,
    }
}

/// Runs the Monte-Carlo; `seed` seeds the pose draws and the sensor noise.
pub fn run(o: &SynthesisOptions, seed: u64, gpu: Option<&GpuContext>) -> Result<SynthesisReport> {
    o.validate()?;
    let t0 = std::time::Instant::now();
    let preset = Preset::Paper.rig();
    let rig0 = Rig0 {
        camera: frame_matrix(&preset.camera.pose, "rig.camera.pose")?,
        projector: frame_matrix(&preset.projector.pose, "rig.projector.pose")?,
    };
    let (w, h) = (o.width as usize, o.height as usize);
    let n = w * h;
    let bar = crate::progress::Task::new(
        "errormodel",
        "scans",
        (o.calibration_heights_mm.len() + o.settings.len() * (o.scans + 1)) as u64,
    );
    // Calibration at the nominal pose.
    let mut planes = Vec::new();
    for (k, &z) in o.calibration_heights_mm.iter().enumerate() {
        crate::interrupt::check()?;
        bar.note(&format!("calibration plane {z} mm"));
        let text = base_scene_text(o, seed + 1000 + k as u64, &plane_mesh(z));
        let scene = scene_with(&rig0, &text, &DMat4::IDENTITY)?;
        let r = crate::synth::render(&scene, gpu, &mut |_, _| {})?;
        let dec = crate::decode::decode(
            &r.stack,
            &DecodeConfig::default(),
            gpu,
            &mut Timings::default(),
        )?;
        let maps = dec
            .axis(Axis::Columns)
            .ok_or_else(|| Error::param("patterns", "the Monte-Carlo needs a columns axis"))?;
        let code: Vec<f32> = (0..n)
            .map(|i| {
                if dec.mask[i] == 0 {
                    maps.coord_px[i]
                } else {
                    f32::NAN
                }
            })
            .collect();
        let xyz: Vec<f32> = r.truth.xyz.iter().flatten().copied().collect();
        planes.push((z, code, xyz));
        bar.inc(1);
    }
    let fit: Vec<FitPlane> = planes
        .iter()
        .map(|(z, code, xyz)| FitPlane {
            height_mm: *z as f32,
            code,
            xyz: Some(xyz),
        })
        .collect();
    let ref_plane = o
        .calibration_heights_mm
        .iter()
        .position(|&z| z == 0.0)
        .expect("validated");
    let (mut cal, _) = fit_planes(o.width, o.height, &fit, ref_plane, gpu)?;
    cal.axis = Some(Axis::Columns);
    drop(planes);
    let inputs = HeightInputs::new(&cal);
    let cal_valid = cal.valid_fraction();

    let mut rng = super::displacement::rng(seed ^ 0x5eed_0006);
    let sigma = o.pose.as_array();
    let mut settings = Vec::new();
    for (si, s) in o.settings.iter().enumerate() {
        let ts = std::time::Instant::now();
        let plan = planned(s);
        let base_seed = seed + 10_000 * (si as u64 + 1);
        // The nominal scan of this setting: no pose error, no shift.
        bar.note(&format!("{}: nominal scan", s.name));
        let text0 = base_scene_text(o, base_seed, &stepped_mesh(0.0));
        let sc0 = scan(
            &scene_with(&rig0, &text0, &plan)?,
            &cal,
            &inputs,
            &plan,
            gpu,
        )?;
        let m0 = measure_scan(&sc0, w, h, 0.0, o.margin_mm)?;
        bar.inc(1);
        let cam = plan * rig0.camera;
        let j = jacobian(&m0, &cam);
        let sd = |k: usize| {
            (0..6)
                .map(|i| (j[k][i] * sigma[i]).powi(2))
                .sum::<f64>()
                .sqrt()
        };
        // Footprint at the step top, from the calibration's exploding vectors.
        let footprint = footprint_mm(&sc0, w);
        let noise_h = m0.regions[0].1.hypot(m0.regions[1].1);
        // The edge pixels' X = X0 + h·V carry the height noise times V_x; L scales their
        // difference by count/(count − 1).
        let noise_len = match &cal.v {
            Some(v) => {
                let [a, b] = m0.edge_pixels;
                let k = m0.count as f64 / (m0.count as f64 - 1.0);
                k * (sc0.sigma_h[a] * v[3 * a] as f64).hypot(sc0.sigma_h[b] * v[3 * b] as f64)
            }
            None => 0.0,
        };
        let sigma_len = sd(0).hypot(noise_len);
        let lands_sigma = {
            let (a, b) = (m0.regions[1].1, m0.regions[3].1);
            0.5 * a.hypot(b)
        };
        let noise_d = lands_sigma.hypot(m0.regions[2].1);
        let mut lengths = Vec::new();
        let mut heights = Vec::new();
        let mut depths = Vec::new();
        for k in 0..o.scans {
            crate::interrupt::check()?;
            bar.note(&format!("{}: scan {}", s.name, k + 1));
            let mut e = [0.0; 6];
            for i in 0..6 {
                let z: f64 = StandardNormal.sample(&mut rng);
                e[i] = z * sigma[i];
            }
            let shift = if o.randomize_phase {
                rng.random::<f64>() * footprint
            } else {
                0.0
            };
            let d = perturbation(&e);
            // World motion of the sensor: planned pose, then the error in the camera frame.
            let g = plan * rig0.camera * d.inverse() * rig0.camera.inverse();
            let text = base_scene_text(o, base_seed + 1 + k as u64, &stepped_mesh(shift));
            let sc = scan(&scene_with(&rig0, &text, &g)?, &cal, &inputs, &plan, gpu)?;
            let m = measure_scan(&sc, w, h, shift, o.margin_mm)?;
            lengths.push(m.length_mm);
            heights.push(m.step_height_mm);
            depths.push(m.slot_depth_mm);
            bar.inc(1);
        }
        // Known-length law: a 20 mm segment over pixels of r covers ⌊L/r⌋ or ⌊L/r⌋ + 1 centres.
        let len = STEP.1 - STEP.0;
        let frac = (len / footprint).fract();
        let two = Law::TwoPoint {
            lo: -frac * footprint,
            hi: (1.0 - frac) * footprint,
            p_hi: frac,
            sigma: sigma_len,
        };
        let quantities = vec![
            quantity(
                "step length",
                len,
                &lengths,
                len,
                Law::Triangular {
                    r: footprint,
                    sigma: sigma_len,
                },
                Some(two),
                (sd(0), noise_len, footprint, frac),
                o.tolerance_length_mm,
            ),
            quantity(
                "step height",
                STEP.2,
                &heights,
                m0.step_height_mm,
                Law::Normal(sd(1).hypot(noise_h)),
                None,
                (sd(1), noise_h, 0.0, 0.0),
                o.tolerance_height_mm,
            ),
            quantity(
                "slot depth",
                SLOT.2,
                &depths,
                m0.slot_depth_mm,
                Law::Normal(sd(2).hypot(noise_d)),
                None,
                (sd(2), noise_d, 0.0, 0.0),
                o.tolerance_height_mm,
            ),
        ];
        settings.push(SettingReport {
            setting: s.clone(),
            quantities,
            scans: o.scans,
            seconds: ts.elapsed().as_secs_f64(),
        });
    }
    drop(bar);
    let device = gpu
        .map(|g| g.describe())
        .unwrap_or_else(|| format!("cpu ({} threads)", rayon::current_num_threads()));
    Ok(SynthesisReport {
        options: o.clone(),
        device,
        calibration_valid_fraction: cal_valid,
        settings,
        total_s: t0.elapsed().as_secs_f64(),
    })
}

/// Mean world x spacing (mm) of neighbouring measured pixels X0 + h·V (the calibration's
/// exploding vectors, mapped to the world by the planned pose) on the step top of the nominal
/// scan: the footprint there, at the height and view of the setting.
fn footprint_mm(s: &Scan, w: usize) -> f64 {
    let top = BASE_TOP_MM + STEP.2;
    let on_top = |i: usize| {
        let t = s.truth_xyz[i];
        (t[2] as f64 - top).abs() < 0.5
            && (t[0] as f64) > STEP.0 + 1.0
            && (t[0] as f64) < STEP.1 - 1.0
            && s.xyz[i][0].is_finite()
    };
    let mut acc = 0.0;
    let mut k = 0usize;
    for i in 0..s.xyz.len() - 1 {
        if (i + 1) % w == 0 || !on_top(i) || !on_top(i + 1) {
            continue;
        }
        acc += (s.xyz[i + 1][0] - s.xyz[i][0]).abs();
        k += 1;
    }
    acc / k.max(1) as f64
}
