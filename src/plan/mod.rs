//! Sensor planning (paper 002, §IV, Figs. 7–8): viewpoints of the area sensor (the rig: camera
//! and projector) over a tessellated CAD part, found by the recursive bounding-box search.
//!
//! A box is fitted to a set of facets; a candidate viewpoint puts the sensor at its standoff
//! along the facets' mean normal, the box's centroid at [`SearchConfig::target_height_mm`]
//! above the sensor's reference plane. The candidate is accepted when every facet meets every
//! constraint ([`Constraints`]: visibility from camera and projector with shadow rays through
//! the BVH, field of view of both, resolution, point density, focus, incidence), tested by the
//! `plan` kernel (GPU, [`gpu`]) or its CPU twin ([`cpu`]). Otherwise the box is
//! split (along its longest side, or by normal direction when the facets face too many ways
//! for one view) and both halves are searched, level by level so each level's candidates are
//! one batch of jobs. A box that may not be split further keeps the facets its best candidate
//! sees; the facets it does not see are tried against every accepted view, and what stays
//! uncovered is reported with the constraints it fails.
//!
//! Frames: the rig's world frame is the sensor frame (reference plane Z = 0, sensor above it
//! looking down −Z). A view's pose is the rigid map sensor → part ([`PlannedView::sensor_to_part`]).

pub mod cpu;
pub mod gpu;
pub mod params;
pub mod predicted;

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use glam::{Mat4, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::bvh::Bvh;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::mesh::Mesh;
use crate::rig::{Frame, Pinhole, Rig, RigSpec};
use crate::synth::params::DeviceParams;

pub use params::{
    fail, Constraints, Facet, PredictedError, SearchConfig, Thresholds, ViewDevices, VisParams,
    Workspace,
};

/// Everything the planner needs besides the part.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlanConfig {
    /// The sensor (default: the `paper` preset).
    pub rig: RigSpec,
    /// What every facet must satisfy.
    pub constraints: Constraints,
    /// The robot's reach, which must hold the part.
    pub workspace: Workspace,
    /// The search.
    pub search: SearchConfig,
}

impl Default for PlanConfig {
    fn default() -> Self {
        PlanConfig {
            rig: crate::rig::Preset::Paper.rig(),
            constraints: Constraints::default(),
            workspace: Workspace::default(),
            search: SearchConfig::default(),
        }
    }
}

impl PlanConfig {
    /// Reads a TOML config (every section optional: `[rig]`, `[constraints]`, `[workspace]`,
    /// `[search]`); a `rig.preset` is not supported here, the rig is given in full or left out.
    /// A directory, a FIFO, a file over [`crate::limits::MAX_CONFIG_BYTES`] or one that is
    /// not UTF-8 is an error naming the file.
    pub fn load(path: &Path) -> Result<PlanConfig> {
        let text = crate::limits::read_config_text(path, "the plan config")?;
        let manifest = |message: String| Error::Manifest {
            path: path.to_path_buf(),
            message,
        };
        let value: toml::Value = toml::from_str(&text)
            .map_err(|e| manifest(crate::limits::cut_long_lines(&e.to_string())))?;
        crate::limits::check_finite_toml(&value, path)?;
        let cfg: PlanConfig = value.try_into().map_err(|e: toml::de::Error| {
            manifest(crate::limits::cut_long_lines(&e.to_string()))
        })?;
        cfg.validate().map_err(|e| match e {
            Error::Param { name, message } => manifest(format!("{name}: {message}")),
            other => other,
        })?;
        Ok(cfg)
    }

    /// Checks every field before any work: the rig, the constraints, the workspace and the
    /// search (errors name the field and the value).
    pub fn validate(&self) -> Result<()> {
        // A number too large for its f32 field became infinite when read.
        let value = toml::Value::try_from(self)
            .map_err(|e| Error::param("plan config", format!("cannot check its numbers: {e}")))?;
        if let Some((field, v)) = crate::limits::first_non_finite(&value) {
            return Err(Error::param(
                &field,
                format!("{v} is not finite (or too large for its 32-bit field)"),
            ));
        }
        Rig::new(&self.rig)?;
        self.constraints.thresholds()?;
        self.workspace.validate()?;
        self.search.validate()
    }

    /// The paper rig with a camera of `width × height` px over the same field (focal length
    /// scaled), and the resolution constraint scaled to match: a cheap sensor for tests.
    pub fn paper_scaled(width: u32, height: u32) -> PlanConfig {
        let mut c = PlanConfig::default();
        let s = width as f32 / c.rig.camera.width as f32;
        c.rig.camera.width = width;
        c.rig.camera.height = height;
        c.rig.camera.focal_px = c.rig.camera.focal_px.map(|f| f * s);
        c.constraints.max_footprint_mm /= s;
        c
    }

    /// The config `gcls plan` flags name: the TOML file `config` ([`PlanConfig::load`]),
    /// else the paper rig with a `camera` of W × H px over its field
    /// ([`PlanConfig::paper_scaled`]), else the default.
    pub fn from_flags(config: Option<&Path>, camera: Option<(u32, u32)>) -> Result<PlanConfig> {
        Ok(match (config, camera) {
            (Some(p), _) => PlanConfig::load(p)?,
            (None, Some((w, h))) => PlanConfig::paper_scaled(w, h),
            (None, None) => PlanConfig::default(),
        })
    }
}

/// One accepted view.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PlannedView {
    /// Sensor → part, column-major 4×4 (columns: sensor X, Y, Z axes and origin in the part
    /// frame, mm): the pose a robot gives the sensor.
    pub sensor_to_part: [[f32; 4]; 4],
    /// Camera centre in the part frame (mm).
    pub camera_centre_mm: [f32; 3],
    /// Projector centre in the part frame (mm).
    pub projector_centre_mm: [f32; 3],
    /// Camera viewing direction in the part frame (unit).
    pub camera_axis: [f32; 3],
    /// Recursion depth of its box (0: the whole part).
    pub depth: u32,
    /// The facets assigned to it (each meets every constraint in this view).
    pub facets: Vec<u32>,
    /// Their area (mm²).
    pub area_mm2: f64,
    /// The least margin of its facets per constraint (positive: met).
    pub margins: Margins,
    /// Each facet's predicted error (mm, in the order of `facets`), with
    /// `[constraints.predicted_error]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error_mm: Option<Vec<f32>>,
}

/// The least margin over a view's facets, per constraint (positive: met by that much).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Margins {
    /// Distance inside the camera frame, beyond the required margin (px).
    pub camera_frame_px: f32,
    /// Distance inside the projector frame, beyond the required margin (px).
    pub projector_frame_px: f32,
    /// Required footprint − camera footprint (mm per px).
    pub resolution_mm: f32,
    /// Projector density − required density (px per mm²).
    pub density_per_mm2: f32,
    /// Distance of the depth from the nearer end of the focus range (mm).
    pub focus_mm: f32,
    /// Largest incidence − the larger of camera and projector incidence (degrees).
    pub incidence_deg: f32,
    /// `constraints.predicted_error.max_mm` − the largest predicted error (mm), with a bound.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error_mm: Option<f32>,
}

/// Predicted error over a plan's covered facets (mm on the part), each in its view (the
/// naive grid: its best view), at the model's confidence.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct ErrorStats {
    /// The probability of each facet's error staying within its predicted error.
    pub confidence: f64,
    /// Facets counted (covered).
    pub facets: usize,
    /// Area-weighted mean (mm).
    pub mean_mm: f64,
    /// Area-weighted 95th percentile: 95 % of the covered area has a predicted error at most
    /// this (mm).
    pub p95_mm: f64,
    /// Largest (mm).
    pub max_mm: f64,
}

impl ErrorStats {
    /// The statistics of `(error mm, area mm²)` pairs.
    pub fn of(mut v: Vec<(f64, f64)>, confidence: f64) -> ErrorStats {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let total: f64 = v.iter().map(|x| x.1).sum();
        let mean = v.iter().map(|x| x.0 * x.1).sum::<f64>() / total.max(f64::MIN_POSITIVE);
        let mut acc = 0.0;
        let mut p95 = v.last().map_or(0.0, |x| x.0);
        for &(e, a) in &v {
            acc += a;
            if acc >= 0.95 * total {
                p95 = e;
                break;
            }
        }
        ErrorStats {
            confidence,
            facets: v.len(),
            mean_mm: mean,
            p95_mm: p95,
            max_mm: v.last().map_or(0.0, |x| x.0),
        }
    }
}

/// Coverage of a plan.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Coverage {
    /// Fraction of the surface area covered by some view.
    pub area_fraction: f64,
    /// Facets covered.
    pub covered_facets: usize,
    /// Facets in the part (degenerate ones excluded).
    pub facets: usize,
    /// Uncovered facets (indices into the mesh's triangles).
    pub uncovered_facets: Vec<u32>,
    /// Their failure masks under the candidate view of the box they ended in (bits:
    /// [`fail`]).
    pub uncovered_masks: Vec<u32>,
    /// Uncovered area per failed constraint (mm²; a facet counts under each it fails).
    pub uncovered_area_by_reason_mm2: Vec<(String, f64)>,
}

/// The naive comparison: a fixed grid of straight-down views over the part's bounding box.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct NaivePlan {
    /// Views in the grid (nx × ny).
    pub views: usize,
    /// Grid size.
    pub grid: [u32; 2],
    /// Views that see at least one facet.
    pub useful_views: usize,
    /// Its coverage (uncovered lists left empty).
    pub coverage: Coverage,
    /// Area-weighted mean camera footprint over covered facets (mm per px), best view each.
    pub mean_footprint_mm: f64,
    /// Predicted error over its covered facets (the best view each), with
    /// `[constraints.predicted_error]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error: Option<ErrorStats>,
}

/// Timings of one plan (s).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PlanTimings {
    /// Building the part's BVH (s).
    pub bvh_s: f64,
    /// Searching the candidate views (s).
    pub search_s: f64,
    /// The visibility kernel (s).
    pub visibility_s: f64,
    /// The naive plan to compare with (s).
    pub naive_s: f64,
    /// The whole plan (s).
    pub total_s: f64,
    /// Jobs (facet, view) the visibility kernel evaluated.
    pub jobs: u64,
    /// Candidate views evaluated.
    pub candidates: u64,
    /// In the error model (CPU), with `[constraints.predicted_error]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_s: Option<f64>,
}

/// A sensor plan (`plan.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Plan {
    /// Always `gcls-plan`.
    pub format: String,
    /// The format version.
    pub version: u32,
    /// The part file, as given.
    pub part: String,
    /// Triangles in the part.
    pub triangles: usize,
    /// Surface area (mm²).
    pub area_mm2: f64,
    /// The config planned with.
    pub config: PlanConfig,
    /// The chosen views.
    pub views: Vec<PlannedView>,
    /// The coverage they reach.
    pub coverage: Coverage,
    /// Area-weighted mean camera footprint over covered facets (mm per px), in their views.
    pub mean_footprint_mm: f64,
    /// Predicted error over the covered facets, in their views, with
    /// `[constraints.predicted_error]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predicted_error: Option<ErrorStats>,
    /// The naive plan it is compared with.
    pub naive: NaivePlan,
    /// Where the visibility kernel ran.
    pub device: String,
    /// Timings (s).
    pub timings: PlanTimings,
}

/// The facets of `mesh` with their checks: a facet without a normal (zero area) or a mesh
/// whose normals point inward is an error naming the facet and the values.
pub fn facets_of(mesh: &Mesh, what: &str) -> Result<Vec<Facet>> {
    let mut facets = Vec::with_capacity(mesh.triangles.len());
    let mut degenerate = Vec::new();
    for (i, t) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = t.map(|k| mesh.positions[k as usize]);
        let cr = (b - a).cross(c - a);
        let area = 0.5 * cr.length();
        let n = cr.normalize_or_zero();
        if n == Vec3::ZERO || !(area > 0.0) {
            degenerate.push(i);
        }
        let ctr = (a + b + c) / 3.0;
        facets.push(Facet {
            centroid: [ctr.x, ctr.y, ctr.z, area],
            normal: [n.x, n.y, n.z, 0.0],
        });
    }
    if degenerate.len() == facets.len() {
        return Err(Error::param(
            what,
            format!(
                "the mesh has no facet normals: all {} triangles have zero area",
                facets.len()
            ),
        ));
    }
    if degenerate.len() * 100 > facets.len() {
        let i = degenerate[0];
        return Err(Error::param(
            what,
            format!(
                "{} of {} triangles have no normal (zero area: collinear or repeated vertices), more than 1 %; the first is triangle {i} with vertices {:?}",
                degenerate.len(),
                facets.len(),
                mesh.triangles[i].map(|k| mesh.positions[k as usize].to_array())
            ),
        ));
    }
    // Outward normals point away from the part: Σ A (c − centre)·n > 0 (3 × the volume of a
    // closed mesh; positive for an open shell whose normals face its convex side).
    let (mut sa, mut sc) = (0.0f64, glam::DVec3::ZERO);
    for f in &facets {
        sa += f.centroid[3] as f64;
        sc += Vec3::from_slice(&f.centroid[..3]).as_dvec3() * f.centroid[3] as f64;
    }
    let centre = sc / sa.max(f64::MIN_POSITIVE);
    let flux: f64 = facets
        .iter()
        .map(|f| {
            let c = Vec3::from_slice(&f.centroid[..3]).as_dvec3() - centre;
            c.dot(Vec3::from_slice(&f.normal[..3]).as_dvec3()) * f.centroid[3] as f64
        })
        .sum();
    let (lo, hi) = mesh.bounds();
    let size = (hi - lo).length() as f64;
    if flux < -1e-3 * size * sa {
        return Err(Error::param(
            what,
            format!(
                "the normals point inward (Σ area·(centroid − centre)·normal = {flux:.4e} mm³ < 0, i.e. a signed volume of {:.4e} mm³): reverse the triangles' winding (counter-clockwise seen from outside)",
                flux / 3.0
            ),
        ));
    }
    Ok(facets)
}

/// The part must fit the robot's workspace; the error names the axis and the excess.
pub fn check_workspace(mesh: &Mesh, ws: &Workspace) -> Result<()> {
    let (lo, hi) = mesh.bounds();
    for k in 0..3 {
        let axis = ["x", "y", "z"][k];
        if !(ws.min_mm[k] < ws.max_mm[k]) {
            return Err(Error::param(
                "workspace",
                format!(
                    "min_mm.{axis} ({}) must be below max_mm.{axis} ({})",
                    ws.min_mm[k], ws.max_mm[k]
                ),
            ));
        }
        let below = ws.min_mm[k] - lo[k];
        let above = hi[k] - ws.max_mm[k];
        if below > 0.0 || above > 0.0 {
            return Err(Error::param(
                "workspace",
                format!(
                    "the part spans {axis} = {:.1} .. {:.1} mm, beyond the workspace {axis} = {:.1} .. {:.1} mm by {:.1} mm (part size {:.1} mm, workspace {:.1} mm)",
                    lo[k], hi[k], ws.min_mm[k], ws.max_mm[k], below.max(above), hi[k] - lo[k], ws.max_mm[k] - ws.min_mm[k]
                ),
            ));
        }
    }
    Ok(())
}

/// Constraints no viewpoint can meet, checked on the best case (a facet on the camera axis,
/// facing the bisector of camera and projector, at the nearest allowed distance); the error
/// names the constraint and by how much it misses.
pub fn check_feasible(rig: &Rig, c: &Constraints, search: &SearchConfig) -> Result<()> {
    let t = c.thresholds()?;
    let standoff = rig.camera.frame.origin.z - search.target_height_mm;
    if standoff < t.near_mm || standoff > t.far_mm {
        return Err(Error::param(
            "search.target_height_mm",
            format!(
                "puts a box's centroid at depth {standoff:.1} mm, outside the focus range {:.1} .. {:.1} mm",
                t.near_mm, t.far_mm
            ),
        ));
    }
    // Camera and projector see a point from directions at least `baseline angle` apart, so
    // the larger incidence is at least half of it.
    let target = rig.camera.frame.origin + rig.camera.frame.z * standoff;
    let a = (rig.camera.frame.origin - target).normalize();
    let b = (rig.projector.frame.origin - target).normalize();
    let half = 0.5 * a.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
    if half > c.max_incidence_deg {
        return Err(Error::param(
            "constraints.max_incidence_deg",
            format!(
                "{:.1}° cannot be met: camera and projector see a point at the standoff {:.1}° apart, so one of them is at least {half:.1}° off the best normal ({:.1}° short)",
                c.max_incidence_deg, 2.0 * half, half - c.max_incidence_deg
            ),
        ));
    }
    let cos_half = half.to_radians().cos();
    let f_cam = rig.camera.focal_px.min_element();
    let best_fp = t.near_mm / (f_cam * cos_half);
    if best_fp > c.max_footprint_mm {
        return Err(Error::param(
            "constraints.max_footprint_mm",
            format!(
                "{} mm per px cannot be met: the camera's smallest footprint is {best_fp:.4} mm per px (at the near focus {} mm, {half:.1}° incidence), {:.4} mm too large",
                c.max_footprint_mm, t.near_mm, best_fp - c.max_footprint_mm
            ),
        ));
    }
    let f_prj = rig.projector.focal_px.min_element();
    let d_prj = t.near_mm / rig.camera.frame.z.dot(-a).abs().max(1e-6)
        * (rig.projector.frame.origin - target).length()
        / (rig.camera.frame.origin - target).length();
    let best_density = f_prj * f_prj * cos_half / (d_prj * d_prj);
    if best_density < c.min_density_per_mm2 {
        return Err(Error::param(
            "constraints.min_density_per_mm2",
            format!(
                "{} projector px per mm² cannot be met: the projector gives at most {best_density:.2} px per mm² (at {d_prj:.1} mm, the near focus), {:.2} short",
                c.min_density_per_mm2,
                c.min_density_per_mm2 - best_density
            ),
        ));
    }
    if let Some(pe) = &c.predicted_error {
        if let Some(max) = pe.max_mm {
            let cam = DeviceParams::new(&rig.camera);
            let best = predicted::best_case_mm(&cam, t.near_mm as f64, pe);
            if !(best <= max) {
                return Err(Error::param(
                    "constraints.predicted_error.max_mm",
                    format!(
                        "{max} mm cannot be met: the smallest predicted error at confidence {} is {best:.4} mm (a {} mm segment facing the camera head-on at the near focus {} mm), {:.4} mm too large",
                        pe.confidence,
                        pe.segment_mm,
                        t.near_mm,
                        best - max
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// `p` moved by the rigid map `m` (sensor → part).
pub fn posed(p: &Pinhole, m: &Mat4) -> Pinhole {
    let f = p.frame;
    let mut q = *p;
    q.frame = Frame {
        x: m.transform_vector3(f.x),
        y: m.transform_vector3(f.y),
        z: m.transform_vector3(f.z),
        origin: m.transform_point3(f.origin),
    };
    q
}

/// The rig at pose `m` (sensor → part).
pub fn posed_rig(rig: &Rig, m: &Mat4) -> Rig {
    Rig {
        camera: posed(&rig.camera, m),
        projector: posed(&rig.projector, m),
    }
}

/// The kernel's form of the rig at pose `m`.
pub fn view_devices(rig: &Rig, m: &Mat4) -> ViewDevices {
    let r = posed_rig(rig, m);
    ViewDevices {
        camera: DeviceParams::new(&r.camera),
        projector: DeviceParams::new(&r.projector),
    }
}

/// The candidate pose for a box with centroid `c` and mean unit normal `n`: sensor +Z along
/// `n`, the centroid `target_height_mm` above the reference plane, the sensor's X axis the
/// part's X made orthogonal to `n` (its Y where X is parallel), turned by `roll_deg` about `n`.
pub fn candidate_pose(c: Vec3, n: Vec3, target_height_mm: f32, roll_deg: f32) -> Mat4 {
    let z = n.normalize();
    let seed = if z.x.abs() < 0.9 { Vec3::X } else { Vec3::Y };
    let x0 = (seed - z * seed.dot(z)).normalize();
    let rot = glam::Quat::from_axis_angle(z, roll_deg.to_radians());
    let x = rot * x0;
    let y = z.cross(x);
    let origin = c - z * target_height_mm;
    Mat4::from_cols(
        x.extend(0.0),
        y.extend(0.0),
        z.extend(0.0),
        origin.extend(1.0),
    )
}

/// Where the visibility jobs run.
pub enum Evaluator<'a> {
    /// The CPU twin.
    Cpu,
    /// The GPU kernel with the part uploaded.
    Gpu(&'a GpuContext, Box<gpu::GpuPlanMesh>),
}

impl Evaluator<'_> {
    /// Failure masks of `jobs` (facet, view).
    pub fn eval(
        &self,
        bvh: &Bvh,
        facets: &[Facet],
        views: &[ViewDevices],
        jobs: &[[u32; 2]],
        params: &VisParams,
    ) -> Result<Vec<u32>> {
        match self {
            Evaluator::Cpu => Ok(cpu::plan_visibility(bvh, facets, views, jobs, params)),
            Evaluator::Gpu(ctx, mesh) => gpu::plan_visibility(ctx, mesh, views, jobs, params),
        }
    }
}

struct BoxNode {
    facets: Vec<u32>,
    depth: u32,
}

fn area(f: &Facet) -> f64 {
    f.centroid[3] as f64
}

fn centroid(f: &Facet) -> Vec3 {
    Vec3::from_slice(&f.centroid[..3])
}

fn normal(f: &Facet) -> Vec3 {
    Vec3::from_slice(&f.normal[..3])
}

/// Splits a box's facets in two: by normal direction when their area-weighted mean normal is
/// shorter than `cos_max` (no single direction suits them), else at the median along the
/// longest side of their centroids' box.
fn split(facets: &[Facet], ids: &[u32], coherence: f32, cos_max: f32) -> (Vec<u32>, Vec<u32>) {
    let mut ids = ids.to_vec();
    if coherence < cos_max {
        // The normal component of largest area-weighted variance.
        let (mut s, mut s2, mut sa) = ([0f64; 3], [0f64; 3], 0f64);
        for &i in &ids {
            let f = &facets[i as usize];
            let a = area(f);
            for k in 0..3 {
                s[k] += a * f.normal[k] as f64;
                s2[k] += a * (f.normal[k] as f64).powi(2);
            }
            sa += a;
        }
        let var: Vec<f64> = (0..3).map(|k| s2[k] / sa - (s[k] / sa).powi(2)).collect();
        let k = (0..3)
            .max_by(|&a, &b| var[a].total_cmp(&var[b]))
            .unwrap_or(0);
        let mean = (s[k] / sa) as f32;
        let (a, b): (Vec<u32>, Vec<u32>) = ids
            .iter()
            .partition(|&&i| facets[i as usize].normal[k] < mean);
        if !a.is_empty() && !b.is_empty() {
            return (a, b);
        }
    }
    let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
    for &i in &ids {
        let c = centroid(&facets[i as usize]);
        lo = lo.min(c);
        hi = hi.max(c);
    }
    let ext = hi - lo;
    let k = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    ids.sort_by(|&a, &b| {
        facets[a as usize].centroid[k]
            .total_cmp(&facets[b as usize].centroid[k])
            .then(a.cmp(&b))
    });
    let half = ids.len() / 2;
    let b = ids.split_off(half);
    (ids, b)
}

/// Per-constraint margins of `facet` in the view `v` (positive: met).
pub fn facet_margins(f: &Facet, v: &ViewDevices, t: &Thresholds) -> Margins {
    let p = VisParams::new(t, 0);
    let (c, n) = (centroid(f), normal(f));
    let cam = cpu::look(&v.camera, c, n, &p);
    let prj = cpu::look(&v.projector, c, n, &p);
    let edge = |l: &cpu::Look, d: &DeviceParams| {
        let m =
            l.px.x
                .min(l.px.y)
                .min(d.dist1[1] - l.px.x)
                .min(d.dist1[2] - l.px.y);
        if l.depth > 0.0 {
            m - t.margin_px
        } else {
            f32::NEG_INFINITY
        }
    };
    let f_cam = v.camera.intrinsics[0].min(v.camera.intrinsics[1]);
    let f_prj = v.projector.intrinsics[0].min(v.projector.intrinsics[1]);
    let inc = |l: &cpu::Look| (l.c / l.d).clamp(-1.0, 1.0).acos().to_degrees();
    Margins {
        camera_frame_px: edge(&cam, &v.camera),
        projector_frame_px: edge(&prj, &v.projector),
        resolution_mm: t.max_footprint_mm - cam.d2 / (f_cam * cam.c),
        density_per_mm2: f_prj * f_prj * prj.c / (prj.d2 * prj.d) - t.min_density_per_mm2,
        focus_mm: (cam.depth - t.near_mm).min(t.far_mm - cam.depth),
        incidence_deg: t.cos_max_incidence.acos().to_degrees() - inc(&cam).max(inc(&prj)),
        predicted_error_mm: None,
    }
}

fn min_margins(a: Margins, b: Margins) -> Margins {
    Margins {
        camera_frame_px: a.camera_frame_px.min(b.camera_frame_px),
        projector_frame_px: a.projector_frame_px.min(b.projector_frame_px),
        resolution_mm: a.resolution_mm.min(b.resolution_mm),
        density_per_mm2: a.density_per_mm2.min(b.density_per_mm2),
        focus_mm: a.focus_mm.min(b.focus_mm),
        incidence_deg: a.incidence_deg.min(b.incidence_deg),
        predicted_error_mm: a.predicted_error_mm,
    }
}

fn infinite_margins() -> Margins {
    let i = f32::INFINITY;
    Margins {
        camera_frame_px: i,
        projector_frame_px: i,
        resolution_mm: i,
        density_per_mm2: i,
        focus_mm: i,
        incidence_deg: i,
        predicted_error_mm: None,
    }
}

/// The camera footprint d / (f cos θ) of facet `f` in view `v` (mm per px).
fn footprint(f: &Facet, v: &ViewDevices, t: &Thresholds) -> f64 {
    let p = VisParams::new(t, 0);
    let cam = cpu::look(&v.camera, centroid(f), normal(f), &p);
    let f_cam = v.camera.intrinsics[0].min(v.camera.intrinsics[1]);
    (cam.d2 / (f_cam * cam.c)) as f64
}

/// Memory of the planner per triangle (bytes) besides its visibility jobs: the mesh (18), the
/// facets (32), the BVH with its build (about 250).
pub const PLAN_BYTES_PER_TRIANGLE: u64 = 300;
/// Memory of one visibility job (bytes): the (facet, view) pair and its failure mask.
pub const PLAN_BYTES_PER_JOB: u64 = 12;
/// The most grid cells of `car-panel:NXxNY` (NX·NY; two triangles a cell): 2²⁶, 134 M
/// triangles, beyond what the planner handles in hours.
pub const MAX_CAR_PANEL_CELLS: u64 = 1 << 26;

/// Checks that planning a part of `triangles` with `rolls` roll angles fits in memory: the
/// part's own structures and the first search level's `triangles × rolls` jobs.
pub fn check_plan_memory(triangles: u64, rolls: u64) -> Result<()> {
    let per = PLAN_BYTES_PER_JOB
        .checked_mul(rolls)
        .and_then(|j| j.checked_add(PLAN_BYTES_PER_TRIANGLE))
        .ok_or_else(|| Error::param("search.rolls_deg", "too many roll angles"))?;
    crate::limits::check_items_memory(
        "part",
        &format!("planning {triangles} triangles with {rolls} roll angles"),
        triangles,
        per,
    )
}

/// Checks, before they are allocated, that `facets × views` visibility jobs (`what`) fit in
/// memory.
fn check_jobs_memory(what: &str, facets: usize, views: usize) -> Result<()> {
    let jobs = crate::limits::product("part", &[facets as u64, views as u64])?;
    crate::limits::check_items_memory(
        "part",
        &format!("{what}: {facets} facets × {views} views"),
        jobs,
        PLAN_BYTES_PER_JOB,
    )
}

/// What [`plan_mesh`] returns besides the plan: the part's BVH and facets, for reuse.
pub struct PlanContext {
    /// The part's BVH.
    pub bvh: Bvh,
    /// The part's facets.
    pub facets: Vec<Facet>,
    /// The rig planned with.
    pub rig: Rig,
    /// The validated thresholds.
    pub thresholds: Thresholds,
}

/// Plans views over `mesh` (the part frame, mm) with `cfg`, on `gpu` or the CPU twin.
pub fn plan_mesh(
    mesh: &Mesh,
    part_name: &str,
    cfg: &PlanConfig,
    gpu_ctx: Option<&GpuContext>,
) -> Result<(Plan, PlanContext)> {
    let t_all = Instant::now();
    cfg.validate()?;
    let rig = Rig::new(&cfg.rig)?;
    let t = cfg.constraints.thresholds()?;
    check_workspace(mesh, &cfg.workspace)?;
    check_feasible(&rig, &cfg.constraints, &cfg.search)?;
    check_plan_memory(
        mesh.triangles.len() as u64,
        cfg.search.rolls_deg.len() as u64,
    )?;
    let facets = facets_of(mesh, "part")?;
    let t0 = Instant::now();
    let bvh = Bvh::build(mesh);
    let bvh_s = t0.elapsed().as_secs_f64();
    let eval = match gpu_ctx {
        Some(ctx) => Evaluator::Gpu(ctx, Box::new(gpu::GpuPlanMesh::upload(ctx, &bvh, &facets)?)),
        None => Evaluator::Cpu,
    };
    let params = VisParams::new(&t, 0);
    let mut timings = PlanTimings {
        bvh_s,
        ..Default::default()
    };
    let valid: Vec<u32> = (0..facets.len() as u32)
        .filter(|&i| area(&facets[i as usize]) > 0.0)
        .collect();
    let total_area: f64 = valid.iter().map(|&i| area(&facets[i as usize])).sum();
    // The error model: reported with `[constraints.predicted_error]`, a constraint with its
    // `max_mm` (after the kernel, on the jobs that meet every other constraint).
    let pe = cfg.constraints.predicted_error.as_ref();
    let bound = pe.and_then(|p| p.max_mm.map(|m| (p, m)));
    let mut error_s = 0f64;
    let mut apply_bound = |masks: &mut [u32], jobs: &[[u32; 2]], views: &[ViewDevices]| {
        if let Some((pe, max)) = bound {
            let te = Instant::now();
            predicted::apply(masks, jobs, &facets, views, pe, max);
            error_s += te.elapsed().as_secs_f64();
        }
    };

    // The recursive search, a level at a time.
    let t_search = Instant::now();
    let rolls = &cfg.search.rolls_deg;
    let mut level = vec![BoxNode {
        facets: valid.clone(),
        depth: 0,
    }];
    let mut views: Vec<(Mat4, ViewDevices, u32, Vec<u32>)> = Vec::new();
    // Facets a leaf's best candidate missed, with that candidate's mask.
    let mut missed: Vec<(u32, u32)> = Vec::new();
    let task =
        crate::progress::Task::new("planning", "search levels", cfg.search.max_depth as u64 + 1);
    while !level.is_empty() {
        crate::interrupt::check()?;
        task.step(&format!("{} boxes", level.len()));
        // Candidates: every node × roll whose mean normal exists.
        let mut cand_views = Vec::new();
        let mut cand_poses = Vec::new();
        let mut node_cands: Vec<Option<(usize, f32)>> = Vec::new();
        let mut jobs = Vec::new();
        for node in &level {
            let (mut sa, mut sc, mut sn) = (0f64, glam::DVec3::ZERO, glam::DVec3::ZERO);
            for &i in &node.facets {
                let f = &facets[i as usize];
                sa += area(f);
                sc += centroid(f).as_dvec3() * area(f);
                sn += normal(f).as_dvec3() * area(f);
            }
            let coherence = (sn.length() / sa) as f32;
            if sn.length() < 1e-9 * sa {
                node_cands.push(None);
                continue;
            }
            let (c, n) = ((sc / sa).as_vec3(), sn.normalize().as_vec3());
            node_cands.push(Some((cand_views.len(), coherence)));
            for &roll in rolls {
                let m = candidate_pose(c, n, cfg.search.target_height_mm, roll);
                let v = cand_views.len() as u32;
                cand_poses.push(m);
                cand_views.push(view_devices(&rig, &m));
                jobs.extend(node.facets.iter().map(|&f| [f, v]));
            }
        }
        let tv = Instant::now();
        let mut masks = eval.eval(&bvh, &facets, &cand_views, &jobs, &params)?;
        timings.visibility_s += tv.elapsed().as_secs_f64();
        apply_bound(&mut masks, &jobs, &cand_views);
        timings.jobs += jobs.len() as u64;
        timings.candidates += cand_views.len() as u64;
        let mut next = Vec::new();
        let mut offset = 0usize;
        for (node, cand) in level.iter().zip(&node_cands) {
            let nf = node.facets.len();
            let leaf = node.depth >= cfg.search.max_depth || nf <= cfg.search.min_facets.max(1);
            let coherence = cand.map_or(0.0, |c| c.1);
            if let Some((first, _)) = *cand {
                // The roll that sees the most area.
                let mut best = (0usize, -1.0f64);
                for r in 0..rolls.len() {
                    let m = &masks[offset + r * nf..offset + (r + 1) * nf];
                    let seen: f64 = node
                        .facets
                        .iter()
                        .zip(m)
                        .filter(|(_, &k)| k == 0)
                        .map(|(&i, _)| area(&facets[i as usize]))
                        .sum();
                    if seen > best.1 {
                        best = (r, seen);
                    }
                }
                let m = &masks[offset + best.0 * nf..offset + (best.0 + 1) * nf];
                offset += rolls.len() * nf;
                let all = m.iter().all(|&k| k == 0);
                let node_area: f64 = node.facets.iter().map(|&i| area(&facets[i as usize])).sum();
                if !all && !leaf && best.1 >= cfg.search.accept_fraction as f64 * node_area {
                    // Most of the box is seen: keep the view for that, and search a box
                    // fitted to the facets it misses.
                    let (seen, rest): (Vec<_>, Vec<_>) = node
                        .facets
                        .iter()
                        .zip(m)
                        .map(|(&i, &k)| (i, k))
                        .partition(|&(_, k)| k == 0);
                    let v = first + best.0;
                    views.push((
                        cand_poses[v],
                        cand_views[v],
                        node.depth,
                        seen.into_iter().map(|x| x.0).collect(),
                    ));
                    next.push(BoxNode {
                        facets: rest.into_iter().map(|x| x.0).collect(),
                        depth: node.depth + 1,
                    });
                    continue;
                }
                if all || leaf {
                    let seen: Vec<u32> = node
                        .facets
                        .iter()
                        .zip(m)
                        .filter(|(_, &k)| k == 0)
                        .map(|(&i, _)| i)
                        .collect();
                    missed.extend(
                        node.facets
                            .iter()
                            .zip(m)
                            .filter(|(_, &k)| k != 0)
                            .map(|(&i, &k)| (i, k)),
                    );
                    if !seen.is_empty() {
                        let v = first + best.0;
                        views.push((cand_poses[v], cand_views[v], node.depth, seen));
                    }
                    continue;
                }
            } else if leaf {
                // Normals cancel out (e.g. the two faces of a sliver): no candidate.
                missed.extend(node.facets.iter().map(|&i| (i, fail::CAMERA_BACKFACING)));
                continue;
            }
            let (a, b) = split(&facets, &node.facets, coherence, t.cos_max_incidence);
            for half in [a, b] {
                if !half.is_empty() {
                    next.push(BoxNode {
                        facets: half,
                        depth: node.depth + 1,
                    });
                }
            }
        }
        level = next;
    }

    // Every facet against every accepted view, then a greedy set cover: the view that adds
    // the most uncovered area first, until no view adds any. Views the search found for small
    // leftover boxes often see what others see too; they are dropped. Each facet goes to the
    // first chosen view that sees it.
    let accepted: Vec<ViewDevices> = views.iter().map(|v| v.1).collect();
    let nv = accepted.len();
    check_jobs_memory("the accepted views", valid.len(), nv)?;
    let jobs: Vec<[u32; 2]> = valid
        .iter()
        .flat_map(|&f| (0..nv as u32).map(move |v| [f, v]))
        .collect();
    let tv = Instant::now();
    let mut masks = eval.eval(&bvh, &facets, &accepted, &jobs, &params)?;
    timings.visibility_s += tv.elapsed().as_secs_f64();
    apply_bound(&mut masks, &jobs, &accepted);
    timings.jobs += jobs.len() as u64;
    let sees = |k: usize, v: usize| masks[k * nv + v] == 0;
    let mut covered = vec![false; valid.len()];
    let mut chosen: Vec<usize> = Vec::new();
    let mut assigned: Vec<Vec<u32>> = vec![Vec::new(); nv];
    loop {
        let gain = |v: usize| -> f64 {
            (0..valid.len())
                .filter(|&k| !covered[k] && sees(k, v))
                .map(|k| area(&facets[valid[k] as usize]))
                .sum()
        };
        let best = (0..nv)
            .filter(|v| !chosen.contains(v))
            .map(|v| (v, gain(v)))
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)));
        match best {
            Some((v, g)) if g > 0.0 => {
                for k in 0..valid.len() {
                    if !covered[k] && sees(k, v) {
                        covered[k] = true;
                        assigned[v].push(valid[k]);
                    }
                }
                chosen.push(v);
            }
            _ => break,
        }
    }
    let own: HashMap<u32, u32> = missed.iter().copied().collect();
    let mut uncovered = Vec::new();
    let mut uncovered_masks = Vec::new();
    for (k, &f) in valid.iter().enumerate() {
        if !covered[k] {
            uncovered.push(f);
            uncovered_masks.push(own.get(&f).copied().unwrap_or_else(|| {
                (0..nv)
                    .map(|v| masks[k * nv + v])
                    .fold(u32::MAX, |a, m| a & m)
            }));
        }
    }
    let views: Vec<(Mat4, ViewDevices, u32, Vec<u32>)> = chosen
        .iter()
        .map(|&v| {
            let (m, d, depth, _) = &views[v];
            (*m, *d, *depth, std::mem::take(&mut assigned[v]))
        })
        .collect();
    timings.search_s = t_search.elapsed().as_secs_f64();

    let mut planned = Vec::new();
    let (mut fp_sum, mut fp_area) = (0f64, 0f64);
    let mut error_pairs: Vec<(f64, f64)> = Vec::new();
    for (m, vd, depth, mut ids) in views {
        ids.sort_unstable();
        let errors = pe.map(|pe| {
            let te = Instant::now();
            let e: Vec<f64> = ids
                .par_iter()
                .map(|&i| predicted::predicted_mm(&facets[i as usize], &vd.camera, pe))
                .collect();
            error_s += te.elapsed().as_secs_f64();
            e
        });
        let mut margins = infinite_margins();
        let mut a = 0f64;
        for &i in &ids {
            let f = &facets[i as usize];
            margins = min_margins(margins, facet_margins(f, &vd, &t));
            a += area(f);
            fp_sum += footprint(f, &vd, &t) * area(f);
            fp_area += area(f);
        }
        if let Some(e) = &errors {
            let worst = e.iter().copied().fold(0.0, f64::max);
            margins.predicted_error_mm = bound.map(|(_, max)| (max - worst) as f32);
            error_pairs.extend(
                ids.iter()
                    .zip(e)
                    .map(|(&i, &x)| (x, area(&facets[i as usize]))),
            );
        }
        let r = posed_rig(&rig, &m);
        planned.push(PlannedView {
            sensor_to_part: m.to_cols_array_2d(),
            camera_centre_mm: r.camera.frame.origin.to_array(),
            projector_centre_mm: r.projector.frame.origin.to_array(),
            camera_axis: r.camera.frame.z.to_array(),
            depth,
            facets: ids,
            area_mm2: a,
            margins,
            predicted_error_mm: errors.map(|e| e.into_iter().map(|x| x as f32).collect()),
        });
    }
    let coverage = coverage_of(&facets, &valid, total_area, uncovered, uncovered_masks);

    let tn = Instant::now();
    let naive = naive_plan(
        mesh, &rig, cfg, &t, &bvh, &facets, &valid, total_area, &eval,
    )?;
    timings.naive_s = tn.elapsed().as_secs_f64();
    timings.error_s = pe.map(|_| error_s);
    let predicted_error = pe.map(|pe| ErrorStats::of(error_pairs, pe.confidence));
    timings.total_s = t_all.elapsed().as_secs_f64();
    let device = gpu_ctx.map_or_else(
        || format!("cpu ({} threads)", rayon::current_num_threads()),
        |g| g.describe(),
    );
    let plan = Plan {
        format: "gcls-plan".into(),
        version: 1,
        part: part_name.to_string(),
        triangles: mesh.triangles.len(),
        area_mm2: total_area,
        config: cfg.clone(),
        views: planned,
        coverage,
        mean_footprint_mm: fp_sum / fp_area.max(f64::MIN_POSITIVE),
        predicted_error,
        naive,
        device,
        timings,
    };
    Ok((
        plan,
        PlanContext {
            bvh,
            facets,
            rig,
            thresholds: t,
        },
    ))
}

fn coverage_of(
    facets: &[Facet],
    valid: &[u32],
    total_area: f64,
    uncovered: Vec<u32>,
    masks: Vec<u32>,
) -> Coverage {
    let un_area: f64 = uncovered.iter().map(|&i| area(&facets[i as usize])).sum();
    let by_reason = fail::NAMES
        .iter()
        .map(|&(b, name)| {
            let a: f64 = uncovered
                .iter()
                .zip(&masks)
                .filter(|(_, &m)| m & b != 0)
                .map(|(&i, _)| area(&facets[i as usize]))
                .sum();
            (name.to_string(), a)
        })
        .filter(|(_, a)| *a > 0.0)
        .collect();
    Coverage {
        area_fraction: 1.0 - un_area / total_area.max(f64::MIN_POSITIVE),
        covered_facets: valid.len() - uncovered.len(),
        facets: valid.len(),
        uncovered_facets: uncovered,
        uncovered_masks: masks,
        uncovered_area_by_reason_mm2: by_reason,
    }
}

/// The most views of the naive grid plan.
pub const MAX_NAIVE_VIEWS: u64 = 1 << 16;

/// The naive plan: straight-down views on a grid over the part's bounding box, spaced by the
/// camera's field at the target height less the overlap, the box's mid-height at the target
/// height.
#[expect(
    clippy::too_many_arguments,
    reason = "the naive plan reads the part, rig, config, thresholds and the evaluated facets"
)]
fn naive_plan(
    mesh: &Mesh,
    rig: &Rig,
    cfg: &PlanConfig,
    t: &Thresholds,
    bvh: &Bvh,
    facets: &[Facet],
    valid: &[u32],
    total_area: f64,
    eval: &Evaluator,
) -> Result<NaivePlan> {
    let (lo, hi) = mesh.bounds();
    let depth = rig.camera.frame.origin.z - cfg.search.target_height_mm;
    let fx = rig.camera.width as f32 * depth / rig.camera.focal_px.x;
    let fy = rig.camera.height as f32 * depth / rig.camera.focal_px.y;
    let keep = 1.0 - cfg.search.naive_overlap.clamp(0.0, 0.9);
    let nx = (((hi.x - lo.x) / (fx * keep)).ceil() as u32).max(1);
    let ny = (((hi.y - lo.y) / (fy * keep)).ceil() as u32).max(1);
    let zc = 0.5 * (lo.z + hi.z);
    let cells = nx as u64 * ny as u64;
    if cells > MAX_NAIVE_VIEWS {
        return Err(Error::param(
            "rig.camera",
            format!(
                "the naive grid over the part would need {nx}x{ny} views (the camera's field at the target height is {fx:.3} x {fy:.3} mm), more than {MAX_NAIVE_VIEWS}"
            ),
        ));
    }
    check_jobs_memory("the naive grid", valid.len(), cells as usize)?;
    let mut views = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let x = lo.x + (hi.x - lo.x) * (i as f32 + 0.5) / nx as f32;
            let y = lo.y + (hi.y - lo.y) * (j as f32 + 0.5) / ny as f32;
            let m = candidate_pose(
                Vec3::new(x, y, zc),
                Vec3::Z,
                cfg.search.target_height_mm,
                0.0,
            );
            views.push(view_devices(rig, &m));
        }
    }
    let nv = views.len();
    let jobs: Vec<[u32; 2]> = valid
        .iter()
        .flat_map(|&f| (0..nv as u32).map(move |v| [f, v]))
        .collect();
    let mut masks = eval.eval(bvh, facets, &views, &jobs, &VisParams::new(t, 0))?;
    let pe = cfg.constraints.predicted_error.as_ref();
    if let Some((pe, max)) = pe.and_then(|p| p.max_mm.map(|m| (p, m))) {
        predicted::apply(&mut masks, &jobs, facets, &views, pe, max);
    }
    // The predicted error of each covered facet in its best view.
    let predicted_error = pe.map(|pe| {
        let pairs: Vec<(f64, f64)> = valid
            .par_iter()
            .enumerate()
            .filter_map(|(k, &f)| {
                let fa = &facets[f as usize];
                let e = (0..nv)
                    .filter(|&v| masks[k * nv + v] == 0)
                    .map(|v| predicted::predicted_mm(fa, &views[v].camera, pe))
                    .fold(f64::INFINITY, f64::min);
                e.is_finite().then(|| (e, area(fa)))
            })
            .collect();
        ErrorStats::of(pairs, pe.confidence)
    });
    let mut useful = vec![false; nv];
    let mut uncovered = Vec::new();
    let (mut fp_sum, mut fp_area) = (0f64, 0f64);
    for (k, &f) in valid.iter().enumerate() {
        let m = &masks[k * nv..(k + 1) * nv];
        let mut best = f64::INFINITY;
        for v in 0..nv {
            if m[v] == 0 {
                useful[v] = true;
                best = best.min(footprint(&facets[f as usize], &views[v], t));
            }
        }
        if best.is_finite() {
            fp_sum += best * area(&facets[f as usize]);
            fp_area += area(&facets[f as usize]);
        } else {
            uncovered.push(f);
        }
    }
    let mut coverage = coverage_of(facets, valid, total_area, uncovered, Vec::new());
    coverage.uncovered_facets.clear();
    Ok(NaivePlan {
        views: nv,
        grid: [nx, ny],
        useful_views: useful.iter().filter(|&&u| u).count(),
        coverage,
        mean_footprint_mm: fp_sum / fp_area.max(f64::MIN_POSITIVE),
        predicted_error,
    })
}

/// Loads a part: an OBJ, a scene file (its meshes merged), or the built-in car panel
/// (`car-panel`, 59,752 triangles, or `car-panel:NXxNY` with NX × NY grid cells).
pub fn load_part(path: &Path) -> Result<Mesh> {
    let name = path.to_string_lossy();
    if let Some(rest) = name.strip_prefix("car-panel") {
        let mut spec = crate::mesh::CarPanelSpec::default();
        if let Some(cells) = rest.strip_prefix(':') {
            let bad = || {
                Error::param(
                    "part",
                    crate::limits::cut_long_lines(&format!(
                        "'{name}': expected car-panel:NXxNY (grid cells, at least 2 each)"
                    )),
                )
            };
            let (a, b) = cells.split_once('x').ok_or_else(bad)?;
            let nx: u32 = a.parse().map_err(|_| bad())?;
            let ny: u32 = b.parse().map_err(|_| bad())?;
            if nx < 2 || ny < 2 {
                return Err(bad());
            }
            let cells = nx as u64 * ny as u64;
            if cells > MAX_CAR_PANEL_CELLS {
                return Err(Error::param(
                    "part",
                    format!(
                        "'{name}': {nx} × {ny} = {cells} grid cells, more than the {MAX_CAR_PANEL_CELLS} the planner takes"
                    ),
                ));
            }
            // Two triangles a cell, the flanges' rows beside.
            crate::limits::check_items_memory(
                "part",
                &format!("the car panel's {} triangles", 2 * cells),
                2 * cells,
                PLAN_BYTES_PER_TRIANGLE,
            )?;
            spec.cells = [nx, ny];
        } else if !rest.is_empty() {
            return crate::errormap::load_mesh(path);
        }
        return Ok(Mesh::car_panel(&spec));
    }
    crate::errormap::load_mesh(path)
}

/// `gcls plan PART -o plan.json`: plans, writes the plan through the guarded output
/// ([`crate::io::OutputFiles`]: only over a plan gcls wrote, never over an input) and returns it.
pub fn run(
    part: &Path,
    out: &Path,
    cfg: &PlanConfig,
    gpu_ctx: Option<&GpuContext>,
) -> Result<Plan> {
    let mesh = load_part(part)?;
    // The output is checked once the inputs are noted, before the search.
    crate::io::precheck_file(out, crate::io::FileKind::Json)?;
    let (plan, _) = plan_mesh(&mesh, &part.display().to_string(), cfg, gpu_ctx)?;
    let mut bytes = serde_json::to_vec_pretty(&plan).map_err(|e| Error::io(out, e.into()))?;
    bytes.push(b'\n');
    let mut files = crate::io::OutputFiles::new();
    files.add(out, crate::io::FileKind::Json, &bytes)?;
    files.commit()?;
    Ok(plan)
}

/// One line per view and the coverage, for the terminal ([`Plan`]'s `Display` and a newline).
pub fn summary(plan: &Plan) -> String {
    format!("{plan}\n")
}

/// The lines `gcls plan` prints: the part and its coverage, the area left uncovered per
/// reason, the timings (no final newline).
impl std::fmt::Display for Plan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{}: {} triangles, {:.0} mm²; {} views cover {:.2} % of the area ({} of {} facets); naive grid {}x{}: {} views ({} useful), {:.2} %",
            self.part,
            self.triangles,
            self.area_mm2,
            self.views.len(),
            100.0 * self.coverage.area_fraction,
            self.coverage.covered_facets,
            self.coverage.facets,
            self.naive.grid[0],
            self.naive.grid[1],
            self.naive.views,
            self.naive.useful_views,
            100.0 * self.naive.coverage.area_fraction
        )?;
        for (name, a) in &self.coverage.uncovered_area_by_reason_mm2 {
            writeln!(f, "  uncovered {a:.1} mm²: {name}")?;
        }
        if let (Some(p), Some(n)) = (&self.predicted_error, &self.naive.predicted_error) {
            let bound = self
                .config
                .constraints
                .predicted_error
                .as_ref()
                .and_then(|pe| pe.max_mm)
                .map_or_else(|| "no bound".to_string(), |m| format!("bound {m} mm"));
            writeln!(
                f,
                "  predicted error at {:.0} % ({bound}): planned mean {:.4}, p95 {:.4}, max {:.4} mm; naive grid mean {:.4}, p95 {:.4}, max {:.4} mm",
                100.0 * p.confidence,
                p.mean_mm,
                p.p95_mm,
                p.max_mm,
                n.mean_mm,
                n.p95_mm,
                n.max_mm
            )?;
        }
        write!(
            f,
            "  {:.2} s in all ({} candidates, {} visibility jobs in {:.2} s, on {})",
            self.timings.total_s,
            self.timings.candidates,
            self.timings.jobs,
            self.timings.visibility_s,
            self.device
        )
    }
}

/// `gcls bench`'s planning timings: the default plan of the car panel at grid sizes giving
/// about 15 k, 60 k and (without `quick`) 100 k and 240 k triangles, on `gpu` and on the CPU
/// twin; `(triangles, GPU s, CPU s)` per size, best of one run each.
pub fn bench_points(
    quick: bool,
    gpu_ctx: Option<&GpuContext>,
) -> Result<Vec<(f64, Option<f64>, f64)>> {
    let cells: &[[u32; 2]] = if quick {
        &[[100, 62], [200, 125]]
    } else {
        &[[100, 62], [200, 125], [260, 162], [400, 250]]
    };
    let cfg = PlanConfig::default();
    let mut out = Vec::new();
    for &c in cells {
        let mesh = Mesh::car_panel(&crate::mesh::CarPanelSpec {
            cells: c,
            ..Default::default()
        });
        let g = match gpu_ctx {
            Some(ctx) => Some(
                plan_mesh(&mesh, "car-panel", &cfg, Some(ctx))?
                    .0
                    .timings
                    .total_s,
            ),
            None => None,
        };
        let cpu = plan_mesh(&mesh, "car-panel", &cfg, None)?.0.timings.total_s;
        out.push((mesh.triangles.len() as f64, g, cpu));
    }
    Ok(out)
}
