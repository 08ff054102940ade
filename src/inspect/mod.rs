//! Whole-part inspection by synthesis (paper 002, Figs. 1 and 8): every view of a plan is
//! scanned with the robot-held rig at its pose, decoded and measured with the sensor's one
//! calibration, and its points are mapped into the part frame by the planned pose; optionally
//! a pose error is added (the robot's) and each view is registered by point-to-plane ICP
//! against the CAD (nearest CAD samples from an R*-tree, `rstar`). The clouds are merged
//! (where several views see one voxel, the points of the view that sampled it most densely are
//! kept, each point keeping its view), and one error
//! map of the whole part against the CAD is written: the merged cloud and the mesh with
//! per-vertex error as PLY, pictures from three angles, a histogram and `report.md`.

pub mod icp;
pub mod picture;

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use glam::{DMat4, DVec3, Mat4, Vec3};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::errormap::ErrorStats;
use crate::gpu::GpuContext;
use crate::mesh::Mesh;
use crate::plan::Plan;
use crate::scene::{Scene, SceneFile};

/// How to inspect.
#[derive(Clone, Debug, Serialize)]
pub struct InspectOptions {
    /// Robot pose error: translation σ per axis (mm).
    pub pose_error_mm: f32,
    /// Robot pose error: rotation σ per axis (degrees).
    pub pose_error_deg: f32,
    /// Register each view by ICP against the CAD.
    pub icp: bool,
    /// Noise and pose-error seed.
    pub seed: u64,
    /// Samples per pixel along each axis of the synthesis.
    pub supersampling: u32,
    /// Calibration plane heights (mm), one at 0.
    pub calibration_heights_mm: Vec<f32>,
    /// Merge voxel edge (mm): of the views that see one voxel, only the points of the view with
    /// the most points there are kept.
    pub merge_voxel_mm: f32,
}

/// The most views of a plan `gcls inspect` scans (each a synthesis, a decode and a
/// measurement).
pub const MAX_VIEWS: usize = 10_000;
/// Memory kept per camera pixel of every view until the merge (bytes): its point.
pub const INSPECT_BYTES_PER_VIEW_PX: u64 = 12;
/// The largest pose-error σ of a translation (mm).
pub const MAX_POSE_ERROR_MM: f32 = 50.0;
/// The largest pose-error σ of a rotation (degrees).
pub const MAX_POSE_ERROR_DEG: f32 = 10.0;

impl InspectOptions {
    /// Checks the options (errors name the flag).
    pub fn validate(&self) -> Result<()> {
        crate::limits::check_f64(
            "--pose-error-mm",
            self.pose_error_mm as f64,
            0.0,
            MAX_POSE_ERROR_MM as f64,
        )?;
        crate::limits::check_f64(
            "--pose-error-deg",
            self.pose_error_deg as f64,
            0.0,
            MAX_POSE_ERROR_DEG as f64,
        )?;
        crate::limits::check_count("supersampling", self.supersampling as u64, 1, 8)?;
        crate::limits::check_count(
            "calibration_heights_mm",
            self.calibration_heights_mm.len() as u64,
            3,
            16,
        )?;
        if !(self.merge_voxel_mm > 0.0 && self.merge_voxel_mm.is_finite()) {
            return Err(Error::param(
                "merge_voxel_mm",
                format!("must be positive and finite, got {}", self.merge_voxel_mm),
            ));
        }
        Ok(())
    }

    /// The defaults with the `gcls inspect` flags laid over them.
    pub fn from_flags(pose_error_mm: f32, pose_error_deg: f32, icp: bool, seed: u64) -> Self {
        InspectOptions {
            pose_error_mm,
            pose_error_deg,
            icp,
            seed,
            ..Default::default()
        }
    }
}

impl Default for InspectOptions {
    fn default() -> Self {
        InspectOptions {
            pose_error_mm: 0.0,
            pose_error_deg: 0.0,
            icp: false,
            seed: 18,
            supersampling: 1,
            calibration_heights_mm: vec![0.0, 45.0, 90.0],
            merge_voxel_mm: 0.5,
        }
    }
}

/// One view's result.
#[derive(Clone, Debug, Serialize)]
pub struct ViewReport {
    /// The view's index in the plan.
    pub view: usize,
    /// Valid measured points.
    pub points: usize,
    /// Area fraction of the part whose facets got at least one valid decoded pixel here.
    pub decoded_area_fraction: f64,
    /// The pose error applied (translation mm, rotation degrees, magnitudes).
    pub pose_error_mm: f64,
    /// The rotation error applied (degrees).
    pub pose_error_deg: f64,
    /// After ICP: the remaining pose error (mm at the view's points, RMS) and the iterations.
    pub icp_residual_pose_mm: Option<f64>,
    /// ICP iterations, where ICP ran.
    pub icp_iterations: Option<u32>,
    /// Signed point-to-CAD error of the view's points in the part frame.
    pub errors: ErrorStats,
    /// Wall-clock time of the view (s).
    pub seconds: f64,
}

/// The whole inspection.
#[derive(Clone, Debug, Serialize)]
pub struct InspectReport {
    /// The part file.
    pub part: String,
    /// Triangles in the part.
    pub triangles: usize,
    /// Every view's result.
    pub views: Vec<ViewReport>,
    /// Planned coverage (area fraction) and the coverage the scans decoded (union of views).
    pub planned_area_fraction: f64,
    /// Area fraction of the part the scans decoded (union of the views).
    pub decoded_area_fraction: f64,
    /// Merged points and their error.
    pub merged_points: usize,
    /// Signed point-to-CAD error of the merged points (mm).
    pub merged: ErrorStats,
    /// Fraction of the camera pixels with a valid calibration.
    pub calibration_valid_fraction: f64,
    /// Wall-clock time of the calibration (s).
    pub calibration_s: f64,
    /// Wall-clock time of the whole inspection (s).
    pub total_s: f64,
    /// The device that ran the kernels (`gpu` or `cpu`).
    pub device: String,
    /// The options it ran with.
    pub options: InspectOptions,
}

/// A merged point: part-frame position (mm), signed error (mm), the view it came from and how
/// many views saw its voxel.
#[derive(Clone, Copy, Debug)]
pub struct MergedPoint {
    /// Part-frame position (mm).
    pub p: [f32; 3],
    /// Signed error (mm).
    pub error_mm: f32,
    /// The view it came from.
    pub view: u32,
    /// Views that saw its voxel.
    pub views: u32,
}

/// A SplitMix64 step: reproducible pose errors.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E3779B97F4A7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
    z ^ (z >> 31)
}

/// A standard normal deviate (Box–Muller).
fn gauss(state: &mut u64) -> f64 {
    let u1 = ((splitmix(state) >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (splitmix(state) >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

fn scene_file(plan: &Plan, seed: u64, ss: u32) -> Result<SceneFile> {
    let mesh: crate::scene::MeshSpec =
        toml::from_str("part = \"plane\"\n").map_err(|e| Error::param("mesh", e.to_string()))?;
    let sensor = crate::scene::SensorSpec {
        bit_depth: 8,
        ..Default::default()
    };
    Ok(SceneFile {
        seed,
        supersampling: ss,
        rig: plan.config.rig.clone(),
        patterns: Default::default(),
        light: Default::default(),
        sensor,
        material: Default::default(),
        mesh: vec![mesh],
    })
}

/// Decoded column codes (projector px), NaN where the decode is invalid.
fn decode_codes(r: &crate::synth::Rendered, gpu: Option<&GpuContext>) -> Result<Vec<f32>> {
    let dec = crate::decode::decode(
        &r.stack,
        &crate::decode::DecodeConfig::default(),
        gpu,
        &mut Default::default(),
    )?;
    let maps = dec
        .axis(crate::pattern::Axis::Columns)
        .ok_or_else(|| Error::param("patterns", "inspection needs a columns axis"))?;
    Ok((0..dec.mask.len())
        .map(|i| {
            if dec.mask[i] == 0 {
                maps.coord_px[i]
            } else {
                f32::NAN
            }
        })
        .collect())
}

/// The sensor's one calibration: planes at `heights` in the sensor frame, fitted with their
/// truth XYZ (exploding vectors).
pub fn calibrate_sensor(
    plan: &Plan,
    opts: &InspectOptions,
    gpu: Option<&GpuContext>,
) -> Result<crate::calibrate::Calibration> {
    let heights = &opts.calibration_heights_mm;
    let Some(ref_plane) = heights.iter().position(|&h| h == 0.0) else {
        return Err(Error::param(
            "calibration_heights_mm",
            format!("needs one plane at 0 mm, got {heights:?}"),
        ));
    };
    let mut codes = Vec::new();
    let mut xyzs = Vec::new();
    let (mut w, mut h) = (0, 0);
    for (k, &z) in heights.iter().enumerate() {
        let mut file = scene_file(
            plan,
            opts.seed.wrapping_add(1000 + k as u64),
            opts.supersampling,
        )?;
        file.mesh[0] = toml::from_str(&format!(
            "part = \"plane\"\nsize_mm = [800.0, 600.0]\ntranslate_mm = [0.0, 0.0, {z:?}]\nalbedo = 0.6\n"
        ))
        .map_err(|e| Error::param("mesh", e.to_string()))?;
        let scene = Scene::from_file(file, Path::new("."))?;
        let r = crate::synth::render(&scene, gpu, &mut |_, _| {})?;
        (w, h) = (r.truth.width, r.truth.height);
        codes.push(decode_codes(&r, gpu)?);
        xyzs.push(r.truth.xyz.iter().flatten().copied().collect::<Vec<f32>>());
    }
    let fit: Vec<crate::calibrate::FitPlane> = heights
        .iter()
        .zip(&codes)
        .zip(&xyzs)
        .map(|((&hh, c), x)| crate::calibrate::FitPlane {
            height_mm: hh,
            code: c,
            xyz: Some(x),
        })
        .collect();
    let (mut cal, _) = crate::calibrate::fit_planes(w, h, &fit, ref_plane, gpu)?;
    cal.axis = Some(crate::pattern::Axis::Columns);
    Ok(cal)
}

fn area_of(mesh: &Mesh, t: usize) -> f64 {
    let [a, b, c] = mesh.triangles[t].map(|k| mesh.positions[k as usize].as_dvec3());
    0.5 * (b - a).cross(c - a).length()
}

/// A random rigid error: translation σ `mm` per axis, rotation σ `deg` per axis, about the
/// point `centre`.
fn pose_error(state: &mut u64, mm: f32, deg: f32, centre: DVec3) -> DMat4 {
    let t = DVec3::new(gauss(state), gauss(state), gauss(state)) * mm as f64;
    let w = DVec3::new(gauss(state), gauss(state), gauss(state)) * (deg as f64).to_radians();
    let r = if w.length() > 0.0 {
        DMat4::from_axis_angle(w.normalize(), w.length())
    } else {
        DMat4::IDENTITY
    };
    DMat4::from_translation(centre + t) * r * DMat4::from_translation(-centre)
}

/// Inspects `mesh` (the part frame) with `plan`: returns the report, the merged cloud and
/// the per-vertex error of the mesh (mm, NaN where no point).
pub fn inspect_mesh(
    mesh: &Mesh,
    plan: &Plan,
    opts: &InspectOptions,
    gpu: Option<&GpuContext>,
) -> Result<(InspectReport, Vec<MergedPoint>, Vec<f32>)> {
    let t_all = Instant::now();
    if plan.triangles != mesh.triangles.len() {
        return Err(Error::param(
            "plan",
            format!(
                "planned for a part of {} triangles, this part has {}",
                plan.triangles,
                mesh.triangles.len()
            ),
        ));
    }
    if plan.views.is_empty() {
        return Err(Error::param("plan.views", "the plan has no views"));
    }
    opts.validate()?;
    crate::limits::check_count("plan.views", plan.views.len() as u64, 1, MAX_VIEWS as u64)?;
    plan.config.validate()?;
    // Every view's points are kept until they are merged: 12 bytes per camera pixel a view.
    let cam = &plan.config.rig.camera;
    crate::limits::check_items_memory(
        "plan.views",
        &format!(
            "the clouds of {} views of {}x{} px",
            plan.views.len(),
            cam.width,
            cam.height
        ),
        crate::limits::product(
            "plan.views",
            &[plan.views.len() as u64, cam.width as u64, cam.height as u64],
        )?,
        INSPECT_BYTES_PER_VIEW_PX,
    )?;
    let t0 = Instant::now();
    let cal = calibrate_sensor(plan, opts, gpu)?;
    let calibration_s = t0.elapsed().as_secs_f64();
    let inputs = crate::measure::HeightInputs::new(&cal);
    let bvh = crate::errormap::distance_bvh(mesh);
    let total_area: f64 = (0..mesh.triangles.len()).map(|t| area_of(mesh, t)).sum();
    let cad = icp::CadSamples::new(mesh);
    let mut rng = opts.seed ^ 0x5eed_0018;
    let mut decoded = vec![false; mesh.triangles.len()];
    let mut views = Vec::new();
    let mut clouds: Vec<Vec<[f32; 3]>> = Vec::new();
    let task = crate::progress::Task::new("inspection", "views", plan.views.len() as u64);
    for (k, v) in plan.views.iter().enumerate() {
        crate::interrupt::check()?;
        task.set(k as u64, plan.views.len() as u64);
        let tv = Instant::now();
        let planned = Mat4::from_cols_array_2d(&v.sensor_to_part).as_dmat4();
        let centre = DVec3::from(v.camera_centre_mm.map(f64::from))
            + DVec3::from(v.camera_axis.map(f64::from))
                * (plan
                    .config
                    .rig
                    .camera
                    .pose
                    .frame("rig.camera.pose")?
                    .origin
                    .z as f64
                    - plan.config.search.target_height_mm as f64);
        let err = pose_error(&mut rng, opts.pose_error_mm, opts.pose_error_deg, centre);
        // The robot places the sensor at `actual`; we believe it is at `planned`.
        let actual = err * planned;
        let to_sensor = actual.inverse().as_mat4();
        let mut file = scene_file(plan, opts.seed.wrapping_add(k as u64), opts.supersampling)?;
        file.mesh.truncate(1);
        let mut scene = Scene::from_file(file, Path::new("."))?;
        scene.mesh = mesh.transformed(to_sensor);
        scene.albedo = vec![0.8; mesh.triangles.len()];
        scene.textures = None;
        let r = crate::synth::render(&scene, gpu, &mut |_, _| {})?;
        let code = decode_codes(&r, gpu)?;
        let (w, h) = (r.truth.width, r.truth.height);
        let m = crate::measure::measure_codes(w, h, &inputs, &code, gpu, &mut Default::default())?;
        let xyz = m
            .xyz_mm
            .as_ref()
            .ok_or_else(|| Error::param("calibration", "no exploding vectors"))?;
        let n = (w * h) as usize;
        let actual_f = actual.as_mat4();
        let mut pts = Vec::new();
        let mut seen = vec![false; mesh.triangles.len()];
        for i in 0..n {
            let p = Vec3::new(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
            if m.mask[i] != 0 || !p.is_finite() {
                continue;
            }
            let tp = Vec3::from(r.truth.xyz[i]);
            if tp.is_finite() {
                let c = bvh.closest_point(actual_f.transform_point3(tp));
                seen[c.triangle as usize] = true;
            }
            pts.push(planned.transform_point3(p.as_dvec3()));
        }
        let dec_area: f64 = (0..seen.len())
            .filter(|&t| seen[t])
            .map(|t| area_of(mesh, t))
            .sum();
        for t in 0..seen.len() {
            decoded[t] |= seen[t];
        }
        let (mut icp_res, mut icp_it) = (None, None);
        if opts.icp && !pts.is_empty() {
            let (fix, it) = icp::register(&cad, &pts, 30);
            // Remaining pose error: how far the corrected points sit from where the true
            // pose puts them (RMS over the points). The points were mapped by `planned`, the
            // scan was taken at `err · planned`, so the exact correction is `err`.
            let truth_fix = err;
            let ms: f64 = pts
                .iter()
                .map(|&p| {
                    (fix.transform_point3(p) - truth_fix.transform_point3(p)).length_squared()
                })
                .sum::<f64>()
                / pts.len() as f64;
            for p in &mut pts {
                *p = fix.transform_point3(*p);
            }
            icp_res = Some(ms.sqrt());
            icp_it = Some(it);
        }
        let pf: Vec<[f32; 3]> = pts.iter().map(|p| p.as_vec3().to_array()).collect();
        let e = crate::errormap::signed_distances(&bvh, &pf);
        let (t_err, r_err) = {
            let (_, rot, tr) = err.to_scale_rotation_translation();
            let (axis, angle) = rot.to_axis_angle();
            let _ = axis;
            let moved = err.transform_point3(centre) - centre;
            let _ = tr;
            (moved.length(), angle.to_degrees())
        };
        views.push(ViewReport {
            view: k,
            points: pf.len(),
            decoded_area_fraction: dec_area / total_area,
            pose_error_mm: t_err,
            pose_error_deg: r_err,
            icp_residual_pose_mm: icp_res,
            icp_iterations: icp_it,
            errors: ErrorStats::of(&e),
            seconds: tv.elapsed().as_secs_f64(),
        });
        clouds.push(pf);
    }
    let decoded_area: f64 = (0..decoded.len())
        .filter(|&t| decoded[t])
        .map(|t| area_of(mesh, t))
        .sum();

    // Merge: a voxel seen by several views keeps the points of the view that sampled it most
    // densely (ties: the lower view index), so overlaps are deduplicated without averaging
    // points of different surface positions (which on a curved surface would pull the merged
    // point off it, inside a convex region, by about the voxel's sagitta).
    let voxel = opts.merge_voxel_mm.max(1e-3);
    let mut cells: HashMap<[i64; 3], Vec<(u32, u32)>> = HashMap::new();
    for (v, c) in clouds.iter().enumerate() {
        for (i, p) in c.iter().enumerate() {
            let key = p.map(|x| (x / voxel).floor() as i64);
            cells.entry(key).or_default().push((v as u32, i as u32));
        }
    }
    let mut keys: Vec<[i64; 3]> = cells.keys().copied().collect();
    keys.sort_unstable();
    let mut merged_p: Vec<([f32; 3], u32, u32)> = Vec::new();
    for key in keys {
        let list = &cells[&key];
        // Points per view in this voxel (views appear in increasing order).
        let mut per_view: Vec<(u32, usize)> = Vec::new();
        for &(v, _) in list {
            match per_view.last_mut() {
                Some((last, n)) if *last == v => *n += 1,
                _ => per_view.push((v, 1)),
            }
        }
        let views = per_view.len() as u32;
        let best = per_view
            .iter()
            .fold(
                (u32::MAX, 0usize),
                |b, &(v, n)| if n > b.1 { (v, n) } else { b },
            )
            .0;
        merged_p.extend(
            list.iter()
                .filter(|&&(v, _)| v == best)
                .map(|&(v, i)| (clouds[v as usize][i as usize], v, views)),
        );
    }
    let pts: Vec<[f32; 3]> = merged_p.iter().map(|m| m.0).collect();
    let closest: Vec<(f32, u32)> = pts
        .par_iter()
        .map(|p| {
            let c = bvh.closest_point(Vec3::from(*p));
            (c.signed_distance_mm, c.triangle)
        })
        .collect();
    let merged: Vec<MergedPoint> = merged_p
        .iter()
        .zip(&closest)
        .map(|(m, c)| MergedPoint {
            p: m.0,
            error_mm: c.0,
            view: m.1,
            views: m.2,
        })
        .collect();
    let errors: Vec<f32> = closest.iter().map(|c| c.0).collect();
    // Per-vertex error: area-weighted mean over the vertex's facets of their points' mean.
    let nt = mesh.triangles.len();
    let mut fsum = vec![0f64; nt];
    let mut fcnt = vec![0u32; nt];
    for c in &closest {
        fsum[c.1 as usize] += c.0 as f64;
        fcnt[c.1 as usize] += 1;
    }
    let mut vsum = vec![0f64; mesh.positions.len()];
    let mut vw = vec![0f64; mesh.positions.len()];
    for t in 0..nt {
        if fcnt[t] > 0 {
            let a = area_of(mesh, t);
            for &k in &mesh.triangles[t] {
                vsum[k as usize] += a * fsum[t] / fcnt[t] as f64;
                vw[k as usize] += a;
            }
        }
    }
    let vertex_error: Vec<f32> = vsum
        .iter()
        .zip(&vw)
        .map(|(&s, &w)| if w > 0.0 { (s / w) as f32 } else { f32::NAN })
        .collect();
    let device = gpu.map_or_else(
        || format!("cpu ({} threads)", rayon::current_num_threads()),
        |g| g.describe(),
    );
    let report = InspectReport {
        part: plan.part.clone(),
        triangles: nt,
        views,
        planned_area_fraction: plan.coverage.area_fraction,
        decoded_area_fraction: decoded_area / total_area,
        merged_points: merged.len(),
        merged: ErrorStats::of(&errors),
        calibration_valid_fraction: cal.valid_fraction(),
        calibration_s,
        total_s: t_all.elapsed().as_secs_f64(),
        device,
        options: opts.clone(),
    };
    Ok((report, merged, vertex_error))
}

fn um(x: f64) -> String {
    format!("{:.1}", x * 1e3)
}

/// The Markdown report.
pub fn report_markdown(r: &InspectReport) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Inspection of {}\n", r.part);
    let _ = writeln!(
        s,
        "{} triangles, {} views, device {}. Coverage: planned {:.2} %, decoded {:.2} % of the area. Calibration: {} planes, {:.1} % of pixels valid ({:.1} s).\n",
        r.triangles,
        r.views.len(),
        r.device,
        100.0 * r.planned_area_fraction,
        100.0 * r.decoded_area_fraction,
        r.options.calibration_heights_mm.len(),
        100.0 * r.calibration_valid_fraction,
        r.calibration_s
    );
    let _ = writeln!(
        s,
        "Pose error σ {} mm / {}°, ICP {}.\n",
        r.options.pose_error_mm,
        r.options.pose_error_deg,
        if r.options.icp { "on" } else { "off" }
    );
    let _ = writeln!(s, "| view | points | decoded area | pose error | after ICP | bias (µm) | std (µm) | RMS (µm) | p99 |e| (µm) | time (s) |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
    for v in &r.views {
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} % | {:.3} mm, {:.3}° | {} | {} | {} | {} | {} | {:.2} |",
            v.view,
            v.points,
            100.0 * v.decoded_area_fraction,
            v.pose_error_mm,
            v.pose_error_deg,
            v.icp_residual_pose_mm.map_or("-".into(), |x| format!(
                "{:.4} mm ({} it.)",
                x,
                v.icp_iterations.unwrap_or(0)
            )),
            um(v.errors.mean_mm),
            um(v.errors.std_mm),
            um(v.errors.rms_mm),
            um(v.errors.abs_percentile("p99").unwrap_or(f64::NAN)),
            v.seconds
        );
    }
    let m = &r.merged;
    let _ = writeln!(
        s,
        "| merged | {} | {:.2} % | | | {} | {} | {} | {} | {:.2} (all) |\n",
        r.merged_points,
        100.0 * r.decoded_area_fraction,
        um(m.mean_mm),
        um(m.std_mm),
        um(m.rms_mm),
        um(m.abs_percentile("p99").unwrap_or(f64::NAN)),
        r.total_s
    );
    let _ = writeln!(s, "![top](errormap_top.png)\n![front](errormap_front.png)\n![side](errormap_side.png)\n![histogram](histogram.png)");
    s
}

/// Writes the merged cloud (x y z error float, view uint, views uchar) as binary PLY.
pub fn write_cloud_ply(path: &Path, pts: &[MergedPoint]) -> Result<()> {
    crate::io::write_atomic(path, |w| {
        use std::io::Write;
        let io = |e| Error::io(path, e);
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment gcls inspect: merged cloud, part frame (mm), signed error to the CAD (mm)\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float error\nproperty uint view\nproperty uchar views\nend_header\n",
            pts.len()
        )
        .map_err(io)?;
        let mut buf = Vec::with_capacity(pts.len() * 21);
        for p in pts {
            for v in p.p {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            buf.extend_from_slice(&p.error_mm.to_le_bytes());
            buf.extend_from_slice(&p.view.to_le_bytes());
            buf.push(p.views.min(255) as u8);
        }
        w.write_all(&buf).map_err(io)
    })
}

/// Writes the mesh with per-vertex error (mm, NaN where no point) and its colour (blue–white–
/// red over ±`limit_mm`, grey where no point) as binary PLY.
pub fn write_mesh_ply(path: &Path, mesh: &Mesh, err: &[f32], limit_mm: f64) -> Result<()> {
    crate::io::write_atomic(path, |w| {
        use std::io::Write;
        let io = |e| Error::io(path, e);
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment gcls inspect: CAD mesh (mm) with per-vertex signed error (mm), colour range +-{limit_mm} mm\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float error\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
            mesh.positions.len(),
            mesh.triangles.len()
        )
        .map_err(io)?;
        let mut buf = Vec::new();
        for (p, &e) in mesh.positions.iter().zip(err) {
            for v in p.to_array() {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            buf.extend_from_slice(&e.to_le_bytes());
            buf.extend_from_slice(&picture::colour(e, limit_mm));
        }
        for t in &mesh.triangles {
            buf.push(3);
            for &k in t {
                buf.extend_from_slice(&(k as i32).to_le_bytes());
            }
        }
        w.write_all(&buf).map_err(io)
    })
}

/// `gcls inspect PART --plan plan.json -o OUT`: writes `report.md`, `report.json`,
/// `merged.ply`, `errormap.ply`, `errormap_{top,front,side}.png`, `histogram.png` into `out`
/// (assembled under a temporary name, renamed into place).
pub fn run(
    part: &Path,
    plan_path: &Path,
    out: &Path,
    opts: &InspectOptions,
    gpu: Option<&GpuContext>,
) -> Result<InspectReport> {
    let text = crate::limits::read_regular_text(plan_path, "the plan")?;
    let plan: Plan = serde_json::from_str(&text).map_err(|e| Error::Manifest {
        path: plan_path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mesh = crate::plan::load_part(part)?;
    // The output is checked once the inputs are noted, before the scans.
    crate::io::precheck_dir(out)?;
    let (report, merged, vertex_error) = inspect_mesh(&mesh, &plan, opts, gpu)?;
    let dir = crate::io::OutputDir::create(out)?;
    let limit = crate::errormap::nice_range(
        report
            .merged
            .abs_percentile("p99")
            .filter(|x| x.is_finite() && *x > 0.0)
            .unwrap_or(0.01),
    );
    write_cloud_ply(&dir.path("merged.ply"), &merged)?;
    write_mesh_ply(&dir.path("errormap.ply"), &mesh, &vertex_error, limit)?;
    for (name, view) in [
        ("top", picture::TOP),
        ("front", picture::FRONT),
        ("side", picture::SIDE),
    ] {
        let c = picture::render(
            &mesh,
            &vertex_error,
            limit,
            view,
            &format!("{} ({name})", report.part),
        );
        crate::io::write_png_rgb8(
            &dir.path(&format!("errormap_{name}.png")),
            c.width,
            c.height,
            &c.rgb,
        )?;
    }
    let errors: Vec<f32> = merged.iter().map(|m| m.error_mm).collect();
    let hist = crate::errormap::histogram_image(&errors, limit, &report.merged);
    crate::io::write_png_rgb8(
        &dir.path("histogram.png"),
        hist.width,
        hist.height,
        &hist.rgb,
    )?;
    crate::io::write_json(&dir.path("report.json"), &report)?;
    let md = report_markdown(&report);
    let md_path = dir.path("report.md");
    crate::io::write_atomic(&md_path, |w| {
        use std::io::Write;
        w.write_all(md.as_bytes())
            .map_err(|e| Error::io(&md_path, e))
    })?;
    let _: PathBuf = dir.commit()?;
    Ok(report)
}

/// The lines `gcls inspect` prints: one per view, then the coverage and the merged statistics
/// (the output directory follows them).
impl std::fmt::Display for InspectReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for v in &self.views {
            writeln!(
                f,
                "view {}: {} points, decoded {:.2} % of the area, bias {:+.2} um, RMS {:.2} um ({:.2} s)",
                v.view,
                v.points,
                100.0 * v.decoded_area_fraction,
                v.errors.mean_mm * 1e3,
                v.errors.rms_mm * 1e3,
                v.seconds
            )?;
        }
        write!(
            f,
            "coverage planned {:.2} %, decoded {:.2} %; merged {} points: bias {:+.2} um, RMS {:.2} um; {:.1} s",
            100.0 * self.planned_area_fraction,
            100.0 * self.decoded_area_fraction,
            self.merged_points,
            self.merged.mean_mm * 1e3,
            self.merged.rms_mm * 1e3,
            self.total_s,
        )
    }
}
