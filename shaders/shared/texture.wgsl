// Albedo textures, shared by shaders/raycast.wgsl (the camera hit) and shaders/interreflect.wgsl
// (the bounce point). The importing kernel declares `texdata` (layout: `Textures` in
// src/scene.rs: 2 entries per original triangle, its uvs and its texel offset and size, then the
// gray texels, four per entry) and `params.tex_base` (the index of the first texel entry).
// CPU twin: `texture_factor` in src/synth/cpu/raycast.rs.

// The texture factor of original triangle `ti` at hit point `p`: barycentric uv, repeat,
// nearest texel (v up, row 0 at the top); 1 for an untextured triangle.
fn texture_factor(ti: u32, p: vec3<f32>, tr: Tri) -> f32 {
    let a = texdata[2u * ti];
    let b = texdata[2u * ti + 1u];
    let offset = bitcast<u32>(b.z);
    if (offset == 0xffffffffu) {
        return 1.0;
    }
    let wh = bitcast<u32>(b.w);
    let w = wh & 0xffffu;
    let h = wh >> 16u;
    let e1 = tr.e1.xyz;
    let e2 = tr.e2.xyz;
    let q = p - tr.v0.xyz;
    let d00 = dot(e1, e1);
    let d01 = dot(e1, e2);
    let d11 = dot(e2, e2);
    let d20 = dot(q, e1);
    let d21 = dot(q, e2);
    let denom = d00 * d11 - d01 * d01;
    let b1 = (d11 * d20 - d01 * d21) / denom;
    let b2 = (d00 * d21 - d01 * d20) / denom;
    let uv = a.xy + b1 * (a.zw - a.xy) + b2 * (b.xy - a.xy);
    let fu = uv.x - floor(uv.x);
    let fv = uv.y - floor(uv.y);
    let tx = min(u32(fu * f32(w)), w - 1u);
    let ty = min(u32((1.0 - fv) * f32(h)), h - 1u);
    let k = offset + ty * w + tx;
    let e = texdata[params.tex_base + k / 4u];
    return e[k % 4u];
}
