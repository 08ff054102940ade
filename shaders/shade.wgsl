// Shading pass of scan synthesis, once per pattern frame and cheap: per camera pixel, the
// mean over its samples of the projector irradiance (the blurred pattern at the sample's
// projector coordinates) times the sample's direct weight, plus ambient light. Output in
// electrons, before camera blur and noise. CPU twin: src/cpu/shade.rs.
//
// Every GCLS frame is separable, P(x, y) = a(x)·b(y) (a column code has b = 1, a row code
// a = 1), and so is its Gaussian blur, so the blurred frame is held as two 1-D profiles
// (`render::pattern_profiles`): A = blur(a) over the projector columns, B = blur(b) over its
// rows. The lookup is the bilinear interpolation between texel centres (i + 0.5) of A(x)·B(y),
// i.e. lerp(A, u)·lerp(B, v), zero outside the frame. Each profile entry is the pair of texels
// (i − 1, i) (clamped at the ends), so one lookup is two vec2 loads.

// Must match `ShadeParams` in src/gpu/shade.rs.
struct Params {
    width: u32,           // camera width (px)
    rows: u32,            // camera rows in this band (including blur halo)
    samples: u32,         // samples per pixel (ss²)
    grid_width: u32,      // invocations per dispatch row
    proj_width: u32,      // projector width (px)
    proj_height: u32,     // projector height (px)
    white_e: f32,         // electrons for albedo 1 facing the projector at the reference distance, full white
    ambient_e: f32,       // electrons for albedo 1 from ambient light
    black_level: f32,     // projector black as a fraction of its white
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
};

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> samples: array<vec4<f32>>;
// proj_width + 1 column pairs, then proj_height + 1 row pairs (see the header).
@group(0) @binding(2) var<storage, read> profiles: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read_write> irradiance: array<f32>;

fn pattern_at(uv: vec2<f32>) -> f32 {
    let w = f32(params.proj_width);
    let h = f32(params.proj_height);
    // `&`, not `&&`: no short-circuit branches (lavapipe runs every branch).
    let inside = all(uv >= vec2<f32>(0.0)) & all(uv < vec2<f32>(w, h));
    let p = uv - vec2<f32>(0.5);
    let f = floor(p);
    let t = p - f;
    // Pair index floor(p) + 1 in 0..=size; clamped so that samples outside stay in bounds.
    let ix = u32(clamp(f.x + 1.0, 0.0, w));
    let iy = u32(clamp(f.y + 1.0, 0.0, h));
    let a = profiles[ix];
    let b = profiles[params.proj_width + 1u + iy];
    return select(0.0, mix(a.x, a.y, t.x) * mix(b.x, b.y, t.y), inside);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    var direct = 0.0;
    var ambient = 0.0;
    let dark = params.black_level;
    let span = 1.0 - params.black_level;
    for (var k = 0u; k < params.samples; k++) {
        let s = samples[i * params.samples + k];
        let light = dark + span * pattern_at(s.xy);
        direct += select(0.0, s.z * light, s.z > 0.0);
        ambient += s.w;
    }
    let n = f32(params.samples);
    irradiance[i] = (direct * params.white_e + ambient * params.ambient_e) / n;
}
