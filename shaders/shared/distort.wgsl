// `#import distort` (shaders/raycast.wgsl, shaders/interreflect.wgsl, shaders/plan.wgsl):
// Brown–Conrady lens distortion of normalised image coordinates; CPU twin
// `DeviceParams::distort` in src/synth/params.rs. A kernel that imports it declares `Device`
// with `dist0` (k1, k2, k3, p1) and `dist1` (p2, ...).

fn distort(d: Device, p: vec2<f32>) -> vec2<f32> {
    let x = p.x;
    let y = p.y;
    let r2 = x * x + y * y;
    let radial = 1.0 + r2 * (d.dist0.x + r2 * (d.dist0.y + r2 * d.dist0.z));
    let p1 = d.dist0.w;
    let p2 = d.dist1.x;
    let xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
    let yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
    return vec2<f32>(xd, yd);
}
