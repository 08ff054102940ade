#ifdef frames16
#import decode_frames16
#else
#import decode_frames8
#endif
// Decodes a GCLS camera stack per pixel: Gray code with the boundary-bit rule, line-shift
// position by an alias-corrected multi-harmonic phase estimator, validity reasons, and the
// coordinate's standard uncertainty by least-squares error propagation (Guehring).
// The estimator is derived in docs/algorithms.md, "Decoding". CPU twin: src/decode/cpu.rs.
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

// Must be kept in sync with `AxisParams` in src/decode/params.rs.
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
    fine_bits: u32,         // projected Gray bits finer than the line period (bits 0..fine_bits)
    mixed_chi2: f32,        // chi^2 of harmonics 2, 3 against 1 above which a pixel is mixed; 0: off
    _pad1: u32,
    _pad2: u32,
    // Per harmonic m = 1..3 at [m-1]: (box_m, box_{n-m}/box_m, box_{n+m}/box_m, sign of box_m),
    // box_j = sin(pi j w / p) / (pi j), the line profile's Fourier coefficient before blur.
    box_coef: array<vec4<f32>, 3>,
};

// Must be kept in sync with `DecodeParams` in src/decode/params.rs.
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
    gray_edge_blur: f32,    // sigma_e (px): edge blur of pure Gray stripes; 0: no refinement
    gray_erfinv_scale: f32, // sqrt(2) sigma_e: x = gray_erfinv_scale erfinv(t)
    gray_inv_blur2: f32,    // 1 / sigma_e^2
    gray_slope2: f32,       // 2 / (pi sigma_e^2): (dt/dx)^2 at the edge
    switch_far_ratio: f32,  // other boundary bit |d| / d_full below which a move is inconsistent
    gray_edge_level: f32,   // no inverses: Gray threshold, fraction e of the contrast above black
    gray_inv_gamma: f32,    // ln(1/2) / ln(e): linearises the boundary bits where e != 0.5
    switch_reach2: f32,     // (blur sigmas)^2 from an edge within which a move is allowed
    axis: array<AxisParams, 2>,
    // (cos, sin) of 2 pi k / n for axis a, shift k, at entry 32a + k, two per vec4.
    dft: array<vec4<f32>, 32>,
};


// The stack's structure (the host sets them from the same `DecodeParams` fields).
override AXES_MASK: u32 = 1u;       // params.axes_mask
override LINE_AXES: u32 = 1u;       // bit a set when axis a has line shifts (params.axis[a].shifts > 0)
override HAS_INVERSE: bool = true;  // params.has_inverse == 1
override GRAY_REFINE: bool = true;  // params.gray_edge_blur > 0: refine pure Gray stripes
// Gray bits and line shifts of axis 0 and 1 (params.axis[a].bits, .shifts): constant trip
// counts, so the driver unrolls the loops over frames and the binary powering of z^n.
override BITS0: u32 = 8u;
override BITS1: u32 = 8u;
override SHIFTS0: u32 = 8u;
override SHIFTS1: u32 = 8u;
// Gray bits of axis 0 and 1 finer than the line period (params.axis[a].fine_bits).
override FINE0: u32 = 0u;
override FINE1: u32 = 0u;

fn axis_bits(a: u32) -> u32 {
    return select(BITS1, BITS0, a == 0u);
}

fn axis_fine(a: u32) -> u32 {
    return select(FINE1, FINE0, a == 0u);
}

fn axis_shifts(a: u32) -> u32 {
    return select(SHIFTS1, SHIFTS0, a == 0u);
}

// Mask reasons; must match `MaskReason` in src/decode/params.rs (checked by tests/shaders.rs).
const VALID: u32 = 0u;
const NO_SIGNAL: u32 = 1u;
const SATURATED: u32 = 2u;
const OUT_OF_RANGE: u32 = 3u;
const AMBIGUOUS: u32 = 4u;
const LINE_WEAK: u32 = 5u;
const INCONSISTENT: u32 = 6u;
const MIXED: u32 = 7u;
const NO_STRIPE: u32 = 0xffffffffu;
// Flags the Gray stripe of an inconsistent axis, left to the host's settling pass.
const UNSETTLED_STRIPE: u32 = 0x40000000u;
const TAU: f32 = 6.283185307179586;
const INV_2PI2: f32 = 0.05066059182116889; // 1 / (2 pi^2): blur sigma^2 = beta p^2 / (2 pi^2)

@group(0) @binding(0) var<uniform> params: Params;
// The band's frames in canonical order, one layer each (see `sample4`): binding 1, `frames`,
// declared by the snippet src/shaders.rs prepends, shaders/shared/decode_frames8.wgsl or
// decode_frames16.wgsl (a storage texture's type names its format).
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
// grid_width). Frames are layers of an Rgba8Uint / Rgba16Uint read-only storage texture
// array, one texel per 4 pixels: lavapipe fetches texels with vector gathers, where a
// storage-buffer load is a per-lane scalar loop with a branch per lane, and a storage
// texture skips the per-lane mip-level arithmetic of a sampled texture's load.
fn sample4(frame: u32, t: vec2<u32>) -> vec4<f32> {
    return vec4<f32>(textureLoad(frames, t, frame));
}

fn cmul(a: vec2<f32>, b: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(a.x * b.x - a.y * b.y, a.x * b.y + a.y * b.x);
}

fn cmul4(a: C4, b: C4) -> C4 {
    return C4(fma(a.re, b.re, -(a.im * b.im)), fma(a.re, b.im, a.im * b.re));
}

// a * conj(b).
fn cmul_conj4(a: C4, b: C4) -> C4 {
    return C4(fma(a.re, b.re, a.im * b.im), fma(a.im, b.re, -(a.re * b.im)));
}

fn dot4(a: C4) -> vec4<f32> {
    return fma(a.re, a.re, a.im * a.im);
}

// x wrapped into [0, p); inv_p = 1 / p.
fn wrap(x: vec4<f32>, p: f32, inv_p: f32) -> vec4<f32> {
    let r = x - floor(x * inv_p) * p;
    return select(r, vec4<f32>(0.0), r >= vec4<f32>(p));
}

// Natural log of positive x by exponent and mantissa: the mantissa is centred on
// [sqrt(1/2), sqrt(2)) and ln(1 + f) = f P(f) with a degree-6 least-squares P (|error| < 5e-7).
// 0 gives about -88, +inf about 89. The CPU twin uses the same polynomial.
fn ln_poly(x: vec4<f32>) -> vec4<f32> {
    let bits = bitcast<vec4<u32>>(x);
    var e = vec4<f32>(vec4<i32>(bits >> vec4<u32>(23u))) - 127.0;
    var m = bitcast<vec4<f32>>((bits & vec4<u32>(0x007fffffu)) | vec4<u32>(0x3f800000u));
    let big = m > vec4<f32>(1.4142135);
    m = select(m, m * 0.5, big);
    e = select(e, e + 1.0, big);
    let f = m - 1.0;
    var q = fma(f, vec4<f32>(0.11931054), vec4<f32>(-0.18680751));
    q = fma(f, q, vec4<f32>(0.20491759));
    q = fma(f, q, vec4<f32>(-0.24908289));
    q = fma(f, q, vec4<f32>(0.33314675));
    q = fma(f, q, vec4<f32>(-0.50001144));
    q = fma(f, q, vec4<f32>(1.000001));
    return fma(e, vec4<f32>(0.6931472), f * q);
}

// e^x: 2^(x log2 e) split into 2^i (exponent bits) and 2^f, f in [0, 1), by a degree-5
// least-squares polynomial (relative error < 2e-7); the exponent is clamped to [-126, 126].
fn exp_poly(x: vec4<f32>) -> vec4<f32> {
    let y = clamp(x * 1.442695, vec4<f32>(-126.0), vec4<f32>(126.0));
    let i = floor(y);
    let f = y - i;
    var q = fma(f, vec4<f32>(0.0018951073), vec4<f32>(0.008946215));
    q = fma(f, q, vec4<f32>(0.055863284));
    q = fma(f, q, vec4<f32>(0.24014077));
    q = fma(f, q, vec4<f32>(0.69315463));
    q = fma(f, q, vec4<f32>(0.9999999));
    return q * bitcast<vec4<f32>>((vec4<i32>(i) + 127) << vec4<u32>(23u));
}

// erfinv(x) for x in [0, 1) (Giles 2010, "Approximating the erfinv function", single
// precision): w = -ln(1 - x^2), erfinv(x) = x P(w - 2.5) for w < 5, else x Q(sqrt(w) - 3). Both
// branches are evaluated and one selected (no branch); ln is `ln_poly`. The CPU twin uses the
// same polynomials.
fn erfinv_poly(x: vec4<f32>) -> vec4<f32> {
    let w = -ln_poly((1.0 - x) * (1.0 + x));
    let a = w - 2.5;
    var p = fma(a, vec4<f32>(2.81022636e-08), vec4<f32>(3.43273939e-07));
    p = fma(a, p, vec4<f32>(-3.5233877e-06));
    p = fma(a, p, vec4<f32>(-4.39150654e-06));
    p = fma(a, p, vec4<f32>(0.00021858087));
    p = fma(a, p, vec4<f32>(-0.00125372503));
    p = fma(a, p, vec4<f32>(-0.00417768164));
    p = fma(a, p, vec4<f32>(0.246640727));
    p = fma(a, p, vec4<f32>(1.50140941));
    let b = sqrt(w) - 3.0;
    var q = fma(b, vec4<f32>(-0.000200214257), vec4<f32>(0.000100950558));
    q = fma(b, q, vec4<f32>(0.00134934322));
    q = fma(b, q, vec4<f32>(-0.00367342844));
    q = fma(b, q, vec4<f32>(0.00573950773));
    q = fma(b, q, vec4<f32>(-0.0076224613));
    q = fma(b, q, vec4<f32>(0.00943887047));
    q = fma(b, q, vec4<f32>(1.00167406));
    q = fma(b, q, vec4<f32>(2.83297682));
    return select(q, p, w < vec4<f32>(5.0)) * x;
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
    var q = fma(s, vec4<f32>(0.0028662257), vec4<f32>(-0.0161657367));
    q = fma(s, q, vec4<f32>(0.0429096138));
    q = fma(s, q, vec4<f32>(-0.0752896400));
    q = fma(s, q, vec4<f32>(0.1065626393));
    q = fma(s, q, vec4<f32>(-0.1420889944));
    q = fma(s, q, vec4<f32>(0.1999355085));
    q = fma(s, q, vec4<f32>(-0.3333314528));
    q = fma(s, q, vec4<f32>(1.0));
    var r = t * q;
    // Branch-free octant fix-up (same arithmetic as the CPU twin).
    r = select(r, 1.5707963267948966 - r, ay > ax);
    r = select(r, 3.141592653589793 - r, x < vec4<f32>(0.0));
    r = select(r, -r, y < vec4<f32>(0.0));
    return select(r, vec4<f32>(0.0), mx == vec4<f32>(0.0));
}

// Gray difference of bit b: I_b - I_ref.
fn bit_diff(a: u32, b: u32, t: vec2<u32>, thr: vec4<f32>) -> vec4<f32> {
    let f = params.axis[a].gray_frame0 + b;
    let v = sample4(f, t);
    if (HAS_INVERSE) {
        return v - sample4(f + axis_bits(a), t);
    }
    return v - thr;
}

// Harmonic m's share of the rotation of z: the sine of the residual phase of X_m once the
// current estimate (z^m = exp(-i 2 pi m v / p)) and its alias factor
// 1 + ra e^{i psi} + rb e^{-i psi} are divided out; `zn` = z^n gives e^{i psi} = conj(zn).
// The sign of F_m is applied by the caller.
fn harmonic_sin(xm: C4, zm: C4, ra: vec4<f32>, rb: vec4<f32>, zn: C4) -> vec4<f32> {
    let corr = C4(fma(ra + rb, zn.re, vec4<f32>(1.0)), -((ra - rb) * zn.im));
    let y = cmul_conj4(cmul_conj4(xm, zm), corr);
    return y.im * inverseSqrt(max(dot4(y), vec4<f32>(1e-30)));
}

// The Gray code of axis a: the stripe, its weak bits and the differences of its boundary
// bits (its lowest set bit and its lowest clear bit).
struct Gray {
    stripe: vec4<u32>,
    weak: vec4<u32>,
    d_lo: vec4<f32>,
    d_hi: vec4<f32>,
};

// Gray bits from the highest down: the binary stripe's bit b is the running XOR. Only the
// bits above the FINE ones finer than the line period: they are the Gray code of the period.
fn gray(a: u32, t: vec2<u32>, thr: vec4<f32>, contrast: vec4<f32>) -> Gray {
    let bits = axis_bits(a);
    let fine = axis_fine(a);
    var g = Gray(vec4<u32>(0u), vec4<u32>(0u), vec4<f32>(0.0), vec4<f32>(0.0));
    var binary = vec4<u32>(0u);
    for (var j = 0u; j < bits - fine; j = j + 1u) {
        let b = bits - 1u - j;
        let d = bit_diff(a, b, t, thr);
        binary = binary ^ select(vec4<u32>(0u), vec4<u32>(1u), d > vec4<f32>(0.0));
        let s = b - fine;
        g.stripe = g.stripe | (binary << vec4<u32>(s));
        g.weak = g.weak | select(vec4<u32>(0u), vec4<u32>(1u << s), abs(d) < vec4<f32>(params.min_bit_margin));
        let one = binary == vec4<u32>(1u);
        g.d_lo = select(g.d_lo, d, one);
        g.d_hi = select(d, g.d_hi, one);
    }
    if (params.gray_edge_level != 0.5) {
        g.d_lo = linear_diff(g.d_lo, contrast);
        g.d_hi = linear_diff(g.d_hi, contrast);
    } else {
        g.d_lo = abs(g.d_lo);
        g.d_hi = abs(g.d_hi);
    }
    return g;
}

// A boundary bit's difference d = I - thr without inverses, where the edge level e is not 0.5:
// the level (I - black) / contrast = d / contrast + e linearised by the inverse power law that
// puts the edge at e, its distance from 0.5, times the contrast: |d| on the scale of a linear
// projector's (src/decode/mod.rs, "Gray edge level").
fn linear_diff(d: vec4<f32>, contrast: vec4<f32>) -> vec4<f32> {
    let v = max(d / contrast + params.gray_edge_level, vec4<f32>(1e-6));
    let lin = exp_poly(ln_poly(v) * params.gray_inv_gamma);
    return abs(lin - 0.5) * contrast;
}

// The Gray bits finer than the line period: the full-resolution stripe, the running XOR
// continued below the period's raw `stripe`, and whether any of these bits is weak.
struct FineGray {
    stripe: vec4<u32>,
    weak: vec4<bool>,
};

fn fine_gray(a: u32, t: vec2<u32>, thr: vec4<f32>, stripe: vec4<u32>) -> FineGray {
    let fine = axis_fine(a);
    var binary = stripe & vec4<u32>(1u);
    var sf = stripe;
    var weak = vec4<bool>(false);
    for (var j = 0u; j < fine; j = j + 1u) {
        let b = fine - 1u - j;
        let d = bit_diff(a, b, t, thr);
        binary = binary ^ select(vec4<u32>(0u), vec4<u32>(1u), d > vec4<f32>(0.0));
        sf = (sf << vec4<u32>(1u)) | binary;
        weak = weak | (abs(d) < vec4<f32>(params.min_bit_margin));
    }
    return FineGray(sf, weak);
}

// The position inside a pure Gray stripe (no line shift) from its two boundary bits; see
// src/decode/mod.rs, "Pure Gray code". Across an edge a boundary bit's strength t = |d| / d_full
// follows erf(x / (sqrt(2) sigma_e)) at distance x into the stripe, so
// x = sqrt(2) sigma_e erfinv(t) (t clamped to [0, 1 - 1e-6], x capped at the unit). The lower
// edge, the upper edge and the stripe centre are averaged with inverse-variance weights, and
// sigma^2 = 1 / (sum of the weights), at most unit^2 / 12.
struct Refined {
    coord: vec4<f32>,
    sigma: vec4<f32>,
};

// One edge: the distance x (px, uncapped) of the pixel from it and the inverse variance of x,
// the linearised (dt/dx)^2 / var_t with (dt/dx)^2 = (2 / (pi sigma_e^2)) exp(-x^2 / sigma_e^2)
// and var_t = (var_d + t^2 var_full) / d_full^2. Near saturation (t -> 1, far from the edge)
// the weight vanishes, so the stripe centre takes over.
struct Edge {
    x: vec4<f32>,
    w: vec4<f32>,
};

fn gray_edge(d: vec4<f32>, inv_full: vec4<f32>, var_d: vec4<f32>, var_full: vec4<f32>) -> Edge {
    let t = clamp(d * inv_full, vec4<f32>(0.0), vec4<f32>(0.999999));
    let var_t = fma(t * t, var_full, var_d) * (inv_full * inv_full);
    let x = erfinv_poly(t) * params.gray_erfinv_scale;
    return Edge(x, params.gray_slope2 * exp_poly(-(x * x) * params.gray_inv_blur2) / var_t);
}

fn gray_refine(g: Gray, stripes: u32, unit: f32, d_full: vec4<f32>, var_s: vec4<f32>) -> Refined {
    // With inverses d = I - I_inv and d_full = white - black (two samples each); without,
    // d = I - (white + black) / 2 and d_full = (white - black) / 2.
    var var_d = 2.0 * var_s;
    var var_full = 2.0 * var_s;
    if (!HAS_INVERSE) {
        var_d = 1.5 * var_s;
        var_full = 0.5 * var_s;
    }
    let inv_full = 1.0 / max(d_full, vec4<f32>(1e-6));
    let lo = gray_edge(g.d_lo, inv_full, var_d, var_full);
    let hi = gray_edge(g.d_hi, inv_full, var_d, var_full);
    // Zero weight where the stripe has no such edge (the first and the last stripe).
    let w_lo = select(vec4<f32>(0.0), lo.w, g.stripe > vec4<u32>(0u));
    let w_hi = select(vec4<f32>(0.0), hi.w, (g.stripe + 1u) < vec4<u32>(stripes));
    // The centre: a uniform prior over the stripe, variance unit^2 / 12.
    let w_c = 12.0 / (unit * unit);
    let inv_w = 1.0 / (w_lo + w_hi + w_c);
    let x_lo = min(lo.x, vec4<f32>(unit));
    let x_hi = min(hi.x, vec4<f32>(unit));
    let r = fma(w_lo, x_lo, fma(w_hi, unit - x_hi, vec4<f32>(0.5 * unit * w_c))) * inv_w;
    return Refined(
        fma(vec4<f32>(g.stripe), vec4<f32>(unit), clamp(r, vec4<f32>(0.0), vec4<f32>(unit))),
        min(sqrt(inv_w), vec4<f32>(unit * 0.28867513)));
}

// Decodes axis a of pixels 4q .. 4q + 3. Every reason is evaluated and the first that applies
// wins, in the order of the checks of the CPU twin. The line shift is estimated before the
// Gray code is read, so that the estimator's state and the Gray code's are not live together.
fn decode_axis(a: u32, t: vec2<u32>, white: vec4<f32>, black: vec4<f32>) -> AxisResult {
    let stripes = params.axis[a].stripes;
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    // Without inverses a Gray bit is read against black + e (white - black) ("Gray edge level").
    let thr = fma(vec4<f32>(params.gray_edge_level), contrast, black);
    let unit = f32(params.axis[a].unit_px);
    if ((LINE_AXES & (1u << a)) == 0u) {
        let g = gray(a, t, thr, contrast);
        let out_of_range = g.stripe >= vec4<u32>(stripes);
        // The stripe's two boundary bits are exempt from the ambiguity check (src/decode/mod.rs,
        // "Pure Gray code"): a weak one places the pixel at the edge both readings share.
        let next = g.stripe + 1u;
        let exempt = select(vec4<u32>(0u), g.stripe & (vec4<u32>(0u) - g.stripe), g.stripe > vec4<u32>(0u))
            | select(vec4<u32>(0u), next & (vec4<u32>(0u) - next), next < vec4<u32>(stripes));
        let ambiguous = (g.weak & ~exempt) != vec4<u32>(0u);
        // The stripe centre, or (GRAY_REFINE) the position from the boundary bits.
        var coord = fma(vec4<f32>(g.stripe), vec4<f32>(unit), vec4<f32>(0.5 * unit));
        var sigma = vec4<f32>(unit * 0.28867513);
        if (GRAY_REFINE) {
            var d_full = contrast;
            if (!HAS_INVERSE) {
                d_full = 0.5 * contrast;
            }
            let var_s = fma(max(mid, vec4<f32>(0.0)), vec4<f32>(params.shot_noise_gain), vec4<f32>(params.read_noise_var));
            let r = gray_refine(g, stripes, unit, d_full, var_s);
            coord = r.coord;
            sigma = r.sigma;
        }
        return AxisResult(
            coord,
            sigma,
            g.stripe,
            select(select(vec4<u32>(VALID), vec4<u32>(AMBIGUOUS), ambiguous), vec4<u32>(OUT_OF_RANGE), out_of_range));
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
    if ((n & 1u) == 0u) {
        // e_m(k + n/2) = (-1)^m e_m(k): odd harmonics see v_k - v_{k+n/2}, even ones the sum.
        let h = n / 2u;
        for (var k = 0u; k < h; k = k + 1u) {
            let va = sample4((*ax).line_frame0 + k, t);
            let vb = sample4((*ax).line_frame0 + k + h, t);
            let cs = dft_entry(32u * a + k);
            let e1 = vec2<f32>(cs.x, -cs.y);
            let e2 = cmul(e1, e1);
            let e3 = cmul(e2, e1);
            let d = va - vb;
            let sm = va + vb;
            sum = sum + sm;
            x1 = C4(fma(d, vec4<f32>(e1.x), x1.re), fma(d, vec4<f32>(e1.y), x1.im));
            x2 = C4(fma(sm, vec4<f32>(e2.x), x2.re), fma(sm, vec4<f32>(e2.y), x2.im));
            x3 = C4(fma(d, vec4<f32>(e3.x), x3.re), fma(d, vec4<f32>(e3.y), x3.im));
        }
    } else {
        for (var k = 0u; k < n; k = k + 1u) {
            let v = sample4((*ax).line_frame0 + k, t);
            let cs = dft_entry(32u * a + k);
            let e1 = vec2<f32>(cs.x, -cs.y);
            let e2 = cmul(e1, e1);
            let e3 = cmul(e2, e1);
            sum = sum + v;
            x1 = C4(fma(v, vec4<f32>(e1.x), x1.re), fma(v, vec4<f32>(e1.y), x1.im));
            x2 = C4(fma(v, vec4<f32>(e2.x), x2.re), fma(v, vec4<f32>(e2.y), x2.im));
            x3 = C4(fma(v, vec4<f32>(e3.x), x3.re), fma(v, vec4<f32>(e3.y), x3.im));
        }
    }
    let p1 = dot4(x1);
    let p2 = dot4(x2);
    let p3 = dot4(x3);
    // 2 |X_1| / n < ratio * contrast, squared (contrast >= 0 where it matters).
    let lim = params.min_line_ratio * contrast;
    let line_weak = (4.0 / (fn_ * fn_)) * p1 < lim * lim;
    // Blur factor beta: harmonic j is damped by exp(-beta j^2), so
    // beta = ln(|F_m2| |X_1| / (F_1 |X_m2|)) / (m2^2 - 1).
    var beta = vec4<f32>((*ax).beta_default);
    let m2 = (*ax).beta_harmonic;
    if (m2 > 0u) {
        var pm = p2;
        if (m2 == 3u) { pm = p3; }
        let bm = (*ax).box_coef[m2 - 1u].x / (*ax).box_coef[0].x;
        let q = (bm * bm) * p1 / max(pm, vec4<f32>(1e-12));
        beta = ln_poly(q) * (0.5 / f32(m2 * m2 - 1u));
        beta = clamp(beta, vec4<f32>(0.0), vec4<f32>((*ax).beta_max));
    }
    // Alias ratios F_{n-m}/F_m = ra0 exp(-beta n (n - 2m)), F_{n+m}/F_m = rb0 exp(-beta n (n + 2m)).
    let c2 = exp_poly(beta * (-2.0 * fn_));
    let c1 = exp_poly(beta * (-fn_ * (fn_ - 6.0)));
    let c22 = c2 * c2;
    let ra3 = (*ax).box_coef[2].y * c1;
    let ra2 = (*ax).box_coef[1].y * c1 * c2;
    let ra1 = (*ax).box_coef[0].y * c1 * c22;
    let cb = c1 * c22 * c22;
    let rb1 = (*ax).box_coef[0].z * cb;
    let rb2 = (*ax).box_coef[1].z * cb * c2;
    let rb3 = (*ax).box_coef[2].z * cb * c22;
    // Inverse-variance weights w_m = m^2 |X_m|^2 (zero for harmonics not used); harmonic m
    // turns z by k_m sin(phi_m), k_m = sign(F_m) w_m / (m W): the weighted mean of the
    // harmonics' corrections of v, with sin(phi) for the small residual phase phi.
    var w2 = vec4<f32>(0.0);
    var w3 = vec4<f32>(0.0);
    if (((*ax).harmonics & 2u) != 0u) { w2 = 4.0 * p2; }
    if (((*ax).harmonics & 4u) != 0u) { w3 = 9.0 * p3; }
    let inv_w = 1.0 / (p1 + w2 + w3);
    let k1 = ((*ax).box_coef[0].w * p1) * inv_w;
    let k2 = (0.5 * (*ax).box_coef[1].w * w2) * inv_w;
    let k3 = ((*ax).box_coef[2].w / 3.0 * w3) * inv_w;
    // z = exp(-i 2 pi v / p), first from the first harmonic, then refined once.
    let inv_amp1 = inverseSqrt(p1);
    var z = C4(x1.re * inv_amp1, x1.im * inv_amp1);
    var s2o = vec4<f32>(0.0);
    var s3o = vec4<f32>(0.0);
    for (var it = 0u; it < 1u; it = it + 1u) {
        let z2 = cmul4(z, z);
        let z3 = cmul4(z2, z);
        // z^n by binary powering from the top bit.
        var zn = z;
        let top = 31u - countLeadingZeros(n);
        for (var bit = top; bit > 0u; bit = bit - 1u) {
            zn = cmul4(zn, zn);
            if (((n >> (bit - 1u)) & 1u) == 1u) { zn = cmul4(zn, z); }
        }
        let s1 = harmonic_sin(x1, z, ra1, rb1, zn);
        let s2 = harmonic_sin(x2, z2, ra2, rb2, zn);
        let s3 = harmonic_sin(x3, z3, ra3, rb3, zn);
        s2o = s2;
        s3o = s3;
        // Rotate z by th (third-order series), then back onto the unit circle (one Newton step).
        let th = fma(k1, s1, fma(k2, s2, k3 * s3));
        let th2 = th * th;
        let rot = C4(fma(th2, vec4<f32>(-0.5), vec4<f32>(1.0)), th * fma(th2, vec4<f32>(-1.0 / 6.0), vec4<f32>(1.0)));
        z = cmul4(z, rot);
        let g = fma(dot4(z), vec4<f32>(-0.5), vec4<f32>(1.5));
        z = C4(z.re * g, z.im * g);
    }
    let inv_p = 1.0 / p;
    let v = wrap(fast_atan2(z.im, z.re) * (-p / TAU), p, inv_p);
    let u_ls = wrap(v + 0.5 * (*ax).line_width_px, p, inv_p);

    // Error propagation in closed form: harmonics below Nyquist are orthogonal over the
    // period, so sigma_v^2 = var (n/2) sum_m (w_m/W)^2 (p/(2 pi m))^2 / |X_m|^2, which with
    // w_m = m^2 |X_m|^2 is var (n/2) (p/(2 pi))^2 / W.
    let var_s = fma(max(sum * (1.0 / fn_), vec4<f32>(0.0)), vec4<f32>(params.shot_noise_gain), vec4<f32>(params.read_noise_var));
    let qq = p / TAU;
    let var_v = var_s * inv_w * (0.5 * fn_ * qq * qq);
    // Mixed pixels (src/decode/mod.rs, "Mixed pixels"): the residual phases of harmonics 2 and 3
    // against the first, in units of their noise, var (n/2) (1/|X_m|^2 + m^2/|X_1|^2).
    var mixed = vec4<bool>(false);
    if ((*ax).mixed_chi2 > 0.0) {
        let c = var_s * (0.5 * fn_);
        var q = vec4<f32>(0.0);
        if (((*ax).harmonics & 2u) != 0u) {
            q = s2o * s2o * p1 * p2 / max(c * fma(vec4<f32>(4.0), p2, p1), vec4<f32>(1e-30));
        }
        if (((*ax).harmonics & 4u) != 0u) {
            q = q + s3o * s3o * p1 * p3 / max(c * fma(vec4<f32>(9.0), p3, p1), vec4<f32>(1e-30));
        }
        mixed = q > vec4<f32>((*ax).mixed_chi2);
    }

    let g = gray(a, t, thr, contrast);
    let stripe = g.stripe;
    let has_lo = stripe > vec4<u32>(0u);
    let next = stripe + 1u;
    let has_hi = next < vec4<u32>(stripes);
    let out_of_range = stripe >= vec4<u32>(stripes);
    // Boundary bits are exempt from the ambiguity check (the line shift settles them).
    // (The lowest set bit of the stripe and of stripe + 1: x & (0 - x).)
    let exempt = select(vec4<u32>(0u), stripe & (vec4<u32>(0u) - stripe), has_lo)
        | select(vec4<u32>(0u), next & (vec4<u32>(0u) - next), has_hi);
    let ambiguous = (g.weak & ~exempt) != vec4<u32>(0u);
    var d_full = contrast;
    if (!HAS_INVERSE) {
        d_full = 0.5 * contrast;
    }
    let d_lo = g.d_lo;
    let d_hi = g.d_hi;

    // Boundary rule: near the period's wrap the Gray code may be one stripe off; the boundary
    // bit of the neighbouring stripe is then weak, and the line shift decides.
    let quarter = 0.25 * p;
    let first_quarter = u_ls < vec4<f32>(quarter);
    let last_quarter = !first_quarter & (u_ls >= vec4<f32>(p - quarter));
    let up_weak = first_quarter & has_hi & (d_hi < params.switch_ratio * d_full);
    let down_weak = last_quarter & has_lo & (d_lo < params.switch_ratio * d_full);
    // A move needs the pixel within reach of the edge, switch_reach blur sigmas (sigma^2 =
    // beta p^2 / 2 pi^2, at least a pixel's 1/12), and the stripe's other boundary bit strong
    // (src/decode/mod.rs, "Stripe boundaries").
    let reach2 = max(beta * (p * p * INV_2PI2), vec4<f32>(1.0 / 12.0))
        * params.switch_reach2;
    let to_hi = vec4<f32>(p) - u_ls;
    let up = up_weak & (u_ls * u_ls < reach2);
    let down = down_weak & (to_hi * to_hi < reach2);
    let far = params.switch_far_ratio * d_full;
    let washed = (up & has_lo & (d_lo < far)) | (down & has_hi & (d_hi < far))
        | (up_weak & !up) | (down_weak & !down);
    let inconsistent = washed | (!first_quarter & !last_quarter
        & ((has_lo & (d_lo < params.consistency_ratio * d_full))
            | (has_hi & (d_hi < params.consistency_ratio * d_full))));
    let final_stripe = select(select(stripe, stripe - 1u, down), next, up);
    let coord = fma(vec4<f32>(final_stripe), vec4<f32>(unit), u_ls);
    var inconsistent_any = inconsistent;
    if (axis_fine(a) > 0u) {
        // Gray bits finer than the period (src/decode/mod.rs, "Finer Gray bits"): where all of
        // them are strong, the full-resolution stripe must hold the coordinate within one stripe.
        let fg = fine_gray(a, t, thr, stripe);
        let fu = unit / f32(1u << axis_fine(a));
        let lo = vec4<f32>(fg.stripe) * fu;
        let off = max(lo - coord, coord - (lo + fu));
        inconsistent_any = inconsistent_any | (!fg.weak & (off > vec4<f32>(fu)));
    }

    // A mixed pixel is not left to be settled (src/decode/settle.rs): mixed outranks inconsistent.
    var reason = select(vec4<u32>(VALID), vec4<u32>(INCONSISTENT), inconsistent_any);
    reason = select(reason, vec4<u32>(MIXED), mixed);
    reason = select(reason, vec4<u32>(LINE_WEAK), line_weak);
    reason = select(reason, vec4<u32>(AMBIGUOUS), ambiguous);
    reason = select(reason, vec4<u32>(OUT_OF_RANGE), out_of_range);
    let valid = reason == vec4<u32>(VALID);
    // Inconsistent: the Gray stripe, flagged, and its coordinate, for the settling pass.
    let unsettled = reason == vec4<u32>(INCONSISTENT);
    return AxisResult(
        select(coord, fma(vec4<f32>(stripe), vec4<f32>(unit), u_ls), unsettled),
        sqrt(var_v),
        select(select(stripe, final_stripe, valid), stripe | vec4<u32>(UNSETTLED_STRIPE), unsettled),
        reason);
}

// Writes axis slot s of quad q, NaN where the axis is neither valid nor inconsistent.
fn store_axis(s: u32, q: u32, r: AxisResult, decoded: vec4<bool>) {
    let kept = decoded & ((r.reason == vec4<u32>(VALID)) | (r.reason == vec4<u32>(INCONSISTENT)));
    let plane = plane_quads();
    out_planes[(3u * s) * plane + q] = bitcast<vec4<u32>>(select(nan4(), r.coord, kept));
    out_planes[(3u * s + 1u) * plane + q] = bitcast<vec4<u32>>(select(nan4(), r.sigma, kept));
    out_planes[(3u * s + 2u) * plane + q] = select(vec4<u32>(NO_STRIPE), r.stripe, decoded);
}

fn decode_quad(q: u32, t: vec2<u32>) {
    let white = sample4(params.white, t);
    let black = sample4(params.black, t);
    let contrast = white - black;
    var reason = select(vec4<u32>(VALID), vec4<u32>(SATURATED), white >= vec4<f32>(params.saturation));
    reason = select(reason, vec4<u32>(NO_SIGNAL), contrast < vec4<f32>(params.min_contrast));
    // An axis is decoded where every earlier one is valid or inconsistent (left to be settled);
    // its reason then replaces the pixel's unless it is valid.
    if ((AXES_MASK & 1u) != 0u) {
        let decoded = (reason == vec4<u32>(VALID)) | (reason == vec4<u32>(INCONSISTENT));
        let r = decode_axis(0u, t, white, black);
        reason = select(reason, r.reason, decoded & (r.reason != vec4<u32>(VALID)));
        store_axis(0u, q, r, decoded);
    }
    if ((AXES_MASK & 2u) != 0u) {
        let decoded = (reason == vec4<u32>(VALID)) | (reason == vec4<u32>(INCONSISTENT));
        let r = decode_axis(1u, t, white, black);
        reason = select(reason, r.reason, decoded & (r.reason != vec4<u32>(VALID)));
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
