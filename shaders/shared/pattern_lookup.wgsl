// Shared by shaders/shade.wgsl and the fused path of shaders/sensor.wgsl (both
// `#import pattern_lookup`): the shading parameters, the blurred pattern at projector coordinates
// and the irradiance of one pixel. A kernel that imports it declares `samples`, a read-only
// Rgba32Float storage texture of TEX_WIDTH texels a row (per sample: projector u, v (px),
// direct weight (negative: unlit), ambient weight), and `profiles`, a read-only Rg32Float
// storage texture of TEX_WIDTH texels a row: the proj_width·K + 1 column pairs from row 0,
// then the proj_height·K + 1 row pairs from row (proj_width·K + TEX_WIDTH) / TEX_WIDTH, pair i
// of a table at (i % TEX_WIDTH, its first row + i / TEX_WIDTH); K = PROFILE_SUBSAMPLES samples
// per projector pixel, sample m at (m + 0.5) / K px (`PatternTexture` in src/synth/gpu/shade.rs).
// On lavapipe a texel load gathers per channel, where a storage-buffer load at a
// data-dependent index is a per-lane scalar loop, and a storage texture's load skips the
// per-lane mip-level arithmetic of a sampled texture's (docs/benchmarks.md, "Design measurements").
// CPU twin: src/synth/cpu/shade.rs.

// Texels per row of the `samples` texture and of the sensor pass's `irradiance` texture
// (`TEX_WIDTH` in src/gpu.rs): value j at texel (j % TEX_WIDTH, j / TEX_WIDTH).
const TEX_WIDTH: u32 = 4096u;
const TEX_SHIFT: u32 = 12u;   // log2(TEX_WIDTH)

// Profile samples per projector pixel (`PROFILE_SUBSAMPLES` in src/synth/params.rs).
const PROFILE_SUBSAMPLES: u32 = 8u;

// Must match `ShadeParams` in src/synth/params.rs.
struct ShadeParams {
    width: u32,           // camera width (px)
    rows: u32,            // camera rows in this band (including blur halo)
    samples: u32,         // samples per pixel (ss²)
    grid_width: u32,      // invocations per dispatch row
    proj_width: u32,      // projector width (px)
    proj_height: u32,     // projector height (px)
    white_e: f32,         // electrons for albedo 1 facing the projector at the reference distance, full white
    ambient_e: f32,       // electrons for albedo 1 from ambient light
    black_level: f32,     // projector black as a fraction of its white
    gamma: f32,           // projector response exponent: level P gives P^gamma (GAMMA)
    _pad1: u32,
    _pad2: u32,
};

// Compiled-in copy of shade_params.gamma != 1: the pattern level P becomes P^gamma (0 stays
// 0), the projector's non-linear response applied to the blurred level.
override GAMMA: bool = false;

// The blurred pattern at projector coordinates `uv` (px), 0 outside the frame.
fn pattern_at(uv: vec2<f32>, proj_width: u32, proj_height: u32) -> f32 {
    let w = f32(proj_width);
    let h = f32(proj_height);
    // `&`, not `&&`: no short-circuit branches (lavapipe runs every branch).
    let inside = all(uv >= vec2<f32>(0.0)) & all(uv < vec2<f32>(w, h));
    let k = f32(PROFILE_SUBSAMPLES);
    // uv·K is exact (K is a power of two), so a fused multiply-add changes nothing.
    let p = uv * k - vec2<f32>(0.5);
    let f = floor(p);
    let t = p - f;
    // Pair index floor(p) + 1 in 0..=size·K; clamped so that samples outside stay in bounds.
    let ix = u32(clamp(f.x + 1.0, 0.0, w * k));
    let iy = u32(clamp(f.y + 1.0, 0.0, h * k));
    let row0 = (proj_width * PROFILE_SUBSAMPLES + TEX_WIDTH) >> TEX_SHIFT;
    let a = textureLoad(profiles, vec2<u32>(ix & (TEX_WIDTH - 1u), ix >> TEX_SHIFT)).xy;
    let b = textureLoad(profiles, vec2<u32>(iy & (TEX_WIDTH - 1u), row0 + (iy >> TEX_SHIFT))).xy;
    return select(0.0, mix(a.x, a.y, t.x) * mix(b.x, b.y, t.y), inside);
}

// Irradiance (electrons) of band pixel i: the mean over its `n` samples of the pattern (P^gamma
// under GAMMA; `projector_response` in the CPU twin) times the direct weight, plus ambient light.
fn shade_pixel(sp: ShadeParams, i: u32, n: u32) -> f32 {
    var direct = 0.0;
    var ambient = 0.0;
    let dark = sp.black_level;
    let span = 1.0 - sp.black_level;
    for (var k = 0u; k < n; k++) {
        let j = i * n + k;
        let s = textureLoad(samples, vec2<u32>(j % TEX_WIDTH, j / TEX_WIDTH));
        var level = pattern_at(s.xy, sp.proj_width, sp.proj_height);
        if (GAMMA) {
            level = select(0.0, pow(level, sp.gamma), level > 0.0);
        }
        let light = dark + span * level;
        direct += select(0.0, s.z * light, s.z > 0.0);
        ambient += s.w;
    }
    return (direct * sp.white_e + ambient * sp.ambient_e) / f32(n);
}
