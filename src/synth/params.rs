//! The parameter blocks of the synthesis kernels (shaders/raycast.wgsl, shade.wgsl,
//! sensor.wgsl) with their layout asserts, the truth-mask bits and the constants that the CPU
//! twins ([`super::cpu`]) and the GPU hosts ([`super::gpu`]) share.

use bytemuck::{Pod, Zeroable};

use crate::rig::{Pinhole, Rig};

/// Profile samples per projector pixel: the blurred profiles are tabulated at
/// `(m + 0.5) / PROFILE_SUBSAMPLES` px and interpolated linearly between, so the interpolation
/// error is 1/64 of that of one sample per pixel; one sample per pixel would put a ±0.015 px
/// error of one projector pixel's period on the synthesized line positions, four times the
/// decoder's own. Must match `PROFILE_SUBSAMPLES` in shaders/shared/pattern_lookup.wgsl.
pub const PROFILE_SUBSAMPLES: u32 = 8;

/// Truth mask bit: the pixel-centre ray hits the mesh.
pub const MASK_HIT: u32 = 1;
/// Truth mask bit: the hit point sees the projector centre (no shadow, facing it).
pub const MASK_VISIBLE: u32 = 2;
/// Truth mask bit: the hit point projects inside the projector frame.
pub const MASK_IN_FRAME: u32 = 4;
/// Truth mask bit: the hit point lies in front of the projector (its coordinates exist).
pub const MASK_IN_FRONT: u32 = 8;
/// Shadow-ray origin offset along the normal (mm): 20× the f32 error of a hit 500 mm away,
/// small against the 6 µm slots it must not fill.
pub const SHADOW_EPS_MM: f32 = 1e-3;

/// A pinhole device as the shader's `Device`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct DeviceParams {
    /// fx, fy, cx, cy (px).
    pub intrinsics: [f32; 4],
    /// k1, k2, k3, p1.
    pub dist0: [f32; 4],
    /// p2, width (px), height (px), 0.
    pub dist1: [f32; 4],
    /// Lens x axis (world).
    pub axis_x: [f32; 4],
    /// Lens y axis (world).
    pub axis_y: [f32; 4],
    /// Lens z axis (world).
    pub axis_z: [f32; 4],
    /// Centre of projection (mm).
    pub origin: [f32; 4],
}
crate::shaders::wgsl_layout!(DeviceParams as "Device", size 112, {
    intrinsics: 0,
    dist0: 16,
    dist1: 32,
    axis_x: 48,
    axis_y: 64,
    axis_z: 80,
    origin: 96,
});

impl DeviceParams {
    /// Brown–Conrady distortion of normalised image coordinates `p` (the `distort` of
    /// shaders/shared/distort.wgsl, the same operations in the same order).
    pub fn distort(&self, p: glam::Vec2) -> glam::Vec2 {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.dist0[0] + r2 * (self.dist0[1] + r2 * self.dist0[2]));
        let (p1, p2) = (self.dist0[3], self.dist1[0]);
        let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        glam::Vec2::new(xd, yd)
    }

    /// The shader form of `p`.
    pub fn new(p: &Pinhole) -> Self {
        let d = p.distortion;
        let f = p.frame;
        DeviceParams {
            intrinsics: [
                p.focal_px.x,
                p.focal_px.y,
                p.principal_px.x,
                p.principal_px.y,
            ],
            dist0: [d.k1, d.k2, d.k3, d.p1],
            dist1: [d.p2, p.width as f32, p.height as f32, 0.0],
            axis_x: f.x.extend(0.0).into(),
            axis_y: f.y.extend(0.0).into(),
            axis_z: f.z.extend(0.0).into(),
            origin: f.origin.extend(1.0).into(),
        }
    }
}

/// Must match `Params` in shaders/raycast.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct RaycastParams {
    /// The camera.
    pub camera: DeviceParams,
    /// The projector.
    pub projector: DeviceParams,
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// First camera row of the band.
    pub row0: u32,
    /// Rows in the band.
    pub rows: u32,
    /// Samples per pixel along each axis.
    pub ss: u32,
    /// Padding.
    pub _pad0: u32,
    /// Padding.
    pub _pad2: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Projector distance of the nominal white level (mm).
    pub ref_dist_mm: f32,
    /// Shadow-ray offset (mm).
    pub shadow_eps_mm: f32,
    /// First texel entry of the texture array (2 · triangles).
    pub tex_base: u32,
    /// Padding.
    pub _pad: u32,
    /// The BVH's root node (box min, left_first bits; box max, count bits), the shader's
    /// `params.root`; set by [`raycast_band`].
    pub root: [[u32; 4]; 2],
}
crate::shaders::wgsl_layout!(RaycastParams as "Params", size 304, {
    camera: 0,
    projector: 112,
    width: 224,
    height: 228,
    row0: 232,
    rows: 236,
    ss: 240,
    _pad0: 244,
    _pad2: 248,
    grid_width: 252,
    ref_dist_mm: 256,
    shadow_eps_mm: 260,
    tex_base: 264,
    _pad: 268,
    root: 272,
});

impl RaycastParams {
    /// Parameters of band `row0 .. row0 + rows` of `rig`'s camera with `ss × ss` samples.
    pub fn new(rig: &Rig, ss: u32, row0: u32, rows: u32) -> Self {
        RaycastParams {
            camera: DeviceParams::new(&rig.camera),
            projector: DeviceParams::new(&rig.projector),
            width: rig.camera.width,
            height: rig.camera.height,
            row0,
            rows,
            ss,
            _pad0: 0,
            _pad2: 0,
            grid_width: 0,
            ref_dist_mm: rig.projector_reference_distance_mm(),
            shadow_eps_mm: SHADOW_EPS_MM,
            tex_base: 0,
            _pad: 0,
            root: [[0; 4]; 2],
        }
    }
}

/// Must match `Params` in shaders/shade.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct ShadeParams {
    /// Camera width (px).
    pub width: u32,
    /// Rows in the band, blur halo included.
    pub rows: u32,
    /// Samples per pixel (ss²).
    pub samples: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Projector width (px).
    pub proj_width: u32,
    /// Projector height (px).
    pub proj_height: u32,
    /// Electrons for albedo 1 facing the projector at the reference distance under full white.
    pub white_e: f32,
    /// Electrons for albedo 1 from ambient light.
    pub ambient_e: f32,
    /// Projector black as a fraction of its white.
    pub black_level: f32,
    /// Projector response exponent: the blurred pattern level `P` gives `P^gamma`; 1 is
    /// linear (the kernels skip the power, compiled-in `GAMMA` false).
    pub gamma: f32,
    /// Padding.
    pub _pad: [u32; 2],
}
crate::shaders::wgsl_layout!(ShadeParams as "ShadeParams", size 48, {
    width: 0,
    rows: 4,
    samples: 8,
    grid_width: 12,
    proj_width: 16,
    proj_height: 20,
    white_e: 24,
    ambient_e: 28,
    black_level: 32,
    gamma: 36,
    _pad: 40,
});

/// Largest camera blur radius the shader's tap table holds (px).
pub const MAX_BLUR_RADIUS: u32 = 15;

/// Must match `Params` in shaders/sensor.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct SensorParams {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// First camera row written by the band.
    pub row0: u32,
    /// Rows written by the band.
    pub rows: u32,
    /// First camera row held in the irradiance buffer.
    pub irr_row0: u32,
    /// Rows held in the irradiance buffer.
    pub irr_rows: u32,
    /// Blur radius (px).
    pub radius: u32,
    /// Bit depth: 8 packs 4 samples per word, more pack 2.
    pub bits: u32,
    /// Noise key of the frame, [`crate::synth::cpu::sensor::frame_key`] of the seed and the frame.
    pub key: u32,
    /// 1 adds shot and read noise.
    pub noise: u32,
    /// First output word of this frame in the band buffer.
    pub out_offset: u32,
    /// Output words of the band.
    pub words: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Largest digital number, `2^bits − 1`.
    pub full_dn: f32,
    /// Digital numbers per electron, `full_dn / full_well_e`.
    pub dn_per_e: f32,
    /// Read noise (electrons, σ).
    pub read_noise_e: f32,
    /// Camera vignetting `(k1, k2, 1/R², 0)`: pixel (x, y) receives `V = 1 + k1·r² + k2·r⁴`
    /// of its irradiance, `r²` = |(x + ½, y + ½) − centre|² / R², with R the distance from
    /// the principal point to the farthest image corner ([`vignetting_factor`]). Read only
    /// when the kernel's `VIGNETTING` is on ([`SensorParams::vignetting_on`]).
    pub vignetting: [f32; 4],
    /// The vignetting centre, the camera's principal point `(cx, cy, 0, 0)` (px).
    pub vignetting_centre_px: [f32; 4],
    /// Colour-filter gains of the 2×2 cell: pixel (x, y) receives `gains[(x & 1) + 2·(y & 1)]`
    /// of its irradiance (after vignetting, before noise; [`filter_gain`]). A Bayer mosaic
    /// holds its four filters' gains, a channel of an RGB frame its gain four times. Read
    /// only when the kernel's `GAINS` is on ([`SensorParams::gains_on`]); all zero for gray.
    pub gains: [f32; 4],
    /// Normalised 1-D blur taps for offsets 0..=radius.
    pub weights: [[f32; 4]; 4],
}
crate::shaders::wgsl_layout!(SensorParams as "Params", size 176, {
    width: 0,
    height: 4,
    row0: 8,
    rows: 12,
    irr_row0: 16,
    irr_rows: 20,
    radius: 24,
    bits: 28,
    key: 32,
    noise: 36,
    out_offset: 40,
    words: 44,
    grid_width: 48,
    full_dn: 52,
    dn_per_e: 56,
    read_noise_e: 60,
    vignetting: 64,
    vignetting_centre_px: 80,
    gains: 96,
    weights: 112,
});

/// The colour-filter gain of camera pixel (x, y) under `p` (the shader's `filter_gain`).
#[inline(always)]
pub fn filter_gain(p: &SensorParams, x: u32, y: u32) -> f32 {
    p.gains[((x & 1) + 2 * (y & 1)) as usize]
}

/// The [`SensorParams::gains`] of every sensor plane of a frame for `color` with channel
/// gains `[r, g, b]`: none for gray (no gain), the mosaic's cell for a Bayer sensor, and
/// one plane per channel (red, green, blue) for RGB.
pub fn plane_gains(color: crate::scene::SensorColor, rgb: [f32; 3]) -> Vec<[f32; 4]> {
    use crate::scene::SensorColor;
    match color {
        SensorColor::Gray => vec![[0.0; 4]],
        SensorColor::Bayer(cell) => vec![cell.map(|c| rgb[c])],
        SensorColor::Rgb => rgb.iter().map(|&g| [g; 4]).collect(),
    }
}

/// The vignetting factor of camera pixel (x, y) under `p` (the shader's `vignetting_factor`,
/// the same operations in the same order): `1 + s·(k1 + s·k2)` with
/// `s = (dx² + dy²)·(1/R²)`, `(dx, dy) = (x + ½, y + ½) − centre`.
#[inline(always)]
pub fn vignetting_factor(p: &SensorParams, x: u32, y: u32) -> f32 {
    let [k1, k2, inv_r2, _] = p.vignetting;
    let dx = x as f32 + 0.5 - p.vignetting_centre_px[0];
    let dy = y as f32 + 0.5 - p.vignetting_centre_px[1];
    let s = (dx * dx + dy * dy) * inv_r2;
    1.0 + s * (k1 + s * k2)
}

/// The `(vignetting, vignetting_centre_px)` fields of [`SensorParams`] for a `width × height`
/// camera with principal point `(cx, cy)` and coefficients `k` (`None`: off, all zero).
pub fn vignetting_params(
    k: Option<[f32; 2]>,
    width: u32,
    height: u32,
    cx: f32,
    cy: f32,
) -> ([f32; 4], [f32; 4]) {
    let Some([k1, k2]) = k else {
        return ([0.0; 4], [0.0; 4]);
    };
    let r2 = vignetting_radius_sq(width, height, cx, cy);
    ([k1, k2, (1.0 / r2) as f32, 0.0], [cx, cy, 0.0, 0.0])
}

/// R², the squared distance (px²) from the principal point `(cx, cy)` to the farthest corner
/// of a `width × height` image (at least 1).
pub fn vignetting_radius_sq(width: u32, height: u32, cx: f32, cy: f32) -> f64 {
    let (cx, cy) = (cx as f64, cy as f64);
    let dx = cx.max(width as f64 - cx);
    let dy = cy.max(height as f64 - cy);
    (dx * dx + dy * dy).max(1.0)
}

impl SensorParams {
    /// Whether colour-filter gains apply (any non-zero): the kernel's `GAINS`.
    #[inline]
    pub fn gains_on(&self) -> bool {
        self.gains != [0.0; 4]
    }

    /// Whether vignetting is on (a non-zero coefficient): the kernel's `VIGNETTING`.
    #[inline]
    pub fn vignetting_on(&self) -> bool {
        self.vignetting[0] != 0.0 || self.vignetting[1] != 0.0
    }

    /// Samples per output word.
    pub fn per_word(&self) -> u32 {
        if self.bits == 8 {
            4
        } else {
            2
        }
    }
}

/// Gaussian taps of σ `blur_px` (camera px), radius ⌈3σ⌉ up to [`MAX_BLUR_RADIUS`],
/// normalised so the 2-D kernel sums to 1.
pub fn blur_taps(blur_px: f32) -> (u32, [[f32; 4]; 4]) {
    let mut w = [[0.0f32; 4]; 4];
    if blur_px <= 0.0 {
        w[0][0] = 1.0;
        return (0, w);
    }
    let radius = ((3.0 * blur_px).ceil() as u32).min(MAX_BLUR_RADIUS);
    let raw: Vec<f64> = (0..=radius)
        .map(|k| (-(k as f64).powi(2) / (2.0 * (blur_px as f64).powi(2))).exp())
        .collect();
    let sum: f64 = raw[0] + 2.0 * raw[1..].iter().sum::<f64>();
    for (k, r) in raw.iter().enumerate() {
        w[k / 4][k % 4] = (r / sum) as f32;
    }
    (radius, w)
}

/// Must match `Params` in shaders/subsurface.wgsl: the subsurface spread of one band's
/// irradiance (`[material] subsurface`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct SubsurfaceParams {
    /// Camera width (px).
    pub width: u32,
    /// Rows of the irradiance band (the cast rows, halo included).
    pub rows: u32,
    /// Taps on either side of a pixel along a row (first pass) or column (second pass), px:
    /// [`crate::scene::SubsurfaceSpec::reach_px`].
    pub reach: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Share of the irradiance re-emitted after the spread.
    pub fraction: f32,
    /// `1 / (2σ²)` (mm⁻²), σ = `radius_mm`: a tap at surface distance `d` weighs
    /// `exp(−d²/(2σ²))`.
    pub inv_two_sigma2: f32,
    /// Padding.
    pub _pad: [u32; 2],
}
crate::shaders::wgsl_layout!(SubsurfaceParams as "Params", size 32, {
    width: 0,
    rows: 4,
    reach: 8,
    grid_width: 12,
    fraction: 16,
    inv_two_sigma2: 20,
    _pad: 24,
});

impl SubsurfaceParams {
    /// The spread of `spec` for a band of `rows` rows of a `width`-px camera whose nominal
    /// footprint is `footprint_mm` (mm per px).
    pub fn new(
        spec: &crate::scene::SubsurfaceSpec,
        footprint_mm: f32,
        width: u32,
        rows: u32,
    ) -> Self {
        let r = spec.radius_mm as f64;
        SubsurfaceParams {
            width,
            rows,
            reach: spec.reach_px(footprint_mm),
            grid_width: 0,
            fraction: spec.fraction,
            inv_two_sigma2: (1.0 / (2.0 * r * r)) as f32,
            _pad: [0; 2],
        }
    }
}

/// Must match `Params` in shaders/interreflect.wgsl: the bounce rays of one band
/// (`[material] interreflection`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct InterreflectParams {
    /// The projector.
    pub projector: DeviceParams,
    /// Camera width (px).
    pub width: u32,
    /// Rows of the band (the cast rows).
    pub rows: u32,
    /// First camera row of the band.
    pub row0: u32,
    /// Invocations per dispatch row.
    pub grid_width: u32,
    /// Projector distance of the nominal white level (mm).
    pub ref_dist_mm: f32,
    /// Ray origin offset along the normal (mm).
    pub shadow_eps_mm: f32,
    /// First texel entry of the albedo textures (`Textures::texel_base`), set by the GPU host.
    pub tex_base: u32,
    /// Padding.
    pub _pad: u32,
    /// The BVH's root node, set by the GPU host.
    pub root: [[u32; 4]; 2],
}
crate::shaders::wgsl_layout!(InterreflectParams as "Params", size 176, {
    projector: 0,
    width: 112,
    rows: 116,
    row0: 120,
    grid_width: 124,
    ref_dist_mm: 128,
    shadow_eps_mm: 132,
    tex_base: 136,
    _pad: 140,
    root: 144,
});

impl InterreflectParams {
    /// The bounce pass of the band `row0 .. row0 + rows` of `rig`'s camera.
    pub fn new(rig: &Rig, row0: u32, rows: u32) -> Self {
        InterreflectParams {
            projector: DeviceParams::new(&rig.projector),
            width: rig.camera.width,
            rows,
            row0,
            grid_width: 0,
            ref_dist_mm: rig.projector_reference_distance_mm(),
            shadow_eps_mm: SHADOW_EPS_MM,
            tex_base: 0,
            _pad: 0,
            root: [[0; 4]; 2],
        }
    }
}
