// Sensor pass of scan synthesis, once per pattern frame: camera defocus (a normalised Gaussian
// over the irradiance, clamped at the image border), photon shot noise and read noise from a
// counter-based RNG keyed by (seed, frame, pixel), saturation and quantization. Each
// invocation writes one u32 word: four 8-bit samples or two 16-bit samples, little-endian.
// CPU twin: src/cpu/sensor.rs.

// Must match `SensorParams` in src/gpu/sensor.rs.
struct Params {
    width: u32,           // camera width (px)
    height: u32,          // camera height (px)
    row0: u32,            // first camera row written by this band
    rows: u32,            // rows written by this band
    irr_row0: u32,        // first camera row held in `irradiance`
    irr_rows: u32,        // rows held in `irradiance`
    radius: u32,          // blur radius (px), taps -radius..radius
    bits: u32,            // bit depth (8 packs 4 per word; more pack 2)
    seed: u32,            // noise seed (folded to 32 bits)
    frame: u32,           // frame index in the stack
    noise: u32,           // 1: shot and read noise; 0: none
    out_offset: u32,      // first output word of this frame
    words: u32,           // output words of this band
    grid_width: u32,      // invocations per dispatch row
    full_well_e: f32,     // electrons at full scale
    read_noise_e: f32,    // read noise (electrons, σ)
    weights: array<vec4<f32>, 4>,   // normalised 1-D blur taps 0..radius (max 15)
};

@group(0) @binding(0) var<uniform> params: Params;
// Padded to a multiple of 4 values (16 B).
@group(0) @binding(1) var<storage, read> irradiance: array<vec4<f32>>;

// Compiled-in copies of params.radius, params.noise == 1 and params.bits == 8; QUAD: no blur,
// 8 bits and the band's first pixel at a multiple of 4 in `irradiance`, so a word's four
// pixels are one vec4 load.
override RADIUS: u32 = 0u;
override NOISE: bool = true;
override BITS8: bool = true;
override QUAD: bool = false;

fn irr(i: u32) -> f32 {
    return irradiance[i / 4u][i % 4u];
}
@group(0) @binding(2) var<storage, read_write> out_words: array<u32>;

fn tap(k: u32) -> f32 {
    return params.weights[k / 4u][k % 4u];
}

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Uniform in (0, 1) from the top 24 bits.
fn unit(h: u32) -> f32 {
    return (f32(h >> 8u) + 0.5) * (1.0 / 16777216.0);
}

fn blurred(x: u32, y: u32) -> f32 {
    let r = i32(RADIUS);
    if (r == 0) {
        return irr((y - params.irr_row0) * params.width + x);
    }
    var sum = 0.0;
    for (var dy = -r; dy <= r; dy++) {
        let yy = u32(clamp(i32(y) + dy, 0, i32(params.height) - 1)) - params.irr_row0;
        var row = 0.0;
        for (var dx = -r; dx <= r; dx++) {
            let xx = u32(clamp(i32(x) + dx, 0, i32(params.width) - 1));
            row += tap(u32(abs(dx))) * irr(yy * params.width + xx);
        }
        sum += tap(u32(abs(dy))) * row;
    }
    return sum;
}

// The digital number of irradiance `e` (electrons) at camera pixel (x, y).
fn quantize(e_in: f32, x: u32, y: u32) -> u32 {
    var e = e_in;
    if (NOISE) {
        let index = y * params.width + x;
        let h1 = pcg(index ^ pcg(params.frame ^ pcg(params.seed)));
        let h2 = pcg(h1);
        let r = sqrt(-2.0 * log(unit(h1)));
        let a = 6.2831853 * unit(h2) - 3.1415927;   // in (-π, π), where Vulkan bounds sin/cos error
        let g1 = r * cos(a);
        let g2 = r * sin(a);
        e = e + sqrt(max(e, 0.0)) * g1 + params.read_noise_e * g2;
    }
    let full = f32((1u << params.bits) - 1u);
    let dn = clamp(floor(e / params.full_well_e * full + 0.5), 0.0, full);
    return u32(dn);
}

fn sample_value(p: u32) -> u32 {
    let x = p % params.width;
    let y = params.row0 + p / params.width;
    return quantize(blurred(x, y), x, y);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let w = gid.x + gid.y * params.grid_width;
    if (w >= params.words) {
        return;
    }
    let count = params.width * params.rows;
    var word = 0u;
    if (QUAD) {
        let p0 = w * 4u;
        let e = irradiance[((params.row0 - params.irr_row0) * params.width + p0) / 4u];
        for (var k = 0u; k < 4u; k++) {
            let p = p0 + k;
            let x = p % params.width;
            let y = params.row0 + p / params.width;
            let v = quantize(e[k], x, y);
            word |= select(0u, v << (8u * k), p < count);
        }
    } else if (BITS8) {
        for (var k = 0u; k < 4u; k++) {
            let p = w * 4u + k;
            if (p < count) {
                word |= sample_value(p) << (8u * k);
            }
        }
    } else {
        for (var k = 0u; k < 2u; k++) {
            let p = w * 2u + k;
            if (p < count) {
                word |= sample_value(p) << (16u * k);
            }
        }
    }
    out_words[params.out_offset + w] = word;
}
