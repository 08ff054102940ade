// Pixel-to-pixel calibration (paper 002, eq. 3): per camera pixel, fits d and S of
// h = L·S/(d + L) to n plane scans at known heights h_k (mm), L_k = code_k − code_ref
// (projector px), by least squares on [h_k, −L_k]·[d, S]ᵀ = −h_k·L_k; and, where the planes
// come with known world XYZ, the exploding vector X(h) = X0 + h·V. One invocation per pixel.
// CPU twin: src/calibrate/cpu.rs (same f32 operations in the same order).

// Must be kept in sync with `CalibrateParams` in src/calibrate/params.rs.
struct Params {
    band_pixels: u32,     // pixels in this band
    planes: u32,          // number of planes n (≤ 16)
    ref_plane: u32,       // index of the plane at h = 0
    has_xyz: u32,         // 1 when xyz holds per-plane X, Y (mm)
    grid_width: u32,      // invocations per dispatch row (workgroups.x * 64)
    min_planes: u32,      // non-reference planes needed for a fit (2)
    singular_ratio: f32,  // |b⊥|² / |b|² below this is a singular system
    _pad: u32,
    heights: array<vec4<f32>, 4>,  // h_k (mm) at heights[k / 4][k % 4]
};

// Reason codes: must be kept in sync with `CAL_REASONS` in src/calibrate/mod.rs.
const VALID: u32 = 0u;
const REF_INVALID: u32 = 1u;
const TOO_FEW_PLANES: u32 = 2u;
const SINGULAR: u32 = 3u;
const NON_FINITE: u32 = 4u;
const XYZ_TOO_FEW: u32 = 1u;

// The per-plane inputs are layers of read-only storage textures, TEX_WIDTH texels a row, pixel i
// at texel (i % TEX_WIDTH, i / TEX_WIDTH): on lavapipe a texel load gathers per channel, where
// a storage-buffer load at a per-lane index is a loop over the lanes.
const TEX_WIDTH: u32 = 4096u;   // `gpu::TEX_WIDTH`
const TEX_SHIFT: u32 = 12u;

@group(0) @binding(0) var<uniform> params: Params;
// Decoded code per plane (projector px), NaN where the decode is invalid: plane k in layer k.
@group(0) @binding(1) var codes: texture_storage_2d_array<r32float, read>;
// Known world X, Y per plane (mm), NaN where unknown: plane k in layer k (a 1×1 placeholder
// without them).
@group(0) @binding(2) var xyz: texture_storage_2d_array<rg32float, read>;
// Per pixel (d (projector px), S (mm), code_ref (projector px), residual RMS (mm)).
@group(0) @binding(3) var<storage, read_write> out_fit: array<vec4<f32>>;
// Per pixel (X0_x, X0_y, V_x, V_y) (mm, mm, mm/mm, mm/mm); X0_z = 0 and V_z = 1.
@group(0) @binding(4) var<storage, read_write> out_ev: array<vec4<f32>>;
// Per pixel: reason | planes used << 8 | xyz reason << 16 | xyz planes << 24.
@group(0) @binding(5) var<storage, read_write> out_info: array<u32>;

fn nan() -> f32 {
    return bitcast<f32>(0x7fc00000u);
}

fn is_finite(x: f32) -> bool {
    // NaN fails both comparisons; ±inf fails the second.
    return x == x && abs(x) <= 3.4028235e38;
}

fn height(k: u32) -> f32 {
    return params.heights[k / 4u][k % 4u];
}

// Plane k's code at texel t.
fn code(t: vec2<u32>, k: u32) -> f32 {
    return textureLoad(codes, t, k).x;
}

// Plane k's known X, Y at texel t.
fn plane_xy(t: vec2<u32>, k: u32) -> vec2<f32> {
    return textureLoad(xyz, t, k).xy;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.band_pixels) {
        return;
    }
    let t = vec2<u32>(i & (TEX_WIDTH - 1u), i >> TEX_SHIFT);
    let code_ref = code(t, params.ref_plane);
    var reason = VALID;
    var used = 0u;
    var d = nan();
    var s = nan();
    var residual = nan();
    if (!is_finite(code_ref)) {
        reason = REF_INVALID;
    } else {
        // Columns a = h, b = −L, right-hand side r = −h·L. Modified Gram–Schmidt: b⊥ = b − μa.
        var aa = 0.0;
        var ab = 0.0;
        var bb_full = 0.0;
        var ar = 0.0;
        for (var k = 0u; k < params.planes; k = k + 1u) {
            let c = code(t, k);
            if (k == params.ref_plane || !is_finite(c)) {
                continue;
            }
            let h = height(k);
            let l = c - code_ref;
            aa = aa + h * h;
            ab = ab + h * (-l);
            bb_full = bb_full + l * l;
            ar = ar + h * (-h * l);
            used = used + 1u;
        }
        if (used < params.min_planes) {
            reason = TOO_FEW_PLANES;
        } else {
            let mu = ab / aa;
            var bb = 0.0;
            var br = 0.0;
            for (var k = 0u; k < params.planes; k = k + 1u) {
                let c = code(t, k);
                if (k == params.ref_plane || !is_finite(c)) {
                    continue;
                }
                let h = height(k);
                let l = c - code_ref;
                let bp = -l - mu * h;
                bb = bb + bp * bp;
                br = br + bp * (-h * l);
            }
            if (!(bb > params.singular_ratio * bb_full)) {
                reason = SINGULAR;
            } else {
                s = br / bb;
                d = ar / aa - mu * s;
                var se = 0.0;
                for (var k = 0u; k < params.planes; k = k + 1u) {
                    let c = code(t, k);
                    if (k == params.ref_plane || !is_finite(c)) {
                        continue;
                    }
                    let l = c - code_ref;
                    let e = l * s / (d + l) - height(k);
                    se = se + e * e;
                }
                residual = sqrt(se / f32(used));
                if (!(is_finite(d) && is_finite(s) && is_finite(residual))) {
                    reason = NON_FINITE;
                }
            }
        }
    }
    if (reason != VALID) {
        d = nan();
        s = nan();
        residual = nan();
    }

    // Exploding vector: X(h) = X0 + h·V over the planes with known X, Y (centred least squares).
    var ev = vec4<f32>(nan(), nan(), nan(), nan());
    var xyz_reason = XYZ_TOO_FEW;
    var xyz_used = 0u;
    if (params.has_xyz == 1u) {
        var sh = 0.0;
        var sx = 0.0;
        var sy = 0.0;
        for (var k = 0u; k < params.planes; k = k + 1u) {
            let p = plane_xy(t, k);
            let x = p.x;
            let y = p.y;
            if (!(is_finite(x) && is_finite(y))) {
                continue;
            }
            sh = sh + height(k);
            sx = sx + x;
            sy = sy + y;
            xyz_used = xyz_used + 1u;
        }
        if (xyz_used >= 2u) {
            let m = f32(xyz_used);
            let hm = sh / m;
            let xm = sx / m;
            let ym = sy / m;
            var shh = 0.0;
            var shx = 0.0;
            var shy = 0.0;
            for (var k = 0u; k < params.planes; k = k + 1u) {
                let p = plane_xy(t, k);
                let x = p.x;
                let y = p.y;
                if (!(is_finite(x) && is_finite(y))) {
                    continue;
                }
                let dh = height(k) - hm;
                shh = shh + dh * dh;
                shx = shx + dh * (x - xm);
                shy = shy + dh * (y - ym);
            }
            if (shh > 0.0) {
                let vx = shx / shh;
                let vy = shy / shh;
                ev = vec4<f32>(xm - vx * hm, ym - vy * hm, vx, vy);
                xyz_reason = VALID;
            }
        }
    }
    out_fit[i] = vec4<f32>(d, s, code_ref, residual);
    out_ev[i] = ev;
    out_info[i] = reason | (used << 8u) | (xyz_reason << 16u) | (xyz_used << 24u);
}
