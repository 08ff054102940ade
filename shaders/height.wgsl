// Height measurement with a pixel-to-pixel calibration (paper 002, eq. 2): per camera pixel
// L = code − code_ref (projector px), h = L·S/(d + L) (mm) and, with exploding vectors,
// XYZ = X0 + h·V (mm). One invocation per pixel. CPU twin: src/cpu/height.rs.

// Must be kept in sync with `HeightParams` in src/gpu/height.rs.
struct Params {
    band_pixels: u32,  // pixels in this band
    has_xyz: u32,      // 1 when the calibration has exploding vectors
    grid_width: u32,   // invocations per dispatch row (workgroups.x * 64)
    _pad: u32,
};

// Reason codes: must be kept in sync with `MEASURE_REASONS` in src/measure.rs.
const VALID: u32 = 0u;
const DECODE_INVALID: u32 = 1u;
const CALIB_INVALID: u32 = 2u;
const NON_FINITE: u32 = 3u;

@group(0) @binding(0) var<uniform> params: Params;
// Decoded code (projector px), NaN where the decode is invalid.
@group(0) @binding(1) var<storage, read> code: array<f32>;
// Calibration per pixel: (d (projector px), S (mm), code_ref (projector px), valid ? 1 : 0).
@group(0) @binding(2) var<storage, read> calib: array<vec4<f32>>;
// Exploding vectors per pixel: (X0_x, X0_y, V_x, V_y), NaN where not calibrated.
@group(0) @binding(3) var<storage, read> ev: array<vec4<f32>>;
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
    let c = code[i];
    let cal = calib[i];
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
        } else if (params.has_xyz == 1u) {
            let e = ev[i];
            x = e.x + h * e.z;
            y = e.y + h * e.w;
        }
    }
    out_points[i] = vec4<f32>(x, y, h, bitcast<f32>(reason));
}
