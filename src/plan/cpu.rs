//! CPU twin of shaders/plan.wgsl (the `plan` kernel): the same tests in
//! the same order and f32 arithmetic, one job (facet, view) at a time, in parallel with rayon.
//! The shadow rays use [`Bvh::occluded`], whose any-hit answer is the kernel's.

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use super::params::{fail, Facet, ViewDevices, VisParams};
use crate::bvh::Bvh;
use crate::synth::params::DeviceParams;

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// The shader's `Look`: what one device sees of a facet.
#[derive(Clone, Copy, Debug)]
pub struct Look {
    /// Device centre − p (mm).
    pub v: Vec3,
    /// |v|² (mm²).
    pub d2: f32,
    /// |v| (mm).
    pub d: f32,
    /// n · v = d · cos θ (mm).
    pub c: f32,
    /// Depth along the optical axis (mm).
    pub depth: f32,
    /// Pixel position (px), meaningful in front of the device.
    pub px: Vec2,
    /// The facet faces away from the device.
    pub backfacing: bool,
    /// The facet is seen at more than the largest incidence.
    pub incidence: bool,
    /// The facet lies behind the device or outside its image (less the margin).
    pub outside: bool,
}

/// The shader's `look`.
pub fn look(dev: &DeviceParams, p: Vec3, n: Vec3, params: &VisParams) -> Look {
    let o = v3(dev.origin);
    let r = p - o;
    let v = o - p;
    let d2 = v.dot(v);
    let d = d2.sqrt();
    let c = n.dot(v);
    let lx = r.dot(v3(dev.axis_x));
    let ly = r.dot(v3(dev.axis_y));
    let lz = r.dot(v3(dev.axis_z));
    let z = if lz > 0.0 { lz } else { 1.0 };
    let q = dev.distort(Vec2::new(lx / z, ly / z));
    let px = q.x * dev.intrinsics[0] + dev.intrinsics[2];
    let py = q.y * dev.intrinsics[1] + dev.intrinsics[3];
    let m = params.margin_px;
    let inside = lz > 0.0 && px >= m && py >= m && px <= dev.dist1[1] - m && py <= dev.dist1[2] - m;
    Look {
        v,
        d2,
        d,
        c,
        depth: lz,
        px: Vec2::new(px, py),
        backfacing: !(c > 0.0),
        incidence: c < params.cos_max_incidence * d,
        outside: !inside,
    }
}

/// The failure mask of one facet under one view (the shader's `main`).
pub fn job_mask(bvh: &Bvh, facet: &Facet, view: &ViewDevices, params: &VisParams) -> u32 {
    let p = v3(facet.centroid);
    let n = v3(facet.normal);
    let cam = look(&view.camera, p, n, params);
    let prj = look(&view.projector, p, n, params);
    let mut mask = 0;
    let bit = |b: u32, on: bool| if on { b } else { 0 };
    mask |= bit(fail::CAMERA_BACKFACING, cam.backfacing);
    mask |= bit(fail::PROJECTOR_BACKFACING, prj.backfacing);
    mask |= bit(fail::CAMERA_FOV, cam.outside);
    mask |= bit(fail::PROJECTOR_FOV, prj.outside);
    mask |= bit(fail::INCIDENCE, cam.incidence || prj.incidence);
    mask |= bit(
        fail::FOCUS,
        !(cam.depth >= params.near_mm && cam.depth <= params.far_mm),
    );
    let f_cam = view.camera.intrinsics[0].min(view.camera.intrinsics[1]);
    mask |= bit(
        fail::RESOLUTION,
        !(cam.d2 <= params.max_footprint_mm * f_cam * cam.c),
    );
    let f_prj = view.projector.intrinsics[0].min(view.projector.intrinsics[1]);
    mask |= bit(
        fail::DENSITY,
        !(f_prj * f_prj * prj.c >= params.min_density_per_mm2 * prj.d2 * prj.d),
    );
    let o = p + n * params.shadow_eps_mm;
    for (l, b) in [
        (cam, fail::CAMERA_OCCLUDED),
        (prj, fail::PROJECTOR_OCCLUDED),
    ] {
        if !l.backfacing && bvh.occluded(o, l.v / l.d, 0.0, l.d) {
            mask |= b;
        }
    }
    mask
}

/// The failure masks of `jobs` (facet index, view index), in parallel.
pub fn plan_visibility(
    bvh: &Bvh,
    facets: &[Facet],
    views: &[ViewDevices],
    jobs: &[[u32; 2]],
    params: &VisParams,
) -> Vec<u32> {
    jobs.par_iter()
        .with_min_len(256)
        .map(|&[f, v]| job_mask(bvh, &facets[f as usize], &views[v as usize], params))
        .collect()
}
