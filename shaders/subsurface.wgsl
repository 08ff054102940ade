// Subsurface pass of scan synthesis (`[material] subsurface`), once per pattern frame between
// the shading and sensor passes: a share `fraction` of each camera pixel's irradiance is
// re-emitted after a Gaussian spread of σ `radius_mm` across the surface (Gupta et al., "A
// practical approach to 3D scanning in the presence of interreflections, subsurface scattering
// and defocus", IJCV 2013), E' = (1 − fraction)·E + fraction·S(E). The spread is separable,
// rows first (COLUMNS false: `dst` = S_rows(src)), then columns (COLUMNS true: `src` = the
// rows pass, `dst` = E, mixed in place). Each pass is a normalised sum over the `reach` pixels
// on either side within the band, a pixel j weighing exp(−|X_j − X_i|²/(2σ²)) with X the
// pixel-centre surface points of the geometry pass: background pixels (no hit) weigh 0, and
// another surface far from X_i next to nothing, so light spreads along the surface only.
// Pixels without a hit keep E. The weights' exponential is `exp_spread`, a polynomial the CPU
// twin evaluates with the same operations. CPU twin: src/synth/cpu/subsurface.rs.

// Must match `SubsurfaceParams` in src/synth/params.rs.
struct Params {
    width: u32,           // camera width (px)
    rows: u32,            // rows of the irradiance band (cast rows)
    reach: u32,           // taps on either side (px)
    grid_width: u32,      // invocations per dispatch row
    fraction: f32,        // share re-emitted after the spread
    inv_two_sigma2: f32,  // 1 / (2σ²), mm⁻²
    _pad0: u32,
    _pad1: u32,
};

@group(0) @binding(0) var<uniform> params: Params;
// 3 per pixel of the band, as the geometry pass writes them: (x, y, z mm, mask bits), ...
@group(0) @binding(1) var<storage, read> truth: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> src: array<f32>;
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;

// false: the rows pass; true: the columns pass and the mix.
override COLUMNS: bool = false;

const MASK_HIT: u32 = 1u;

// e^x for x <= 0: 2^(x log2 e) split into 2^i (exponent bits) and 2^f, f in [0, 1), by the
// degree-5 polynomial of shaders/decode.wgsl's `exp_poly` (relative error < 2e-7), with
// separate multiplies and adds; the exponent is clamped to [-126, 126].
fn exp_spread(x: f32) -> f32 {
    let y = clamp(x * 1.442695, -126.0, 126.0);
    let i = floor(y);
    let f = y - i;
    var q = f * 0.0018951073 + 0.008946215;
    q = f * q + 0.055863284;
    q = f * q + 0.24014077;
    q = f * q + 0.69315463;
    q = f * q + 0.9999999;
    return q * bitcast<f32>(u32(i32(i) + 127) << 23u);
}

// The normalised spread of `src` at band pixel i = (x, y) along a row or a column.
fn spread(i: u32, x: u32, y: u32) -> f32 {
    let c = truth[3u * i].xyz;
    let r = i32(params.reach);
    var sum = 0.0;
    var weights = 0.0;
    for (var k = -r; k <= r; k++) {
        var j = 0u;
        var inside = false;
        if (COLUMNS) {
            let yy = i32(y) + k;
            inside = yy >= 0 && yy < i32(params.rows);
            j = u32(yy) * params.width + x;
        } else {
            let xx = i32(x) + k;
            inside = xx >= 0 && xx < i32(params.width);
            j = y * params.width + u32(xx);
        }
        if (inside) {
            let t = truth[3u * j];
            if ((bitcast<u32>(t.w) & MASK_HIT) != 0u) {
                let d = t.xyz - c;
                let w = exp_spread(-(d.x * d.x + d.y * d.y + d.z * d.z) * params.inv_two_sigma2);
                sum += w * src[j];
                weights += w;
            }
        }
    }
    // The pixel itself weighs 1, so `weights` >= 1.
    return sum / weights;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    let x = i % params.width;
    let y = i / params.width;
    let hit = (bitcast<u32>(truth[3u * i].w) & MASK_HIT) != 0u;
    if (COLUMNS) {
        if (hit) {
            dst[i] = (1.0 - params.fraction) * dst[i] + params.fraction * spread(i, x, y);
        }
    } else {
        if (hit) {
            dst[i] = spread(i, x, y);
        } else {
            dst[i] = src[i];
        }
    }
}
