#import pattern_lookup
// Shading pass of scan synthesis, once per pattern frame and cheap: per camera pixel, the
// mean over its samples of the projector irradiance (the blurred pattern at the sample's
// projector coordinates, raised to the projector's gamma under `GAMMA`) times the sample's
// direct weight, plus ambient light. Output in
// electrons, before camera blur and noise. CPU twin: src/synth/cpu/shade.rs.
//
// Every GCLS frame is separable, P(x, y) = a(x)·b(y) (a column code has b = 1, a row code
// a = 1), and so is its Gaussian blur, so the blurred frame is held as two 1-D profiles
// (`render::pattern_profiles`): A = blur(a) over the projector columns, B = blur(b) over its
// rows. The lookup is the bilinear interpolation between texel centres (i + 0.5) of A(x)·B(y),
// i.e. lerp(A, u)·lerp(B, v), zero outside the frame. Each profile entry is the pair of texels
// (i − 1, i) (clamped at the ends), so one lookup is two texel fetches (Rg32Float).

// ShadeParams, pattern_at and shade_pixel: shaders/shared/pattern_lookup.wgsl.

@group(0) @binding(0) var<uniform> params: ShadeParams;
@group(0) @binding(1) var samples: texture_storage_2d<rgba32float, read>;
// Row 0: proj_width + 1 column pairs; row 1: proj_height + 1 row pairs (see the header).
@group(0) @binding(2) var profiles: texture_storage_2d<rg32float, read>;
@group(0) @binding(3) var<storage, read_write> irradiance: array<f32>;
// `[material] interreflection`: BOUNCES samples a pixel, (u px, v px, weight, 0), in rows of
// TEX_WIDTH texels (shaders/interreflect.wgsl); a placeholder is bound when BOUNCES is 0.
@group(0) @binding(4) var bounces: texture_storage_2d<rgba32float, read>;

// Compiled-in: bounce samples per pixel (0: no interreflection).
override BOUNCES: u32 = 0u;


@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    var e = shade_pixel(params, i, params.samples);
    if (BOUNCES > 0u) {
        // The once-reflected pattern light (`add_bounces` in the CPU twin).
        var sum = 0.0;
        for (var k = 0u; k < BOUNCES; k++) {
            let j = i * BOUNCES + k;
            let s = textureLoad(bounces, vec2<u32>(j % TEX_WIDTH, j / TEX_WIDTH));
            var level = pattern_at(s.xy, params.proj_width, params.proj_height);
            if (GAMMA) {
                level = select(0.0, pow(level, params.gamma), level > 0.0);
            }
            let light = params.black_level + (1.0 - params.black_level) * level;
            sum += select(0.0, s.z * light, s.z > 0.0);
        }
        e += sum * params.white_e;
    }
    irradiance[i] = e;
}
