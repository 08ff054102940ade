// Decodes a GCLS camera stack per pixel: Gray code with the boundary-bit rule, line-shift
// position by an alias-corrected multi-harmonic phase estimator, validity reasons, and the
// coordinate's standard uncertainty by least-squares error propagation (Guehring).
// The estimator is derived in src/decode.rs (module docs). CPU twin: src/cpu/decode.rs.
//
// Shaped for lavapipe (llvmpipe), where every invocation is one SIMD lane and control flow is
// linearised: both sides of every `if` run under a mask, so early returns save nothing and
// dead code costs its full price, and every storage-buffer access is a per-lane scalar loop
// with a branch per lane, while a texel fetch is a vector gather. Hence: the frames are layers
// of an integer texture array with one texel per 4 pixels (Rgba8Uint / Rgba16Uint) and one
// invocation decodes those 4 pixels, all per-pixel math is vec4 and branch-free (`select`),
// the stripe's boundary bits are picked up in the single pass over the Gray bits instead of
// being re-read, and the stack's structure (coded axes, line shift per axis, inverses, Gray
// bits and shifts per axis) comes in as pipeline-overridable constants so that the paths a
// stack does not use are compiled out and the loops over frames unroll.

// Must be kept in sync with `AxisParams` in src/gpu/decode.rs.
struct AxisParams {
    bits: u32,              // Gray bits
    unit_px: u32,           // projector px per Gray step (= period with line shift)
    stripes: u32,           // projected stripes (codes >= stripes are invalid)
    shifts: u32,            // line-shift frames n (0: Gray only)
    period_px: f32,         // line period p (px)
    line_width_px: f32,     // line width w (px)
    harmonics: u32,         // bit m-1 set when harmonic m (1..3) is used
    beta_harmonic: u32,     // harmonic m2 compared with the first to estimate blur (0: none)
    beta_default: f32,      // blur factor used without m2
    beta_max: f32,          // upper clamp of the blur factor
    gray_frame0: u32,       // frame of gray bit 0; bit b at +b, its inverse at +bits+b
    line_frame0: u32,       // frame of line shift 0; shift k at +k
    // Per harmonic m = 1..3 at [m-1]: (box_m, box_{n-m}/box_m, box_{n+m}/box_m, sign of box_m),
    // box_j = sin(pi j w / p) / (pi j), the line profile's Fourier coefficient before blur.
    box_coef: array<vec4<f32>, 3>,
};

// Must be kept in sync with `DecodeParams` in src/gpu/decode.rs.
struct Params {
    band_pixels: u32,       // pixels in this band
    frame_words: u32,       // texels per frame layer (grid_width x band rows of texels)
    bits_per_sample: u32,   // 8 or 16 (Rgba8Uint or Rgba16Uint frames)
    white: u32,             // frame index of white (frames are uploaded in canonical order)
    black: u32,             // frame index of black
    has_inverse: u32,       // 1 when gray bits have inverse frames
    grid_width: u32,        // invocations per dispatch row
    axes_mask: u32,         // bit a set when axis a (0 columns, 1 rows) is coded
    min_contrast: f32,      // LSB: white - black below this is "no signal"
    saturation: f32,        // LSB: white at or above this is "saturated"
    min_bit_margin: f32,    // LSB: |I - I_ref| below this makes a Gray bit ambiguous
    read_noise_var: f32,    // LSB^2: read noise plus quantization variance
    shot_noise_gain: f32,   // LSB per LSB: shot-noise variance per unit signal
    switch_ratio: f32,      // boundary bit |d| / d_full below which line shift may move the stripe
    consistency_ratio: f32, // boundary bit |d| / d_full below which mid-period pixels are inconsistent
    min_line_ratio: f32,    // first-harmonic amplitude / contrast below which the line is weak
    axis: array<AxisParams, 2>,
    // (cos, sin) of 2 pi k / n for axis a, shift k, at entry 32a + k, two per vec4.
    dft: array<vec4<f32>, 32>,
};


// The stack's structure (the host sets them from the same `DecodeParams` fields).
override AXES_MASK: u32 = 1u;       // params.axes_mask
override LINE_AXES: u32 = 1u;       // bit a set when axis a has line shifts (params.axis[a].shifts > 0)
override HAS_INVERSE: bool = true;  // params.has_inverse == 1
// Gray bits and line shifts of axis 0 and 1 (params.axis[a].bits, .shifts): constant trip
// counts, so the driver unrolls the loops over frames and the binary powering of z^n.
override BITS0: u32 = 8u;
override BITS1: u32 = 8u;
override SHIFTS0: u32 = 8u;
override SHIFTS1: u32 = 8u;

fn axis_bits(a: u32) -> u32 {
    return select(BITS1, BITS0, a == 0u);
}

fn axis_shifts(a: u32) -> u32 {
    return select(SHIFTS1, SHIFTS0, a == 0u);
}

const VALID: u32 = 0u;
const NO_SIGNAL: u32 = 1u;
const SATURATED: u32 = 2u;
const OUT_OF_RANGE: u32 = 3u;
const AMBIGUOUS: u32 = 4u;
const LINE_WEAK: u32 = 5u;
const INCONSISTENT: u32 = 6u;
const NO_STRIPE: u32 = 0xffffffffu;
const TAU: f32 = 6.283185307179586;

@group(0) @binding(0) var<uniform> params: Params;
// The band's frames in canonical order, one layer each (see `sample4`).
@group(0) @binding(1) var frames: texture_2d_array<u32>;
// Planes of `plane_quads()` vec4 (4 pixels each): per coded axis, in axis order, coord,
// sigma and stripe (bit-cast u32).
@group(0) @binding(2) var<storage, read_write> out_planes: array<vec4<u32>>;
// The mask reasons, one byte per pixel (4 per u32, pixel 4q + j in byte j of word q).
@group(0) @binding(3) var<storage, read_write> out_mask: array<u32>;

// Four pixels' complex values.
struct C4 {
    re: vec4<f32>,
    im: vec4<f32>,
};

struct AxisResult {
    coord: vec4<f32>,
    sigma: vec4<f32>,
    stripe: vec4<u32>,
    reason: vec4<u32>,
};

fn nan4() -> vec4<f32> {
    return vec4<f32>(bitcast<f32>(0x7fc00000u));
}

fn plane_quads() -> u32 {
    return (params.band_pixels + 3u) / 4u;
}

fn dft_entry(e: u32) -> vec2<f32> {
    let v = params.dft[e >> 1u];
    if ((e & 1u) == 0u) {
        return v.xy;
    }
    return v.zw;
}

// The 4 pixels of texel `t` of `frame` (pixels 4q .. 4q + 3 of the band, q = t.x + t.y *
// grid_width). Frames are layers of an Rgba8Uint / Rgba16Uint texture array, one texel per 4
// pixels: lavapipe fetches texels with vector gathers, where a storage-buffer load is a
// per-lane scalar loop with a branch per lane.
fn sample4(frame: u32, t: vec2<u32>) -> vec4<f32> {
    return vec4<f32>(textureLoad(frames, t, frame, 0));
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

fn cmul4(a: C4, b: C4) -> C4 {
    return C4(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}

fn conj4(a: C4) -> C4 {
    return C4(a.re, -a.im);
}

fn dot4(a: C4) -> vec4<f32> {
    return a.re * a.re + a.im * a.im;
}

fn wrap(x: vec4<f32>, p: f32) -> vec4<f32> {
    let r = x - floor(x / p) * p;
    return select(r, vec4<f32>(0.0), r >= vec4<f32>(p));
}

// atan2 by octant reduction and the Abramowitz & Stegun 4.4.49 polynomial (|error| < 1e-7 rad
// on [0, 1]); the CPU twin uses the same polynomial, so both sides round alike.
fn fast_atan2(y: vec4<f32>, x: vec4<f32>) -> vec4<f32> {
    let ax = abs(x);
    let ay = abs(y);
    let mx = max(ax, ay);
    let mn = min(ax, ay);
    let t = mn / mx;
    let s = t * t;
    var r = t * (1.0 + s * (-0.3333314528 + s * (0.1999355085 + s * (-0.1420889944 + s * (0.1065626393
        + s * (-0.0752896400 + s * (0.0429096138 + s * (-0.0161657367 + s * 0.0028662257))))))));
    // Branch-free octant fix-up (same arithmetic as the CPU twin).
    let swap = select(vec4<f32>(0.0), vec4<f32>(1.0), ay > ax);
    let neg_x = select(vec4<f32>(0.0), vec4<f32>(1.0), x < vec4<f32>(0.0));
    let neg_y = select(vec4<f32>(0.0), vec4<f32>(1.0), y < vec4<f32>(0.0));
    r = r + swap * (1.5707963267948966 - 2.0 * r);
    r = r + neg_x * (3.141592653589793 - 2.0 * r);
    r = r * (1.0 - 2.0 * neg_y);
    return select(r, vec4<f32>(0.0), mx == vec4<f32>(0.0));
}

// Gray difference of bit b: I_b - I_ref.
fn bit_diff(a: u32, b: u32, t: vec2<u32>, mid: vec4<f32>) -> vec4<f32> {
    let f = params.axis[a].gray_frame0 + b;
    let v = sample4(f, t);
    if (HAS_INVERSE) {
        return v - sample4(f + axis_bits(a), t);
    }
    return v - mid;
}

// Harmonic m's correction of v (px): the residual phase of X_m once the current estimate
// (z^m = exp(-i 2 pi m v / p)) and its alias factor 1 + ra e^{i psi} + rb e^{-i psi} are divided
// out; `sign` is the sign of F_m and `zn` = z^n gives e^{i psi} = conj(zn).
fn harmonic_dv(xm: C4, zm: C4, ra: vec4<f32>, rb: vec4<f32>, sign: f32, zn: C4, m: f32, p: f32) -> vec4<f32> {
    let corr = C4(1.0 + (ra + rb) * zn.re, -(ra - rb) * zn.im);
    let y = cmul4(cmul4(xm, conj4(zm)), conj4(corr));
    return -fast_atan2(y.im * sign, y.re * sign) * p / (TAU * m);
}

// Decodes axis a of pixels 4q .. 4q + 3. Every reason is evaluated and the first that applies
// wins, in the order of the checks of the CPU twin.
fn decode_axis(a: u32, t: vec2<u32>, white: vec4<f32>, black: vec4<f32>) -> AxisResult {
    let bits = axis_bits(a);
    let stripes = params.axis[a].stripes;
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    // Gray bits from the highest down: the binary stripe's bit b is the running XOR, and the
    // differences of its boundary bits (its lowest set bit and its lowest clear bit) are kept.
    var stripe = vec4<u32>(0u);
    var binary = vec4<u32>(0u);
    var weak = vec4<u32>(0u);
    var d_lo = vec4<f32>(0.0);
    var d_hi = vec4<f32>(0.0);
    for (var j = 0u; j < bits; j = j + 1u) {
        let b = bits - 1u - j;
        let d = bit_diff(a, b, t, mid);
        binary = binary ^ select(vec4<u32>(0u), vec4<u32>(1u), d > vec4<f32>(0.0));
        stripe = stripe | (binary << vec4<u32>(b));
        weak = weak | select(vec4<u32>(0u), vec4<u32>(1u << b), abs(d) < vec4<f32>(params.min_bit_margin));
        let one = binary == vec4<u32>(1u);
        d_lo = select(d_lo, abs(d), one);
        d_hi = select(abs(d), d_hi, one);
    }
    let has_lo = stripe > vec4<u32>(0u);
    let has_hi = stripe + 1u < vec4<u32>(stripes);
    let out_of_range = stripe >= vec4<u32>(stripes);
    let unit = f32(params.axis[a].unit_px);
    var res = AxisResult(nan4(), nan4(), stripe, vec4<u32>(VALID));
    if ((LINE_AXES & (1u << a)) == 0u) {
        let ambiguous = weak != vec4<u32>(0u);
        res.reason = select(select(vec4<u32>(VALID), vec4<u32>(AMBIGUOUS), ambiguous), vec4<u32>(OUT_OF_RANGE), out_of_range);
        res.coord = vec4<f32>(stripe) * unit + 0.5 * unit;
        res.sigma = vec4<f32>(unit * 0.28867513);
        return res;
    }
    // Boundary bits are exempt from the ambiguity check (the line shift settles them).
    let exempt = select(vec4<u32>(0u), vec4<u32>(1u) << countTrailingZeros(stripe), has_lo)
        | select(vec4<u32>(0u), vec4<u32>(1u) << countTrailingZeros(stripe + 1u), has_hi);
    let ambiguous = (weak & ~exempt) != vec4<u32>(0u);
    var d_full = contrast;
    if (!HAS_INVERSE) {
        d_full = 0.5 * contrast;
    }

    // Line shift: the mean and the first three DFT bins of the n samples.
    let ax = &params.axis[a];
    let n = axis_shifts(a);
    let fn_ = f32(n);
    let p = (*ax).period_px;
    var sum = vec4<f32>(0.0);
    var x1 = C4(vec4<f32>(0.0), vec4<f32>(0.0));
    var x2 = x1;
    var x3 = x1;
    for (var k = 0u; k < n; k = k + 1u) {
        let v = sample4((*ax).line_frame0 + k, t);
        let cs = dft_entry(32u * a + k);
        let e1 = vec2<f32>(cs.x, -cs.y);
        let e2 = cmul(e1, e1);
        let e3 = cmul(e2, e1);
        sum = sum + v;
        x1 = C4(x1.re + v * e1.x, x1.im + v * e1.y);
        x2 = C4(x2.re + v * e2.x, x2.im + v * e2.y);
        x3 = C4(x3.re + v * e3.x, x3.im + v * e3.y);
    }
    let p1 = dot4(x1);
    let amp1 = sqrt(p1);
    let line_weak = 2.0 * amp1 / fn_ < params.min_line_ratio * contrast;
    let p2 = dot4(x2);
    let p3 = dot4(x3);
    // Blur factor beta: harmonic j is damped by exp(-beta j^2).
    var beta = vec4<f32>((*ax).beta_default);
    let m2 = (*ax).beta_harmonic;
    if (m2 > 0u) {
        var pm = p2;
        if (m2 == 3u) { pm = p3; }
        let ratio = sqrt(max(pm, vec4<f32>(1e-12)) / p1);
        beta = log(abs((*ax).box_coef[m2 - 1u].x) / ((*ax).box_coef[0].x * ratio)) / f32(m2 * m2 - 1u);
        beta = clamp(beta, vec4<f32>(0.0), vec4<f32>((*ax).beta_max));
    }
    // Alias ratios F_{n-m}/F_m = ra0 exp(-beta n (n - 2m)), F_{n+m}/F_m = rb0 exp(-beta n (n + 2m)).
    let c2 = exp(-2.0 * beta * fn_);
    let c1 = exp(-beta * fn_ * (fn_ - 6.0));
    let ra3 = (*ax).box_coef[2].y * c1;
    let ra2 = (*ax).box_coef[1].y * c1 * c2;
    let ra1 = (*ax).box_coef[0].y * c1 * c2 * c2;
    let cb = c1 * c2 * c2 * c2 * c2;
    let rb1 = (*ax).box_coef[0].z * cb;
    let rb2 = (*ax).box_coef[1].z * cb * c2;
    let rb3 = (*ax).box_coef[2].z * cb * c2 * c2;
    // Inverse-variance weights m^2 |X_m|^2 (zero for harmonics not used).
    let w1 = p1;
    var w2 = vec4<f32>(0.0);
    var w3 = vec4<f32>(0.0);
    if (((*ax).harmonics & 2u) != 0u) { w2 = 4.0 * p2; }
    if (((*ax).harmonics & 4u) != 0u) { w3 = 9.0 * p3; }
    let wsum = w1 + w2 + w3;
    // z = exp(-i 2 pi v / p), first from the first harmonic, then refined: each harmonic's
    // residual phase after removing z^m and its alias factor gives a correction of v.
    var z = C4(x1.re / amp1, x1.im / amp1);
    for (var it = 0u; it < 2u; it = it + 1u) {
        let z2 = cmul4(z, z);
        let z3 = cmul4(z2, z);
        // z^n by binary powering.
        var zn = C4(vec4<f32>(1.0), vec4<f32>(0.0));
        var base = z;
        var e = n;
        loop {
            if (e == 0u) { break; }
            if ((e & 1u) == 1u) { zn = cmul4(zn, base); }
            base = cmul4(base, base);
            e = e >> 1u;
        }
        // exp(i psi) = conj(z^n): cos psi = zn.re, sin psi = -zn.im.
        let dv1 = harmonic_dv(x1, z, ra1, rb1, (*ax).box_coef[0].w, zn, 1.0, p);
        let dv2 = harmonic_dv(x2, z2, ra2, rb2, (*ax).box_coef[1].w, zn, 2.0, p);
        let dv3 = harmonic_dv(x3, z3, ra3, rb3, (*ax).box_coef[2].w, zn, 3.0, p);
        let dv = (w1 * dv1 + w2 * dv2 + w3 * dv3) / wsum;
        // Rotate z by -2 pi dv / p (third-order series, then renormalised).
        let th = -TAU * dv / p;
        let rot = C4(1.0 - 0.5 * th * th, th - th * th * th / 6.0);
        z = cmul4(z, rot);
        let len = sqrt(dot4(z));
        z = C4(z.re / len, z.im / len);
    }
    let v = wrap(-fast_atan2(z.im, z.re) * p / TAU, p);
    let u_ls = wrap(v + 0.5 * (*ax).line_width_px, p);

    // Error propagation in closed form: harmonics below Nyquist are orthogonal over the
    // period, so sigma_v^2 = var (n/2) sum_m (w_m/W)^2 (p/(2 pi m))^2 / |X_m|^2.
    let var_s = params.read_noise_var + params.shot_noise_gain * max(sum / fn_, vec4<f32>(0.0));
    let qq = p / TAU;
    var g2 = (w1 / wsum) * (w1 / wsum) * qq * qq / p1;
    g2 = g2 + select(vec4<f32>(0.0), (w2 / wsum) * (w2 / wsum) * (qq * qq / 4.0) / p2, w2 > vec4<f32>(0.0));
    g2 = g2 + select(vec4<f32>(0.0), (w3 / wsum) * (w3 / wsum) * (qq * qq / 9.0) / p3, w3 > vec4<f32>(0.0));
    let var_v = var_s * 0.5 * fn_ * g2;

    // Boundary rule: near the period's wrap the Gray code may be one stripe off; the boundary
    // bit of the neighbouring stripe is then weak, and the line shift decides.
    let quarter = 0.25 * p;
    let first_quarter = u_ls < vec4<f32>(quarter);
    let last_quarter = !first_quarter & (u_ls >= vec4<f32>(p - quarter));
    let up = first_quarter & has_hi & (d_hi < params.switch_ratio * d_full);
    let down = last_quarter & has_lo & (d_lo < params.switch_ratio * d_full);
    let inconsistent = !first_quarter & !last_quarter
        & ((has_lo & (d_lo < params.consistency_ratio * d_full))
            | (has_hi & (d_hi < params.consistency_ratio * d_full)));
    let final_stripe = select(select(stripe, stripe - 1u, down), stripe + 1u, up);

    var reason = select(vec4<u32>(VALID), vec4<u32>(INCONSISTENT), inconsistent);
    reason = select(reason, vec4<u32>(LINE_WEAK), line_weak);
    reason = select(reason, vec4<u32>(AMBIGUOUS), ambiguous);
    reason = select(reason, vec4<u32>(OUT_OF_RANGE), out_of_range);
    let valid = reason == vec4<u32>(VALID);
    res.reason = reason;
    res.stripe = select(stripe, final_stripe, valid);
    res.coord = vec4<f32>(final_stripe) * unit + u_ls;
    res.sigma = sqrt(var_v);
    return res;
}

// Writes axis slot s of quad q, NaN where the reason is not VALID.
fn store_axis(s: u32, q: u32, r: AxisResult, decoded: vec4<bool>) {
    let valid = decoded & (r.reason == vec4<u32>(VALID));
    let plane = plane_quads();
    out_planes[(3u * s) * plane + q] = bitcast<vec4<u32>>(select(nan4(), r.coord, valid));
    out_planes[(3u * s + 1u) * plane + q] = bitcast<vec4<u32>>(select(nan4(), r.sigma, valid));
    out_planes[(3u * s + 2u) * plane + q] = select(vec4<u32>(NO_STRIPE), r.stripe, decoded);
}

fn decode_quad(q: u32, t: vec2<u32>) {
    let white = sample4(params.white, t);
    let black = sample4(params.black, t);
    let contrast = white - black;
    var reason = select(vec4<u32>(VALID), vec4<u32>(SATURATED), white >= vec4<f32>(params.saturation));
    reason = select(reason, vec4<u32>(NO_SIGNAL), contrast < vec4<f32>(params.min_contrast));
    // An axis is decoded where every earlier check passed; its reason is then the pixel's.
    if ((AXES_MASK & 1u) != 0u) {
        let decoded = reason == vec4<u32>(VALID);
        let r = decode_axis(0u, t, white, black);
        reason = select(reason, r.reason, decoded);
        store_axis(0u, q, r, decoded);
    }
    if ((AXES_MASK & 2u) != 0u) {
        let decoded = reason == vec4<u32>(VALID);
        let r = decode_axis(1u, t, white, black);
        reason = select(reason, r.reason, decoded);
        store_axis(AXES_MASK & 1u, q, r, decoded);
    }
    out_mask[q] = reason.x | (reason.y << 8u) | (reason.z << 16u) | (reason.w << 24u);
}

// Each invocation decodes PIXELS_PER_INVOCATION = 4 consecutive pixels (one quad).
const PIXELS_PER_INVOCATION: u32 = 4u;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let q = gid.x + gid.y * params.grid_width;
    if (q >= plane_quads()) {
        return;
    }
    decode_quad(q, gid.xy);
}
