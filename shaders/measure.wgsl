// Height measurement with a pixel-to-pixel calibration (paper 002, eq. 2): per camera pixel
// L = code − code_ref (projector px), h = L·S/(d + L) (mm) and, with exploding vectors,
// XYZ = X0 + h·V (mm). One invocation per pixel. CPU twin: src/measure/cpu.rs.

// Must be kept in sync with `HeightParams` in src/measure/params.rs.
struct Params {
    band_pixels: u32,  // pixels in this band
    grid_width: u32,   // invocations per dispatch row (workgroups.x * 64)
    _pad0: u32,
    _pad1: u32,
};

// Reason codes: must be kept in sync with `MEASURE_REASONS` in src/measure/mod.rs.
const VALID: u32 = 0u;
const DECODE_INVALID: u32 = 1u;
const CALIB_INVALID: u32 = 2u;
const NON_FINITE: u32 = 3u;

// Whether the calibration has exploding vectors; false compiles their load out (lavapipe would
// load them, masked, for every pixel).
override HAS_XYZ: bool = true;

// The per-pixel inputs are read-only storage textures of TEX_WIDTH texels a row, pixel i at
// texel (i % TEX_WIDTH, i / TEX_WIDTH): on lavapipe a texel load gathers per channel, where a
// storage-buffer load at a per-lane index is a loop over the lanes.
const TEX_WIDTH: u32 = 4096u;   // `gpu::TEX_WIDTH`
const TEX_SHIFT: u32 = 12u;

@group(0) @binding(0) var<uniform> params: Params;
// Decoded code (projector px), NaN where the decode is invalid.
@group(0) @binding(1) var code: texture_storage_2d<r32float, read>;
// Calibration per pixel: (d (projector px), S (mm), code_ref (projector px), valid ? 1 : 0).
@group(0) @binding(2) var calib: texture_storage_2d<rgba32float, read>;
// Exploding vectors per pixel: (X0_x, X0_y, V_x, V_y), NaN where not calibrated (HAS_XYZ).
@group(0) @binding(3) var ev: texture_storage_2d<rgba32float, read>;
// Per pixel (X, Y, Z = h (mm), reason as bits).
@group(0) @binding(4) var<storage, read_write> out_points: array<vec4<f32>>;

fn nan() -> f32 {
    return bitcast<f32>(0x7fc00000u);
}

fn is_finite(x: f32) -> bool {
    return x == x && abs(x) <= 3.4028235e38;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.band_pixels) {
        return;
    }
    let t = vec2<u32>(i & (TEX_WIDTH - 1u), i >> TEX_SHIFT);
    let c = textureLoad(code, t).x;
    let cal = textureLoad(calib, t);
    var reason = VALID;
    var h = nan();
    var x = nan();
    var y = nan();
    if (!is_finite(c)) {
        reason = DECODE_INVALID;
    } else if (cal.w != 1.0) {
        reason = CALIB_INVALID;
    } else {
        let l = c - cal.z;
        h = l * cal.y / (cal.x + l);
        if (!is_finite(h)) {
            reason = NON_FINITE;
            h = nan();
        } else if (HAS_XYZ) {
            let e = textureLoad(ev, t);
            x = e.x + h * e.z;
            y = e.y + h * e.w;
        }
    }
    out_points[i] = vec4<f32>(x, y, h, bitcast<f32>(reason));
}
