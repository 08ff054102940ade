#import pattern_lookup
#import random
// Sensor pass of scan synthesis, once per pattern frame: camera defocus (a normalised Gaussian
// over the irradiance, clamped at the image border; separable, with a ROWS_PASS dispatch
// first), camera vignetting (`VIGNETTING`), colour-filter gains (`GAINS`), photon shot noise and read noise from a
// counter-based RNG keyed by (seed, frame, pixel), saturation and quantization. Each
// invocation writes one u32 word: four 8-bit samples or two 16-bit samples, little-endian.
// Without camera blur (`SHADE_IN`) it also does the shading pass (the code of
// shaders/shade.wgsl, repeated below) for its pixels, with no irradiance buffer in between.
// CPU twin: src/synth/cpu/sensor.rs (and src/synth/cpu/shade.rs for the shading).

// Must match `SensorParams` in src/synth/params.rs.
struct Params {
    width: u32,           // camera width (px)
    height: u32,          // camera height (px)
    row0: u32,            // first camera row written by this band
    rows: u32,            // rows written by this band
    irr_row0: u32,        // first camera row held in `irradiance` (and `samples`)
    irr_rows: u32,        // rows held in `irradiance`
    radius: u32,          // blur radius (px), taps -radius..radius
    bits: u32,            // bit depth (8 packs 4 per word; more pack 2)
    key: u32,             // noise key of the frame, pcg(frame ^ pcg(seed))
    noise: u32,           // 1: shot and read noise; 0: none
    out_offset: u32,      // first output word of this frame
    words: u32,           // output words of this band
    grid_width: u32,      // invocations per dispatch row
    full_dn: f32,         // largest digital number, 2^bits − 1
    dn_per_e: f32,        // full_dn / full well (electrons)
    read_noise_e: f32,    // read noise (electrons, σ)
    vignetting: vec4<f32>, // k1, k2, 1/R² (R: principal point to farthest corner, px), 0
    vignetting_centre_px: vec4<f32>, // principal point cx, cy (px), 0, 0
    gains: vec4<f32>,     // colour-filter gains of the 2×2 cell, index (x & 1) + 2·(y & 1)
    weights: array<vec4<f32>, 4>,   // normalised 1-D blur taps 0..radius (max 15)
};

// ShadeParams and TEX_WIDTH: shaders/shared/pattern_lookup.wgsl.

@group(0) @binding(0) var<uniform> params: Params;
// A read-only R32Float storage texture of TEX_WIDTH texels a row (the blur taps are texel gathers on lavapipe,
// not per-lane storage loads): under ROWS_PASS the shade pass's output (electrons), else that
// output after ROWS_PASS. Unused (a placeholder is bound) under SHADE_IN.
@group(0) @binding(1) var irradiance: texture_storage_2d<r32float, read>;
@group(0) @binding(2) var<storage, read_write> out_words: array<u32>;
// The shading pass's inputs, used under SHADE_IN only (placeholders are bound otherwise).
@group(0) @binding(3) var<uniform> shade_params: ShadeParams;
@group(0) @binding(4) var samples: texture_storage_2d<rgba32float, read>;
@group(0) @binding(5) var profiles: texture_storage_2d<rg32float, read>;
// ROWS_PASS's output: the irradiance band blurred along x (a placeholder is bound otherwise).
@group(0) @binding(6) var<storage, read_write> rows_out: array<f32>;

// Compiled-in copies of params.radius, params.noise == 1 and params.bits == 8; SHADE_IN:
// radius 0, and the irradiance of each pixel is shaded here from `samples` and `profiles`.
override RADIUS: u32 = 0u;
override NOISE: bool = true;
override BITS8: bool = true;
override SHADE_IN: bool = false;
// Compiled-in: camera vignetting on (`vignetting_factor` multiplies each pixel's irradiance).
override VIGNETTING: bool = false;
// Compiled-in: colour-filter gains on (`filter_gain` multiplies each pixel's irradiance after
// vignetting): a Bayer mosaic, or one channel of an RGB frame.
override GAINS: bool = false;
// Compiled-in copy of shade_params.samples (SHADE_IN).
override SAMPLES: u32 = 1u;
// The first half of the separable camera blur: each invocation writes one pixel of the
// irradiance band (irr_rows rows) blurred along x into `rows_out`; the main pass then takes
// the taps along y. The sums are those of the direct 2-D blur, in its order.
override ROWS_PASS: bool = false;

fn irr(i: u32) -> f32 {
    return textureLoad(irradiance, vec2<u32>(i % TEX_WIDTH, i / TEX_WIDTH)).x;
}

fn tap(k: u32) -> f32 {
    return params.weights[k / 4u][k % 4u];
}

// ln x for positive normal x: x = 2^e·m, m in [√½, √2), ln m = 2·atanh(s) with
// s = (m − 1)/(m + 1), by its series to s⁹. Same operations as `ln_unit` in the CPU twin.
fn ln_unit(x: f32) -> f32 {
    let t = bitcast<u32>(x) - 0x3f3504f3u;
    let e = f32(bitcast<i32>(t) >> 23u);
    let m = bitcast<f32>((t & 0x007fffffu) + 0x3f3504f3u);
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let series = s * (2.0 + z * (0.6666667 + z * (0.4 + z * (0.2857143 + z * 0.22222222))));
    return e * 0.6931472 + series;
}

// The digital number of irradiance `e` (electrons) at camera pixel `index` (row-major), with
// shot and read noise: one standard normal value √t·w times √(max(e, 0) + σ_read²), the sum of
// both Gaussians, under one square root. t = −2 ln u and w (cos θ or sin θ) are the Box–Muller
// terms of the pixel's noise pair: in each run of 16 pixels from a multiple of 16, pixels j
// and j + 8 share pair 8·(index / 16) + j, the first taking cos θ. As `noise_pair`,
// `pair_terms` and `noisy` in the CPU twin.
fn quantize(e_in: f32, index: u32) -> u32 {
    var e = e_in;
    if (NOISE) {
        let pair = ((index >> 4u) << 3u) | (index & 7u);
        let h1 = pcg(pair ^ params.key);
        let h2 = pcg(h1);
        let t = max(-2.0 * ln_unit(unit(h1)), 0.0);
        let cs = cos_sin_quadrant(h2);
        let w = select(cs.x, cs.y, (index & 8u) != 0u);
        e = e + sqrt(t * (max(e, 0.0) + params.read_noise_e * params.read_noise_e)) * w;
    }
    let dn = clamp(floor(e * params.dn_per_e + 0.5), 0.0, params.full_dn);
    return u32(dn);
}

// Band pixel i of the irradiance band blurred along x (ROWS_PASS).
fn blur_row(i: u32) -> f32 {
    let r = i32(RADIUS);
    let x = i % params.width;
    let row0 = i - x;
    var row = 0.0;
    for (var dx = -r; dx <= r; dx++) {
        let xx = u32(clamp(i32(x) + dx, 0, i32(params.width) - 1));
        row += tap(u32(abs(dx))) * irr(row0 + xx);
    }
    return row;
}

// The camera blur at (x, y): the taps along y over the ROWS_PASS output.
fn blurred(x: u32, y: u32) -> f32 {
    let r = i32(RADIUS);
    if (r == 0) {
        return irr((y - params.irr_row0) * params.width + x);
    }
    var sum = 0.0;
    for (var dy = -r; dy <= r; dy++) {
        let yy = u32(clamp(i32(y) + dy, 0, i32(params.height) - 1)) - params.irr_row0;
        sum += tap(u32(abs(dy))) * irr(yy * params.width + x);
    }
    return sum;
}

// The share of its irradiance that camera pixel (x, y) receives: 1 + s·(k1 + s·k2), s the
// squared distance of the pixel centre from the principal point over R². Same operations as
// `vignetting_factor` in src/synth/params.rs.
fn vignetting_factor(x: u32, y: u32) -> f32 {
    let dx = f32(x) + 0.5 - params.vignetting_centre_px.x;
    let dy = f32(y) + 0.5 - params.vignetting_centre_px.y;
    let s = (dx * dx + dy * dy) * params.vignetting.z;
    return 1.0 + s * (params.vignetting.x + s * params.vignetting.y);
}

// The colour-filter gain of camera pixel (x, y): that of its cell position in the 2×2 mosaic.
// Same as `filter_gain` in src/synth/params.rs.
fn filter_gain(x: u32, y: u32) -> f32 {
    return params.gains[(x & 1u) + 2u * (y & 1u)];
}

// SHADE_IN shades with `shade_pixel` (shaders/shared/pattern_lookup.wgsl), as shade.wgsl.

// The digital number of band pixel p (row-major from row0) at camera column x, row y.
fn sample_value(p: u32, x: u32, y: u32) -> u32 {
    let index = params.row0 * params.width + p;
    var e: f32;
    if (SHADE_IN) {
        e = shade_pixel(shade_params, p, SAMPLES);
    } else {
        e = blurred(x, y);
    }
    if (VIGNETTING) {
        e = e * vignetting_factor(x, y);
    }
    if (GAINS) {
        e = e * filter_gain(x, y);
    }
    return quantize(e, index);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (ROWS_PASS) {
        let i = gid.x + gid.y * params.grid_width;
        if (i < params.width * params.irr_rows) {
            rows_out[i] = blur_row(i);
        }
        return;
    }
    let w = gid.x + gid.y * params.grid_width;
    if (w >= params.words) {
        return;
    }
    let count = params.width * params.rows;
    let per = select(2u, 4u, BITS8);
    let shift = 32u / per;
    let p0 = w * per;
    // One division per word: the column and row of its first pixel, then step.
    var x = p0 % params.width;
    var y = params.row0 + p0 / params.width;
    var word = 0u;
    for (var k = 0u; k < per; k++) {
        let p = p0 + k;
        if (p < count) {
            word |= sample_value(p, x, y) << (shift * k);
        }
        x += 1u;
        let wrap = x == params.width;
        x = select(x, 0u, wrap);
        y = select(y, y + 1u, wrap);
    }
    out_words[params.out_offset + w] = word;
}
