//! CPU twin of shaders/raycast.wgsl: the same lens model, BVH traversal, shadow ray and
//! weights, rows in parallel. The traversal runs on packets of eight neighbouring samples
//! ([`Bvh::intersect_packet`], [`Bvh::occluded_packet`]: AVX2 where the CPU has it), which give
//! every ray the hit of the single-ray [`Bvh::intersect`] / [`Bvh::occluded`] (whose steps the
//! shader follows) and so the same samples as [`shade_sample`].

use glam::{Vec2, Vec3, Vec4};
use rayon::prelude::*;

use crate::bvh::{Bvh, RayPacket, PACKET_LANES};
use crate::synth::params::{
    DeviceParams, RaycastParams, MASK_HIT, MASK_IN_FRAME, MASK_IN_FRONT, MASK_VISIBLE,
};

/// One camera sample's geometry, as the shader's `Sample`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sample {
    /// Projector coordinates (px).
    pub uv: Vec2,
    /// Direct weight: albedo · cos θ_projector · (d_ref / d)², 0 when unlit.
    pub direct: f32,
    /// Ambient weight: the albedo, 0 without a hit.
    pub ambient: f32,
    /// Hit point (mm).
    pub position: Vec3,
    /// Geometric normal facing the camera.
    pub normal: Vec3,
    /// Ray parameter of the hit (mm).
    pub t: f32,
    /// Mask bits: hit, visible from the projector, inside the projector frame.
    pub mask: u32,
    /// Whether the sample cast a shadow ray (hit, in front of the projector, facing it).
    pub shadow_ray: bool,
}

/// Rays a geometry pass cast.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RayCounts {
    /// Camera rays: one per sample, and the pixel-centre truth ray at even supersampling.
    pub camera: u64,
    /// Shadow rays towards the projector centre: one per camera ray that hits a surface in
    /// front of the projector and facing it.
    pub shadow: u64,
}

impl RayCounts {
    /// Camera plus shadow rays.
    pub fn total(&self) -> u64 {
        self.camera + self.shadow
    }
}

fn undistort(d: &DeviceParams, q: Vec2) -> Vec2 {
    let mut p = q;
    if d.dist0 == [0.0; 4] && d.dist1[0] == 0.0 {
        return p;
    }
    let (p1, p2) = (d.dist0[3], d.dist1[0]);
    for _ in 0..crate::rig::UNDISTORT_ITERATIONS {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (d.dist0[0] + r2 * (d.dist0[1] + r2 * d.dist0[2]));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        p = Vec2::new((q.x - dx) / radial, (q.y - dy) / radial);
    }
    p
}

fn v3(a: [f32; 4]) -> Vec3 {
    Vec3::new(a[0], a[1], a[2])
}

/// The texture factor of original triangle `ti` at hit point `p` (the shaders'
/// `texture_factor`, shaders/shared/texture.wgsl): barycentric uv, repeat, nearest texel, 1
/// when untextured.
pub(crate) fn texture_factor(
    tex: &crate::scene::Textures,
    ti: u32,
    p: Vec3,
    tr: &crate::bvh::BvhTriangle,
) -> f32 {
    let a = tex.data[2 * ti as usize];
    let b = tex.data[2 * ti as usize + 1];
    let offset = b[2].to_bits();
    if offset == u32::MAX {
        return 1.0;
    }
    let wh = b[3].to_bits();
    let (w, h) = (wh & 0xffff, wh >> 16);
    let (e1, e2) = (v3(tr.e1), v3(tr.e2));
    let q = p - v3(tr.v0);
    let (d00, d01, d11) = (e1.dot(e1), e1.dot(e2), e2.dot(e2));
    let (d20, d21) = (q.dot(e1), q.dot(e2));
    let denom = d00 * d11 - d01 * d01;
    let b1 = (d11 * d20 - d01 * d21) / denom;
    let b2 = (d00 * d21 - d01 * d20) / denom;
    let u = a[0] + b1 * (a[2] - a[0]) + b2 * (b[0] - a[0]);
    let v = a[1] + b1 * (a[3] - a[1]) + b2 * (b[1] - a[1]);
    let (fu, fv) = (u - u.floor(), v - v.floor());
    let tx = ((fu * w as f32) as u32).min(w - 1);
    let ty = (((1.0 - fv) * h as f32) as u32).min(h - 1);
    let k = offset + ty * w + tx;
    tex.data[(tex.texel_base + k / 4) as usize][(k % 4) as usize]
}

/// The camera ray (origin mm, unit direction) of continuous pixel `px`.
#[inline(always)]
fn camera_ray(params: &RaycastParams, px: Vec2) -> (Vec3, Vec3) {
    let cam = &params.camera;
    let focal = Vec2::new(cam.intrinsics[0], cam.intrinsics[1]);
    let centre = Vec2::new(cam.intrinsics[2], cam.intrinsics[3]);
    let n = undistort(cam, (px - centre) / focal);
    let dir = (v3(cam.axis_x) * n.x + v3(cam.axis_y) * n.y + v3(cam.axis_z)).normalize();
    (v3(cam.origin), dir)
}

/// A camera ray's far limit (mm): every hit counts.
const CAMERA_T_MAX: f32 = 3.0e38;

/// A shadow ray still to cast: `origin + t · dir`, `t` in `(0, t_max)`, and the direct
/// weight the sample gets if nothing blocks it.
#[derive(Clone, Copy, Debug)]
struct ShadowRay {
    origin: Vec3,
    dir: Vec3,
    t_max: f32,
    direct: f32,
}

/// The sample of camera ray `(o, dir)` given its hit, up to the shadow ray (which the caller
/// casts; on no occlusion the sample gets [`MASK_VISIBLE`] and the ray's `direct` weight).
#[inline(always)]
fn surface(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    o: Vec3,
    dir: Vec3,
    hit: Option<crate::bvh::Hit>,
) -> (Sample, Option<ShadowRay>) {
    let mut s = Sample::default();
    let Some(hit) = hit else {
        return (s, None);
    };
    let tr = &bvh.triangles[hit.leaf as usize];
    let p = o + dir * hit.t;
    let mut normal = v3(tr.e1).cross(v3(tr.e2)).normalize();
    if normal.dot(dir) > 0.0 {
        normal = -normal;
    }
    let mut a = albedo[tr.v0[3].to_bits() as usize];
    if let Some(tex) = textures {
        a *= texture_factor(tex, tr.v0[3].to_bits(), p, tr);
    }
    s.position = p;
    s.normal = normal;
    s.t = hit.t;
    s.ambient = a;
    s.mask = MASK_HIT;

    let pr = &params.projector;
    let rel = p - v3(pr.origin);
    let lens = Vec3::new(
        rel.dot(v3(pr.axis_x)),
        rel.dot(v3(pr.axis_y)),
        rel.dot(v3(pr.axis_z)),
    );
    if lens.z <= 0.0 {
        return (s, None);
    }
    s.mask |= MASK_IN_FRONT;
    let uv = pr.distort(Vec2::new(lens.x, lens.y) / lens.z)
        * Vec2::new(pr.intrinsics[0], pr.intrinsics[1])
        + Vec2::new(pr.intrinsics[2], pr.intrinsics[3]);
    s.uv = uv;
    if uv.x >= 0.0 && uv.x < pr.dist1[1] && uv.y >= 0.0 && uv.y < pr.dist1[2] {
        s.mask |= MASK_IN_FRAME;
    }
    let to_light = -rel;
    let dist = to_light.length();
    let l = to_light / dist;
    let cos_p = normal.dot(l);
    if cos_p <= 0.0 {
        return (s, None);
    }
    let origin = p + normal * params.shadow_eps_mm;
    s.shadow_ray = true;
    let fall = params.ref_dist_mm / dist;
    let shadow = ShadowRay {
        origin,
        dir: l,
        t_max: dist - params.shadow_eps_mm,
        direct: a * cos_p * fall * fall,
    };
    (s, Some(shadow))
}

/// The sample once its shadow ray is known to be unblocked.
#[inline(always)]
fn lit(s: &mut Sample, shadow: &ShadowRay) {
    s.mask |= MASK_VISIBLE;
    s.direct = shadow.direct;
}

/// The geometry of the camera sample at continuous pixel `px`, one ray at a time (the
/// reference of the packet path that [`raycast_band`] takes; both give the same samples).
pub fn shade_sample(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    px: Vec2,
) -> Sample {
    let (o, dir) = camera_ray(params, px);
    let hit = bvh.intersect(o, dir, 0.0, CAMERA_T_MAX);
    let (mut s, shadow) = surface(params, bvh, albedo, textures, o, dir, hit);
    if let Some(sh) = shadow {
        if !bvh.occluded(sh.origin, sh.dir, 0.0, sh.t_max) {
            lit(&mut s, &sh);
        }
    }
    s
}

/// [`shade_sample`] for up to [`PACKET_LANES`] samples at once (`px.len()` of them): the
/// camera rays, then the shadow rays, traced as packets; the surface arithmetic in lane
/// arrays (vectorised: AVX2 where the CPU has it), the same operations as [`surface`].
pub fn shade_samples(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    px: &[Vec2],
    out: &mut [Sample],
) {
    assert!(px.len() <= PACKET_LANES && out.len() >= px.len());
    #[cfg(target_arch = "x86_64")]
    if crate::bvh::PacketIsa::detect() == crate::bvh::PacketIsa::Avx2 {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { shade_samples_avx2(params, bvh, albedo, textures, px, out) };
        return;
    }
    shade_samples_lanes(params, bvh, albedo, textures, px, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn shade_samples_avx2(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    px: &[Vec2],
    out: &mut [Sample],
) {
    shade_samples_lanes(params, bvh, albedo, textures, px, out);
}

type Lanes = [f32; PACKET_LANES];

/// [`camera_ray`] of up to eight pixels in lane arrays, the same operations.
#[inline(always)]
fn camera_rays(params: &RaycastParams, px: &[Vec2]) -> RayPacket {
    const N: usize = PACKET_LANES;
    let cam = &params.camera;
    let (fx, fy, cx, cy) = (
        cam.intrinsics[0],
        cam.intrinsics[1],
        cam.intrinsics[2],
        cam.intrinsics[3],
    );
    let (mut qx, mut qy): (Lanes, Lanes) = ([0.0; N], [0.0; N]);
    for (l, p) in px.iter().enumerate() {
        qx[l] = p.x;
        qy[l] = p.y;
    }
    for l in 0..N {
        qx[l] = (qx[l] - cx) / fx;
        qy[l] = (qy[l] - cy) / fy;
    }
    let (mut nx, mut ny) = (qx, qy);
    if !(cam.dist0 == [0.0; 4] && cam.dist1[0] == 0.0) {
        let (k1, k2, k3, p1, p2) = (
            cam.dist0[0],
            cam.dist0[1],
            cam.dist0[2],
            cam.dist0[3],
            cam.dist1[0],
        );
        for _ in 0..crate::rig::UNDISTORT_ITERATIONS {
            for l in 0..N {
                let (x, y) = (nx[l], ny[l]);
                let r2 = x * x + y * y;
                let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
                let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
                let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
                nx[l] = (qx[l] - dx) / radial;
                ny[l] = (qy[l] - dy) / radial;
            }
        }
    }
    let (ax, ay, az) = (cam.axis_x, cam.axis_y, cam.axis_z);
    let mut rays = RayPacket::default();
    for l in 0..N {
        let dx = ax[0] * nx[l] + ay[0] * ny[l] + az[0];
        let dy = ax[1] * nx[l] + ay[1] * ny[l] + az[1];
        let dz = ax[2] * nx[l] + ay[2] * ny[l] + az[2];
        let recip = 1.0 / ((dx * dx) + (dy * dy) + (dz * dz)).sqrt();
        rays.dir[0][l] = dx * recip;
        rays.dir[1][l] = dy * recip;
        rays.dir[2][l] = dz * recip;
        for k in 0..3 {
            rays.origin[k][l] = cam.origin[k];
        }
        rays.t_max[l] = CAMERA_T_MAX;
    }
    rays.active = (1u32 << px.len()) - 1;
    rays
}

#[inline(always)]
fn shade_samples_lanes(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
    px: &[Vec2],
    out: &mut [Sample],
) {
    const N: usize = PACKET_LANES;
    let n = px.len();
    let rays = camera_rays(params, px);
    let hits = bvh.intersect_packet(&rays);
    // Gather each lane's triangle (lanes without a hit take triangle 0 and are dropped).
    let (mut e1, mut e2) = ([[0.0f32; N]; 3], [[0.0f32; N]; 3]);
    let mut a: Lanes = [0.0; N];
    for l in 0..n {
        if hits.found >> l & 1 == 0 {
            continue;
        }
        let tr = &bvh.triangles[hits.leaf[l] as usize];
        for k in 0..3 {
            e1[k][l] = tr.e1[k];
            e2[k][l] = tr.e2[k];
        }
        a[l] = albedo[tr.v0[3].to_bits() as usize];
    }
    let (o, d, t) = (&rays.origin, &rays.dir, &hits.t);
    // p = o + dir · t; normal = normalize(e1 × e2), facing the camera.
    let mut p = [[0.0f32; N]; 3];
    let mut nrm = [[0.0f32; N]; 3];
    for l in 0..N {
        for k in 0..3 {
            p[k][l] = o[k][l] + d[k][l] * t[l];
        }
        let cx = e1[1][l] * e2[2][l] - e2[1][l] * e1[2][l];
        let cy = e1[2][l] * e2[0][l] - e2[2][l] * e1[0][l];
        let cz = e1[0][l] * e2[1][l] - e2[0][l] * e1[1][l];
        let recip = 1.0 / ((cx * cx) + (cy * cy) + (cz * cz)).sqrt();
        let (nx, ny, nz) = (cx * recip, cy * recip, cz * recip);
        let flip = (nx * d[0][l]) + (ny * d[1][l]) + (nz * d[2][l]) > 0.0;
        nrm[0][l] = if flip { -nx } else { nx };
        nrm[1][l] = if flip { -ny } else { ny };
        nrm[2][l] = if flip { -nz } else { nz };
    }
    if let Some(tex) = textures {
        for l in 0..n {
            if hits.found >> l & 1 == 1 {
                let tr = &bvh.triangles[hits.leaf[l] as usize];
                let pl = Vec3::new(p[0][l], p[1][l], p[2][l]);
                a[l] *= texture_factor(tex, tr.v0[3].to_bits(), pl, tr);
            }
        }
    }
    // The projector: lens coordinates, distortion, pixel; the direction and distance to it.
    let pr = &params.projector;
    let (po, ax, ay, az) = (pr.origin, pr.axis_x, pr.axis_y, pr.axis_z);
    let (k1, k2, k3, p1, p2) = (
        pr.dist0[0],
        pr.dist0[1],
        pr.dist0[2],
        pr.dist0[3],
        pr.dist1[0],
    );
    let (fx, fy, ccx, ccy) = (
        pr.intrinsics[0],
        pr.intrinsics[1],
        pr.intrinsics[2],
        pr.intrinsics[3],
    );
    let (mut u, mut v, mut lz) = ([0.0f32; N], [0.0f32; N], [0.0f32; N]);
    let (mut lx, mut ly, mut lzl, mut dist, mut cos_p) = (
        [0.0f32; N],
        [0.0f32; N],
        [0.0f32; N],
        [0.0f32; N],
        [0.0f32; N],
    );
    for l in 0..N {
        let (rx, ry, rz) = (p[0][l] - po[0], p[1][l] - po[1], p[2][l] - po[2]);
        let dot = |q: [f32; 4]| (rx * q[0]) + (ry * q[1]) + (rz * q[2]);
        let (x0, y0, z0) = (dot(ax), dot(ay), dot(az));
        lz[l] = z0;
        let (x, y) = (x0 / z0, y0 / z0);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        u[l] = xd * fx + ccx;
        v[l] = yd * fy + ccy;
        let (tx, ty, tz) = (-rx, -ry, -rz);
        let dl = ((tx * tx) + (ty * ty) + (tz * tz)).sqrt();
        dist[l] = dl;
        lx[l] = tx / dl;
        ly[l] = ty / dl;
        lzl[l] = tz / dl;
        cos_p[l] = (nrm[0][l] * lx[l]) + (nrm[1][l] * ly[l]) + (nrm[2][l] * lzl[l]);
    }
    let (w, h) = (pr.dist1[1], pr.dist1[2]);
    let mut shadows = RayPacket::default();
    let mut direct: Lanes = [0.0; N];
    for l in 0..n {
        let mut s = Sample::default();
        if hits.found >> l & 1 == 1 {
            s.position = Vec3::new(p[0][l], p[1][l], p[2][l]);
            s.normal = Vec3::new(nrm[0][l], nrm[1][l], nrm[2][l]);
            s.t = t[l];
            s.ambient = a[l];
            s.mask = MASK_HIT;
            if !(lz[l] <= 0.0) {
                s.mask |= MASK_IN_FRONT;
                s.uv = Vec2::new(u[l], v[l]);
                if u[l] >= 0.0 && u[l] < w && v[l] >= 0.0 && v[l] < h {
                    s.mask |= MASK_IN_FRAME;
                }
                if !(cos_p[l] <= 0.0) {
                    let eps = params.shadow_eps_mm;
                    let origin = s.position + s.normal * eps;
                    s.shadow_ray = true;
                    let fall = params.ref_dist_mm / dist[l];
                    direct[l] = a[l] * cos_p[l] * fall * fall;
                    shadows.set(
                        l,
                        origin,
                        Vec3::new(lx[l], ly[l], lzl[l]),
                        0.0,
                        dist[l] - eps,
                    );
                }
            }
        }
        out[l] = s;
    }
    if shadows.active != 0 {
        let blocked = bvh.occluded_packet(&shadows);
        let lit = shadows.active & !blocked;
        for l in 0..n {
            if lit >> l & 1 == 1 {
                out[l].mask |= MASK_VISIBLE;
                out[l].direct = direct[l];
            }
        }
    }
}

fn truth_of(s: &Sample) -> [Vec4; 3] {
    [
        s.position.extend(f32::from_bits(s.mask)),
        s.normal.extend(s.t),
        Vec4::new(s.uv.x, s.uv.y, s.ambient, 0.0),
    ]
}

/// Casts the band `params.row0 .. row0 + rows`: `ss²` samples per pixel as
/// `(u px, v px, direct, ambient)` and three truth vectors per pixel, as the shader writes them.
pub fn raycast_band(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
) -> (Vec<Vec4>, Vec<Vec4>) {
    let (samples, truth, _) = raycast_band_counted(params, bvh, albedo, textures);
    (samples, truth)
}

/// [`raycast_band`], with the number of rays it cast.
pub fn raycast_band_counted(
    params: &RaycastParams,
    bvh: &Bvh,
    albedo: &[f32],
    textures: Option<&crate::scene::Textures>,
) -> (Vec<Vec4>, Vec<Vec4>, RayCounts) {
    let ss = params.ss as usize;
    let width = params.width as usize;
    let n = width * params.rows as usize;
    // The outputs are written in place, every element once (below), into fresh memory marked
    // for huge pages before the first touch, so that neither a zeroing pass nor 4 KiB page
    // faults cost the pass time.
    let (n_samples, n_truth) = (n * ss * ss, n * 3);
    let mut samples: Vec<Vec4> = Vec::with_capacity(n_samples);
    let mut truth: Vec<Vec4> = Vec::with_capacity(n_truth);
    crate::mem::advise_huge_pages(&samples.spare_capacity_mut()[..n_samples]);
    crate::mem::advise_huge_pages(&truth.spare_capacity_mut()[..n_truth]);
    let step = 1.0 / params.ss as f32;
    let odd = ss % 2 == 1;
    let centre_index = (ss * ss - 1) / 2;
    // Per row: every sample of every pixel in order, then the packets of eight.
    let counts = samples.spare_capacity_mut()[..n_samples]
        .par_chunks_mut(width * ss * ss)
        .zip(truth.spare_capacity_mut()[..n_truth].par_chunks_mut(width * 3))
        .enumerate()
        .map(|(row, (out_row, truth_row))| {
            let y = (params.row0 + row as u32) as f32;
            // (pixel position, sample slot in the row or NONE, truth pixel or NONE): every
            // sample slot of the row and every truth pixel appear exactly once.
            const NONE: usize = usize::MAX;
            let mut jobs: Vec<(Vec2, usize, usize)> =
                Vec::with_capacity(width * (ss * ss + usize::from(!odd)));
            for x in 0..width {
                let xf = x as f32;
                for j in 0..ss {
                    for k in 0..ss {
                        let px =
                            Vec2::new(xf + (k as f32 + 0.5) * step, y + (j as f32 + 0.5) * step);
                        let si = j * ss + k;
                        let t = if odd && si == centre_index { x } else { NONE };
                        jobs.push((px, x * ss * ss + si, t));
                    }
                }
                if !odd {
                    jobs.push((Vec2::new(xf + 0.5, y + 0.5), NONE, x));
                }
            }
            let mut counts = RayCounts::default();
            let mut px = [Vec2::ZERO; PACKET_LANES];
            let mut got = [Sample::default(); PACKET_LANES];
            for group in jobs.chunks(PACKET_LANES) {
                for (l, job) in group.iter().enumerate() {
                    px[l] = job.0;
                }
                shade_samples(params, bvh, albedo, textures, &px[..group.len()], &mut got);
                for (s, &(_, slot, t)) in got.iter().zip(group) {
                    counts.camera += 1;
                    counts.shadow += s.shadow_ray as u64;
                    if slot != NONE {
                        out_row[slot].write(Vec4::new(s.uv.x, s.uv.y, s.direct, s.ambient));
                    }
                    if t != NONE {
                        for (dst, v) in truth_row[3 * t..3 * t + 3].iter_mut().zip(truth_of(s)) {
                            dst.write(v);
                        }
                    }
                }
            }
            counts
        })
        .reduce(RayCounts::default, |a, b| RayCounts {
            camera: a.camera + b.camera,
            shadow: a.shadow + b.shadow,
        });
    // SAFETY: the rows' jobs wrote every element of both (see `jobs`), and the capacities are
    // these lengths.
    unsafe {
        samples.set_len(n_samples);
        truth.set_len(n_truth);
    }
    (samples, truth, counts)
}
