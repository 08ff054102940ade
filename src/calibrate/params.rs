//! The parameter block of shaders/calibrate.wgsl (with its layout asserts) and the raw fit it
//! returns, shared by the CPU twin ([`super::cpu`]) and the GPU host ([`super::gpu`]).

use bytemuck::{Pod, Zeroable};

/// Most planes one calibration may hold (the kernel's `heights` table).
pub const MAX_PLANES: usize = 16;

/// The kernel's parameter block. Must be kept in sync with `Params` in shaders/calibrate.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, PartialEq)]
pub struct CalibrateParams {
    /// Pixels in this band.
    pub band_pixels: u32,
    /// Number of planes n (at most [`MAX_PLANES`]).
    pub planes: u32,
    /// Index of the plane at h = 0.
    pub ref_plane: u32,
    /// 1 when the per-plane world X, Y (mm) are bound.
    pub has_xyz: u32,
    /// Invocations per dispatch row (workgroups.x × 64).
    pub grid_width: u32,
    /// Non-reference planes needed for a fit.
    pub min_planes: u32,
    /// |b⊥|² / |b|² below this is a singular system.
    pub singular_ratio: f32,
    /// Padding to the WGSL layout.
    pub _pad: u32,
    /// h_k (mm) at `heights[k / 4][k % 4]`.
    pub heights: [[f32; 4]; 4],
}
crate::shaders::wgsl_layout!(CalibrateParams as "Params", size 96, {
    band_pixels: 0,
    planes: 4,
    ref_plane: 8,
    has_xyz: 12,
    grid_width: 16,
    min_planes: 20,
    singular_ratio: 24,
    _pad: 28,
    heights: 32,
});

impl CalibrateParams {
    /// Parameters for planes at `heights_mm` with the reference at `ref_plane`; band fields are
    /// left for the caller.
    pub fn new(heights_mm: &[f32], ref_plane: usize, has_xyz: bool) -> Self {
        assert!(
            heights_mm.len() <= MAX_PLANES,
            "at most {MAX_PLANES} planes"
        );
        let mut p = CalibrateParams {
            planes: heights_mm.len() as u32,
            ref_plane: ref_plane as u32,
            has_xyz: has_xyz as u32,
            min_planes: 2,
            // |b⊥|²/|b|²: the part of L not proportional to h. Noise-free planes give about
            // (Δ(L/h)/(L/h))² ~ 1e-3 and more; below 1e-9 the fit is f32 round-off.
            singular_ratio: 1e-9,
            ..Zeroable::zeroed()
        };
        for (k, &h) in heights_mm.iter().enumerate() {
            p.heights[k / 4][k % 4] = h;
        }
        p
    }
}

/// The raw per-pixel outputs of the kernel (or its twin), as laid out in the shader.
#[derive(Clone, Debug, Default)]
pub struct RawFit {
    /// (d (projector px), S (mm), code_ref (projector px), residual RMS (mm)).
    pub fit: Vec<[f32; 4]>,
    /// (X0_x, X0_y, V_x, V_y).
    pub ev: Vec<[f32; 4]>,
    /// reason | planes used << 8 | xyz reason << 16 | xyz planes << 24.
    pub info: Vec<u32>,
}
