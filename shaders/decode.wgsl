// Decodes a GCLS camera stack per pixel: Gray code with the boundary-bit rule, line-shift
// position by an alias-corrected multi-harmonic phase estimator, validity reasons, and the
// coordinate's standard uncertainty by least-squares error propagation (Guehring).
// One invocation per camera pixel of a band of rows. CPU twin: src/cpu/decode.rs.
// The estimator is derived in src/decode.rs (module docs).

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
    frame_words: u32,       // u32 words per frame in the frames buffer
    bits_per_sample: u32,   // 8 or 16 (packing of the frames buffer)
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
@group(0) @binding(1) var<storage, read> frames: array<u32>;
// Per pixel two vec4: (coord_0, sigma_0, stripe_0, mask) and (coord_1, sigma_1, stripe_1,
// modulation); axis 0 columns, 1 rows; integers bit-cast. One interleaved buffer keeps the
// stores of an invocation together (separate arrays cost lavapipe several times more).
@group(0) @binding(2) var<storage, read_write> out_pixels: array<vec4<f32>>;

struct AxisResult {
    coord: f32,
    sigma: f32,
    stripe: u32,
    reason: u32,
};

fn nan() -> f32 {
    return bitcast<f32>(0x7fc00000u);
}

fn dft_entry(e: u32) -> vec2<f32> {
    let v = params.dft[e >> 1u];
    if ((e & 1u) == 0u) {
        return v.xy;
    }
    return v.zw;
}

fn sample(frame: u32, i: u32) -> f32 {
    if (params.bits_per_sample == 8u) {
        let w = frames[frame * params.frame_words + (i >> 2u)];
        return f32((w >> ((i & 3u) * 8u)) & 0xffu);
    }
    let w = frames[frame * params.frame_words + (i >> 1u)];
    return f32((w >> ((i & 1u) * 16u)) & 0xffffu);
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

fn wrap(x: f32, p: f32) -> f32 {
    let r = x - floor(x / p) * p;
    if (r >= p) {
        return 0.0;
    }
    return r;
}

// atan2 by octant reduction and the Abramowitz & Stegun 4.4.49 polynomial (|error| < 1e-7 rad
// on [0, 1]); the CPU twin uses the same polynomial, so both sides round alike.
fn fast_atan2(y: f32, x: f32) -> f32 {
    let ax = abs(x);
    let ay = abs(y);
    let mx = max(ax, ay);
    let mn = min(ax, ay);
    if (mx == 0.0) {
        return 0.0;
    }
    let t = mn / mx;
    let s = t * t;
    var r = t * (1.0 + s * (-0.3333314528 + s * (0.1999355085 + s * (-0.1420889944 + s * (0.1065626393
        + s * (-0.0752896400 + s * (0.0429096138 + s * (-0.0161657367 + s * 0.0028662257))))))));
    // Branch-free octant fix-up (same arithmetic as the CPU twin).
    let swap = select(0.0, 1.0, ay > ax);
    let neg_x = select(0.0, 1.0, x < 0.0);
    let neg_y = select(0.0, 1.0, y < 0.0);
    r = r + swap * (1.5707963267948966 - 2.0 * r);
    r = r + neg_x * (3.141592653589793 - 2.0 * r);
    return r * (1.0 - 2.0 * neg_y);
}

// Gray difference of bit b: I_b - I_ref.
fn bit_diff(a: u32, b: u32, i: u32, mid: f32) -> f32 {
    let f = params.axis[a].gray_frame0 + b;
    let v = sample(f, i);
    if (params.has_inverse == 1u) {
        return v - sample(f + params.axis[a].bits, i);
    }
    return v - mid;
}

// Harmonic m's correction of v (px): the residual phase of X_m once the current estimate
// (z^m = exp(-i 2 pi m v / p)) and its alias factor 1 + ra e^{i psi} + rb e^{-i psi} are divided
// out; `sign` is the sign of F_m and `zn` = z^n gives e^{i psi} = conj(zn).
fn harmonic_dv(xm: vec2<f32>, zm: vec2<f32>, ra: f32, rb: f32, sign: f32, zn: vec2<f32>, m: f32, p: f32) -> f32 {
    let corr = vec2<f32>(1.0 + (ra + rb) * zn.x, -(ra - rb) * zn.y);
    let y = cmul(cmul(xm, vec2<f32>(zm.x, -zm.y)), vec2<f32>(corr.x, -corr.y)) * sign;
    return -fast_atan2(y.y, y.x) * p / (TAU * m);
}

fn decode_axis(a: u32, i: u32, white: f32, black: f32) -> AxisResult {
    let ax = params.axis[a];
    var res = AxisResult(nan(), nan(), NO_STRIPE, VALID);
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    var gray = 0u;
    var weak = 0u;
    for (var b = 0u; b < ax.bits; b = b + 1u) {
        let d = bit_diff(a, b, i, mid);
        if (d > 0.0) {
            gray = gray | (1u << b);
        }
        if (abs(d) < params.min_bit_margin) {
            weak = weak | (1u << b);
        }
    }
    var stripe = gray;
    var g = gray >> 1u;
    loop {
        if (g == 0u) { break; }
        stripe = stripe ^ g;
        g = g >> 1u;
    }
    res.stripe = stripe;
    if (stripe >= ax.stripes) {
        res.reason = OUT_OF_RANGE;
        return res;
    }
    var d_full = contrast;
    if (params.has_inverse == 0u) {
        d_full = 0.5 * contrast;
    }
    // Boundary bits: the bits that flip at the stripe's lower and upper edges.
    var bl = 99u;
    var bu = 99u;
    var exempt = 0u;
    if (stripe > 0u) { bl = countTrailingZeros(stripe); }
    if (stripe + 1u < ax.stripes) { bu = countTrailingZeros(stripe + 1u); }
    if (ax.shifts > 0u) {
        if (bl != 99u) { exempt = exempt | (1u << bl); }
        if (bu != 99u) { exempt = exempt | (1u << bu); }
    }
    if ((weak & ~exempt) != 0u) {
        res.reason = AMBIGUOUS;
        return res;
    }
    let unit = f32(ax.unit_px);
    if (ax.shifts == 0u) {
        res.coord = f32(stripe) * unit + 0.5 * unit;
        res.sigma = unit * 0.28867513;
        return res;
    }

    // Line shift: the mean and the first three DFT bins of the n samples.
    let n = ax.shifts;
    let fn_ = f32(n);
    let p = ax.period_px;
    var sum = 0.0;
    var x1 = vec2<f32>(0.0);
    var x2 = vec2<f32>(0.0);
    var x3 = vec2<f32>(0.0);
    for (var k = 0u; k < n; k = k + 1u) {
        let v = sample(ax.line_frame0 + k, i);
        let cs = dft_entry(32u * a + k);
        let e1 = vec2<f32>(cs.x, -cs.y);
        let e2 = cmul(e1, e1);
        let e3 = cmul(e2, e1);
        sum = sum + v;
        x1 = x1 + v * e1;
        x2 = x2 + v * e2;
        x3 = x3 + v * e3;
    }
    let p1 = dot(x1, x1);
    let amp1 = sqrt(p1);
    if (2.0 * amp1 / fn_ < params.min_line_ratio * contrast) {
        res.reason = LINE_WEAK;
        return res;
    }
    let p2 = dot(x2, x2);
    let p3 = dot(x3, x3);
    // Blur factor beta: harmonic j is damped by exp(-beta j^2).
    var beta = ax.beta_default;
    if (ax.beta_harmonic > 0u) {
        let m2 = ax.beta_harmonic;
        var pm = p2;
        if (m2 == 3u) { pm = p3; }
        let ratio = sqrt(max(pm, 1e-12) / p1);
        beta = log(abs(ax.box_coef[m2 - 1u].x) / (ax.box_coef[0].x * ratio)) / f32(m2 * m2 - 1u);
        beta = clamp(beta, 0.0, ax.beta_max);
    }
    // Alias ratios F_{n-m}/F_m = ra0 exp(-beta n (n - 2m)), F_{n+m}/F_m = rb0 exp(-beta n (n + 2m)).
    let c2 = exp(-2.0 * beta * fn_);
    let c1 = exp(-beta * fn_ * (fn_ - 6.0));
    let ra3 = ax.box_coef[2].y * c1;
    let ra2 = ax.box_coef[1].y * c1 * c2;
    let ra1 = ax.box_coef[0].y * c1 * c2 * c2;
    let cb = c1 * c2 * c2 * c2 * c2;
    let rb1 = ax.box_coef[0].z * cb;
    let rb2 = ax.box_coef[1].z * cb * c2;
    let rb3 = ax.box_coef[2].z * cb * c2 * c2;
    // Inverse-variance weights m^2 |X_m|^2 (zero for harmonics not used).
    let w1 = p1;
    var w2 = 0.0;
    var w3 = 0.0;
    if ((ax.harmonics & 2u) != 0u) { w2 = 4.0 * p2; }
    if ((ax.harmonics & 4u) != 0u) { w3 = 9.0 * p3; }
    let wsum = w1 + w2 + w3;
    // z = exp(-i 2 pi v / p), first from the first harmonic, then refined: each harmonic's
    // residual phase after removing z^m and its alias factor gives a correction of v.
    var z = x1 / amp1;
    for (var it = 0u; it < 2u; it = it + 1u) {
        let z2 = cmul(z, z);
        let z3 = cmul(z2, z);
        // z^n by binary powering.
        var zn = vec2<f32>(1.0, 0.0);
        var base = z;
        var e = n;
        loop {
            if (e == 0u) { break; }
            if ((e & 1u) == 1u) { zn = cmul(zn, base); }
            base = cmul(base, base);
            e = e >> 1u;
        }
        // exp(i psi) = conj(z^n): cos psi = zn.x, sin psi = -zn.y.
        let dv1 = harmonic_dv(x1, z, ra1, rb1, ax.box_coef[0].w, zn, 1.0, p);
        let dv2 = harmonic_dv(x2, z2, ra2, rb2, ax.box_coef[1].w, zn, 2.0, p);
        let dv3 = harmonic_dv(x3, z3, ra3, rb3, ax.box_coef[2].w, zn, 3.0, p);
        let dv = (w1 * dv1 + w2 * dv2 + w3 * dv3) / wsum;
        // Rotate z by -2 pi dv / p (third-order series, then renormalised).
        let th = -TAU * dv / p;
        let rot = vec2<f32>(1.0 - 0.5 * th * th, th - th * th * th / 6.0);
        z = cmul(z, rot);
        z = z / length(z);
    }
    let v = wrap(-fast_atan2(z.y, z.x) * p / TAU, p);
    let u_ls = wrap(v + 0.5 * ax.line_width_px, p);

    // Error propagation in closed form: harmonics below Nyquist are orthogonal over the
    // period, so sigma_v^2 = var (n/2) sum_m (w_m/W)^2 (p/(2 pi m))^2 / |X_m|^2.
    let var_s = params.read_noise_var + params.shot_noise_gain * max(sum / fn_, 0.0);
    let q = p / TAU;
    var g2 = (w1 / wsum) * (w1 / wsum) * q * q / p1;
    if (w2 > 0.0) { g2 = g2 + (w2 / wsum) * (w2 / wsum) * (q * q / 4.0) / p2; }
    if (w3 > 0.0) { g2 = g2 + (w3 / wsum) * (w3 / wsum) * (q * q / 9.0) / p3; }
    let var_v = var_s * 0.5 * fn_ * g2;

    // Boundary rule: near the period's wrap the Gray code may be one stripe off; the boundary
    // bit of the neighbouring stripe is then weak, and the line shift decides.
    var d_lo = 0.0;
    var d_hi = 0.0;
    if (bl != 99u) { d_lo = abs(bit_diff(a, bl, i, mid)); }
    if (bu != 99u) { d_hi = abs(bit_diff(a, bu, i, mid)); }
    var final_stripe = stripe;
    let quarter = 0.25 * p;
    if (u_ls < quarter) {
        if (bu != 99u && d_hi < params.switch_ratio * d_full) {
            final_stripe = stripe + 1u;
        }
    } else if (u_ls >= p - quarter) {
        if (bl != 99u && d_lo < params.switch_ratio * d_full) {
            final_stripe = stripe - 1u;
        }
    } else {
        let weak_lo = bl != 99u && d_lo < params.consistency_ratio * d_full;
        let weak_hi = bu != 99u && d_hi < params.consistency_ratio * d_full;
        if (weak_lo || weak_hi) {
            res.reason = INCONSISTENT;
            return res;
        }
    }
    res.stripe = final_stripe;
    res.coord = f32(final_stripe) * unit + u_ls;
    res.sigma = sqrt(var_v);
    return res;
}

fn decode_pixel(i: u32) {
    let white = sample(params.white, i);
    let black = sample(params.black, i);
    let contrast = white - black;
    var reason = VALID;
    if (contrast < params.min_contrast) {
        reason = NO_SIGNAL;
    } else if (white >= params.saturation) {
        reason = SATURATED;
    }
    var r0 = AxisResult(nan(), nan(), NO_STRIPE, VALID);
    var r1 = AxisResult(nan(), nan(), NO_STRIPE, VALID);
    if (reason == VALID && (params.axes_mask & 1u) != 0u) {
        r0 = decode_axis(0u, i, white, black);
        reason = r0.reason;
    }
    if (reason == VALID && (params.axes_mask & 2u) != 0u) {
        r1 = decode_axis(1u, i, white, black);
        reason = r1.reason;
    }
    if (r0.reason != VALID) {
        r0.coord = nan();
        r0.sigma = nan();
    }
    if (r1.reason != VALID) {
        r1.coord = nan();
        r1.sigma = nan();
    }
    out_pixels[2u * i] = vec4<f32>(r0.coord, r0.sigma, bitcast<f32>(r0.stripe), bitcast<f32>(reason));
    out_pixels[2u * i + 1u] = vec4<f32>(r1.coord, r1.sigma, bitcast<f32>(r1.stripe), contrast);
}

// Each invocation decodes PIXELS_PER_INVOCATION consecutive pixels: lavapipe's cost per
// invocation is high enough that one pixel each would dominate.
const PIXELS_PER_INVOCATION: u32 = 4u;

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let first = (gid.x + gid.y * params.grid_width) * PIXELS_PER_INVOCATION;
    for (var j = 0u; j < PIXELS_PER_INVOCATION; j = j + 1u) {
        let i = first + j;
        if (i >= params.band_pixels) {
            return;
        }
        decode_pixel(i);
    }
}
