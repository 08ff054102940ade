// Shading pass of scan synthesis, once per pattern frame and cheap: per camera pixel, the
// mean over its samples of the projector irradiance (the blurred pattern, sampled bilinearly
// at the sample's projector coordinates) times the sample's direct weight, plus ambient light.
// Output in electrons, before camera blur and noise. CPU twin: src/cpu/shade.rs.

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
@group(0) @binding(2) var<storage, read> pattern: array<f32>;   // blurred frame, 0..1, row-major
@group(0) @binding(3) var<storage, read_write> irradiance: array<f32>;

fn texel(x: i32, y: i32) -> f32 {
    let w = i32(params.proj_width);
    let h = i32(params.proj_height);
    let cx = clamp(x, 0, w - 1);
    let cy = clamp(y, 0, h - 1);
    return pattern[u32(cy) * params.proj_width + u32(cx)];
}

// Bilinear between texel centres (i + 0.5); no light outside the projector frame.
fn pattern_at(uv: vec2<f32>) -> f32 {
    if (uv.x < 0.0 || uv.y < 0.0 || uv.x >= f32(params.proj_width) || uv.y >= f32(params.proj_height)) {
        return 0.0;
    }
    let p = uv - vec2<f32>(0.5);
    let f = floor(p);
    let t = p - f;
    let x = i32(f.x);
    let y = i32(f.y);
    let top = mix(texel(x, y), texel(x + 1, y), t.x);
    let bottom = mix(texel(x, y + 1), texel(x + 1, y + 1), t.x);
    return mix(top, bottom, t.y);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.grid_width;
    if (i >= params.width * params.rows) {
        return;
    }
    var direct = 0.0;
    var ambient = 0.0;
    for (var k = 0u; k < params.samples; k++) {
        let s = samples[i * params.samples + k];
        if (s.z > 0.0) {
            let light = params.black_level + (1.0 - params.black_level) * pattern_at(s.xy);
            direct += s.z * light;
        }
        ambient += s.w;
    }
    let n = f32(params.samples);
    irradiance[i] = (direct * params.white_e + ambient * params.ambient_e) / n;
}
