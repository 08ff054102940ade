//! The error model as a planning constraint (error): the predicted error of a facet in a view
//! by paper 000's model (src/errormodel/, [`SegmentError`]), evaluated on the CPU (rayon) after
//! the visibility kernel, on both paths, for the jobs that meet every other constraint.
//!
//! The facet's feature is a segment of [`PredictedError::segment_mm`] through its centroid, in
//! its plane, along its steepest slope as the camera sees it (the projection of the ray to the
//! camera onto the facet plane: the direction of the largest footprint `d / (f cos θ)`;
//! the camera's x axis when the facet faces the camera head-on). Its end points in the camera
//! frame give the image length, the image angle γ (the quantization law of eq. 4, on the
//! camera's pixels) and the displacement σ under the robot's pose error. The camera model's
//! units are the camera's pixels: focal length `f_x` px, pixel `1 × f_x/f_y` (lens distortion
//! is not modelled). An error `a` on the image plane is `a · L_w / L` mm on the part (L_w the
//! segment's length, L its image's).

use glam::DVec3;
use rayon::prelude::*;

use super::params::{fail, Facet, PredictedError, ViewDevices};
use crate::errormodel::params::CameraModel;
use crate::errormodel::total::SegmentError;
use crate::synth::params::DeviceParams;

/// The law of a facet's segment and the image-to-part scale.
#[derive(Clone, Debug)]
pub struct FacetError {
    /// The total error of the segment's image length.
    pub law: SegmentError,
    /// mm on the part per image-plane unit along the segment (L_w / L).
    pub mm_per_unit: f64,
}

fn d3(a: [f32; 4]) -> DVec3 {
    DVec3::new(a[0] as f64, a[1] as f64, a[2] as f64)
}

/// The error model's camera for `cam`: pixels as units.
pub fn camera_model(cam: &DeviceParams) -> CameraModel {
    let (fx, fy) = (cam.intrinsics[0] as f64, cam.intrinsics[1] as f64);
    CameraModel {
        focal_mm: fx,
        pixel_mm: [1.0, fx / fy],
        size_px: [cam.dist1[1] as u32, cam.dist1[2] as u32],
    }
}

/// The law of the segment through `centre` along the unit in-plane direction `dir`, seen by
/// `cam`; `None` when an end point is not in front of the camera or its image is a point.
pub fn segment_error(
    cam: &DeviceParams,
    centre: DVec3,
    dir: DVec3,
    pe: &PredictedError,
) -> Option<FacetError> {
    let o = d3(cam.origin);
    let (ax, ay, az) = (d3(cam.axis_x), d3(cam.axis_y), d3(cam.axis_z));
    let local = |p: DVec3| {
        let r = p - o;
        [r.dot(ax), r.dot(ay), r.dot(az)]
    };
    let h = 0.5 * pe.segment_mm;
    let (p1, p2) = (local(centre - dir * h), local(centre + dir * h));
    if !(p1[2] > 0.0 && p2[2] > 0.0) {
        return None;
    }
    let law = SegmentError::new(&camera_model(cam), &pe.pose, p1, p2).ok()?;
    if !(law.image_length > 0.0) {
        return None;
    }
    Some(FacetError {
        mm_per_unit: pe.segment_mm / law.image_length,
        law,
    })
}

/// The law of facet `f`'s segment in the camera `cam` (module docs).
pub fn facet_error(f: &Facet, cam: &DeviceParams, pe: &PredictedError) -> Option<FacetError> {
    let p = d3(f.centroid);
    let n = d3(f.normal);
    let v = d3(cam.origin) - p;
    let t = v - n * n.dot(v);
    let dir = if t.length() > 1e-6 * v.length() {
        t.normalize()
    } else {
        let x = d3(cam.axis_x);
        (x - n * n.dot(x)).try_normalize()?
    };
    segment_error(cam, p, dir, pe)
}

/// The predicted error of facet `f` in camera `cam` (mm on the part): the smallest E with
/// P(|e_t| ≤ E) ≥ `pe.confidence`; infinite where the model does not apply.
pub fn predicted_mm(f: &Facet, cam: &DeviceParams, pe: &PredictedError) -> f64 {
    match facet_error(f, cam, pe) {
        Some(e) => e.law.quantile(pe.confidence) * e.mm_per_unit,
        None => f64::INFINITY,
    }
}

/// Whether facet `f` meets the bound `max_mm` in camera `cam`: P(|e_t| ≤ max_mm) ≥
/// `pe.confidence` (one probability, no quantile).
pub fn within(f: &Facet, cam: &DeviceParams, pe: &PredictedError, max_mm: f64) -> bool {
    match facet_error(f, cam, pe) {
        Some(e) => e.law.probability_within(max_mm / e.mm_per_unit) >= pe.confidence,
        None => false,
    }
}

/// Sets [`fail::ERROR`] on the jobs (facet, view) whose mask is 0 and whose facet misses the
/// bound `max_mm`, in parallel.
pub fn apply(
    masks: &mut [u32],
    jobs: &[[u32; 2]],
    facets: &[Facet],
    views: &[ViewDevices],
    pe: &PredictedError,
    max_mm: f64,
) {
    masks
        .par_iter_mut()
        .zip(jobs.par_iter())
        .with_min_len(256)
        .for_each(|(m, &[f, v])| {
            if *m == 0 && !within(&facets[f as usize], &views[v as usize].camera, pe, max_mm) {
                *m |= fail::ERROR;
            }
        });
}

/// The smallest predicted error any view can give (mm): a facet facing the camera head-on on
/// its axis at depth `depth_mm`, its segment along the camera's x or y axis, whichever is
/// smaller.
pub fn best_case_mm(cam: &DeviceParams, depth_mm: f64, pe: &PredictedError) -> f64 {
    let c = d3(cam.origin) + d3(cam.axis_z) * depth_mm;
    [d3(cam.axis_x), d3(cam.axis_y)]
        .into_iter()
        .filter_map(|d| segment_error(cam, c, d, pe))
        .map(|e| e.law.quantile(pe.confidence) * e.mm_per_unit)
        .fold(f64::INFINITY, f64::min)
}
