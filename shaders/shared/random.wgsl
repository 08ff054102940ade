// Shared by shaders/sensor.wgsl and shaders/interreflect.wgsl (`#import random`):
// the PCG hash, a uniform number in (0, 1) from its top bits, and (cos θ, sin θ) of a hashed
// angle, the operations of their CPU twins.

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Uniform in (0, 1] from the top 24 bits.
fn unit(h: u32) -> f32 {
    return (f32(h >> 8u) + 0.5) * (1.0 / 16777216.0);
}

// (cos θ, sin θ), θ = q·π/2 + φ: quadrant q from the top two bits of h, φ uniform in
// (−π/4, π/4) from the next 22; Taylor series of cos φ and sin φ, then the quadrant's swap
// and signs. Same operations as `cos_sin_quadrant` in the CPU twin.
fn cos_sin_quadrant(h: u32) -> vec2<f32> {
    let q = h >> 30u;
    let f = (f32((h >> 8u) & 0x003fffffu) + 0.5) * (1.0 / 4194304.0);
    let phi = f * 1.5707964 - 0.7853982;
    let z = phi * phi;
    let s = phi
        * (1.0 + z * (-0.16666667 + z * (0.008333334 + z * (-0.0001984127 + z * 2.7557319e-06))));
    let c = 1.0 + z * (-0.5 + z * (0.041666668 + z * (-0.0013888889 + z * 2.4801588e-05)));
    let swap = (q & 1u) == 1u;
    let cs = select(vec2<f32>(c, s), vec2<f32>(s, c), swap);
    let neg_c = ((q + 1u) >> 1u) & 1u;
    let neg_s = q >> 1u;
    return bitcast<vec2<f32>>(bitcast<vec2<u32>>(cs) ^ (vec2<u32>(neg_c, neg_s) << vec2<u32>(31u)));
}
