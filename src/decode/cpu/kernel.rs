// The per-pixel math of the CPU twin of shaders/decode.wgsl, line for line with the shader.
// This file is `include!`d by src/decode/cpu/mod.rs into two modules, each with its own lane types
// `F` (L x f32, the shader's `vec4<f32>`), `U` (L x u32) and `B` (L x bool masks) and
// `select`: a portable one (arrays) and an AVX2 + FMA one (`__m256`). Every function here is
// `#[inline(always)]` so that it lands in the one entry point of its module, which carries the
// module's target features.

#[inline(always)]
fn cmul4(a: C, b: C) -> C {
    C {
        re: a.re.mul_add(b.re, -(a.im * b.im)),
        im: a.re.mul_add(b.im, a.im * b.re),
    }
}

/// `a * conj(b)`.
#[inline(always)]
fn cmul_conj4(a: C, b: C) -> C {
    C {
        re: a.re.mul_add(b.re, a.im * b.im),
        im: a.im.mul_add(b.re, -(a.re * b.im)),
    }
}

/// `x + v·(re + i im)`: one DFT term, fused as the shader's `fma`.
#[inline(always)]
fn dft_add(x: C, v: F, re: f32, im: f32) -> C {
    C {
        re: v.mul_add(F::splat(re), x.re),
        im: v.mul_add(F::splat(im), x.im),
    }
}

#[inline(always)]
fn dot4(a: C) -> F {
    a.re.mul_add(a.re, a.im * a.im)
}

/// `x` wrapped into [0, p); `inv_p` = 1 / p.
#[inline(always)]
fn wrap(x: F, p: f32, inv_p: f32) -> F {
    let r = x - (x * inv_p).floor() * p;
    select(r, F::splat(0.0), r.ge(F::splat(p)))
}

/// Same polynomial as the shader's `fast_atan2`, per lane.
#[expect(
    clippy::excessive_precision,
    reason = "coefficients as published (Abramowitz & Stegun 4.4.49), as in the shader"
)]
#[inline(always)]
fn fast_atan2(y: F, x: F) -> F {
    let ax = x.abs();
    let ay = y.abs();
    let mx = ax.max(ay);
    let mn = ax.min(ay);
    let t = mn / mx;
    let s = t * t;
    let mut q = s.mul_add(F::splat(0.002_866_225_7), F::splat(-0.016_165_737));
    q = s.mul_add(q, F::splat(0.042_909_614));
    q = s.mul_add(q, F::splat(-0.075_289_64));
    q = s.mul_add(q, F::splat(0.106_562_64));
    q = s.mul_add(q, F::splat(-0.142_088_99));
    q = s.mul_add(q, F::splat(0.199_935_51));
    q = s.mul_add(q, F::splat(-0.333_331_45));
    q = s.mul_add(q, F::splat(1.0));
    let mut r = t * q;
    // Branch-free octant fix-up (same arithmetic as the shader).
    let zero = F::splat(0.0);
    r = select(r, std::f32::consts::FRAC_PI_2 - r, ay.gt(ax));
    r = select(r, std::f32::consts::PI - r, x.lt(zero));
    r = select(r, -r, y.lt(zero));
    select(r, zero, mx.eq(zero))
}

/// Natural log of positive `x` by exponent and mantissa (the shader's `ln_poly`): the mantissa
/// is centred on [sqrt(1/2), sqrt(2)) and ln(1 + f) = f P(f) with a degree-6 least-squares P
/// (|error| < 5e-7). 0 gives about -88, +inf about 89.
#[expect(
    clippy::excessive_precision,
    reason = "fitted f32 coefficients, as in the shader"
)]
#[inline(always)]
fn ln_poly(x: F) -> F {
    let bits = x.to_bits();
    let mut e = F::from_u(bits.shr(23)) - 127.0;
    let mut m = F::from_bits((bits & U::splat(0x007f_ffff)) | U::splat(0x3f80_0000));
    let big = m.gt(F::splat(std::f32::consts::SQRT_2));
    m = select(m, m * 0.5, big);
    e = select(e, e + 1.0, big);
    let f = m - 1.0;
    let mut q = f.mul_add(F::splat(0.119_310_54), F::splat(-0.186_807_51));
    q = f.mul_add(q, F::splat(0.204_917_59));
    q = f.mul_add(q, F::splat(-0.249_082_89));
    q = f.mul_add(q, F::splat(0.333_146_75));
    q = f.mul_add(q, F::splat(-0.500_011_44));
    q = f.mul_add(q, F::splat(1.000_001));
    e.mul_add(F::splat(std::f32::consts::LN_2), f * q)
}

/// e^x (the shader's `exp_poly`): 2^(x log2 e) split into 2^i (exponent bits) and 2^f, f in
/// [0, 1), by a degree-5 least-squares polynomial (relative error < 2e-7); the exponent is
/// clamped to [-126, 126].
#[inline(always)]
fn exp_poly(x: F) -> F {
    let y = (x * std::f32::consts::LOG2_E).clamp(-126.0, 126.0);
    let i = y.floor();
    let f = y - i;
    let mut q = f.mul_add(F::splat(0.001_895_107_3), F::splat(0.008_946_215));
    q = f.mul_add(q, F::splat(0.055_863_284));
    q = f.mul_add(q, F::splat(0.240_140_77));
    q = f.mul_add(q, F::splat(0.693_154_63));
    q = f.mul_add(q, F::splat(0.999_999_9));
    q * F::from_bits((i.to_i() + U::splat(127)).shl(23))
}

/// erfinv(x) for x in [0, 1) (the shader's `erfinv_poly`; Giles 2010, "Approximating the erfinv
/// function", single precision): w = -ln(1 - x²), erfinv(x) = x P(w - 2.5) for w < 5, else
/// x Q(sqrt(w) - 3); both branches evaluated and one selected.
#[expect(
    clippy::excessive_precision,
    reason = "coefficients as published (Giles 2010), as in the shader"
)]
#[inline(always)]
fn erfinv_poly(x: F) -> F {
    let w = -ln_poly((1.0 - x) * (1.0 + x));
    let a = w - 2.5;
    let mut p = a.mul_add(F::splat(2.810_226_36e-8), F::splat(3.432_739_39e-7));
    p = a.mul_add(p, F::splat(-3.523_387_7e-6));
    p = a.mul_add(p, F::splat(-4.391_506_54e-6));
    p = a.mul_add(p, F::splat(0.000_218_580_87));
    p = a.mul_add(p, F::splat(-0.001_253_725_03));
    p = a.mul_add(p, F::splat(-0.004_177_681_64));
    p = a.mul_add(p, F::splat(0.246_640_727));
    p = a.mul_add(p, F::splat(1.501_409_41));
    let b = w.sqrt() - 3.0;
    let mut q = b.mul_add(F::splat(-0.000_200_214_257), F::splat(0.000_100_950_558));
    q = b.mul_add(q, F::splat(0.001_349_343_22));
    q = b.mul_add(q, F::splat(-0.003_673_428_44));
    q = b.mul_add(q, F::splat(0.005_739_507_73));
    q = b.mul_add(q, F::splat(-0.007_622_461_3));
    q = b.mul_add(q, F::splat(0.009_438_870_47));
    q = b.mul_add(q, F::splat(1.001_674_06));
    q = b.mul_add(q, F::splat(2.832_976_82));
    select(q, p, w.lt(F::splat(5.0))) * x
}

/// 1 / sqrt(x) (the shader's `inverseSqrt`).
#[inline(always)]
fn rsqrt(x: F) -> F {
    x.rsqrt()
}

#[inline(always)]
fn bit_diff<T: Sample>(
    params: &DecodeParams,
    fr: &Frames<T>,
    a: usize,
    b: u32,
    i: usize,
    thr: F,
) -> F {
    let f = params.axis[a].gray_frame0 + b;
    let v = sample(fr, f, i);
    if params.has_inverse == 1 {
        return v - sample(fr, f + params.axis[a].bits, i);
    }
    v - thr
}

/// Harmonic m's share of the rotation of z: the sine of the residual phase of X_m once the
/// current estimate z^m and its alias factor 1 + ra e^{i psi} + rb e^{-i psi} are divided out
/// (`zn` = z^n gives e^{i psi} = conj(zn)). The shader's `harmonic_sin`.
#[inline(always)]
fn harmonic_sin(xm: C, zm: C, ra: F, rb: F, zn: C) -> F {
    let corr = C {
        re: (ra + rb).mul_add(zn.re, F::splat(1.0)),
        im: -((ra - rb) * zn.im),
    };
    let y = cmul_conj4(cmul_conj4(xm, zm), corr);
    y.im * rsqrt(dot4(y).max(F::splat(1e-30)))
}

/// The Gray code of axis a: the stripe, its weak bits and the differences of its boundary
/// bits (its lowest set bit and its lowest clear bit).
#[derive(Clone, Copy)]
struct Gray {
    stripe: U,
    weak: U,
    d_lo: F,
    d_hi: F,
}

/// The Gray code of axis a for the L pixels at `o` of a block read on bytes (`gray_bytes`).
type Pre<'a> = Option<(&'a GrayBytes, usize)>;

/// Gray bits from the highest down: the binary stripe's bit b is the running XOR. Only the
/// bits above the `fine_bits` finer than the line period: they are the Gray code of the period.
/// Where `pre` holds the code read on bytes (8-bit samples), its lanes: the same values (with
/// inverses `d` is exact in both; without, the bytes hold the boundary bits' samples and `d`
/// is formed here as below).
#[inline(always)]
fn gray<T: Sample>(
    params: &DecodeParams,
    fr: &Frames<T>,
    a: usize,
    i: usize,
    thr: F,
    contrast: F,
    pre: Pre,
) -> Gray {
    let bits = params.axis[a].bits;
    let fine = params.axis[a].fine_bits;
    let zero = F::splat(0.0);
    let mut g = Gray {
        stripe: U::splat(0),
        weak: U::splat(0),
        d_lo: zero,
        d_hi: zero,
    };
    if let Some((b, o)) = pre {
        g.stripe = U::from_bytes(&b.stripe_lo[o..]) | U::from_bytes(&b.stripe_hi[o..]).shl(8);
        g.weak = U::from_bytes(&b.weak_lo[o..]) | U::from_bytes(&b.weak_hi[o..]).shl(8);
        let v_lo = F::from_u(U::from_bytes(&b.d_lo[o..]));
        let v_hi = F::from_u(U::from_bytes(&b.d_hi[o..]));
        if params.has_inverse == 1 {
            // The absolute differences themselves.
            g.d_lo = v_lo;
            g.d_hi = v_hi;
            return g;
        }
        // Without inverses the boundary bits' samples: d = I − thr as below, and 0 where the
        // stripe has no such bit (no bit read 1, or none read 0).
        let top = U::splat((1u32 << (bits - fine)) - 1);
        g.d_lo = select(zero, v_lo - thr, !g.stripe.eq(U::splat(0)));
        g.d_hi = select(zero, v_hi - thr, !g.stripe.eq(top));
    } else {
        let mut binary = U::splat(0);
        let margin = F::splat(params.min_bit_margin);
        for j in 0..bits - fine {
            let b = bits - 1 - j;
            let d = bit_diff(params, fr, a, b, i, thr);
            binary = binary ^ (U::splat(1) & U::from_mask(d.gt(zero)));
            let s = b - fine;
            g.stripe = g.stripe | binary.shl(s);
            g.weak = g.weak | (U::splat(1 << s) & U::from_mask(d.abs().lt(margin)));
            let one = binary.eq(U::splat(1));
            g.d_lo = select(g.d_lo, d, one);
            g.d_hi = select(d, g.d_hi, one);
        }
    }
    if params.gray_edge_level != 0.5 {
        g.d_lo = linear_diff(params, g.d_lo, contrast);
        g.d_hi = linear_diff(params, g.d_hi, contrast);
    } else {
        g.d_lo = g.d_lo.abs();
        g.d_hi = g.d_hi.abs();
    }
    g
}

/// Without inverse frames, the byte tests of the [`G`] pixels at `i` ([`GrayThr`]) that give
/// `gray`'s f32 tests against thr = black + e·(white − black), formed as `decode_axis` forms
/// it: `I − thr > 0` holds from I = floor(thr) + 1; `|I − thr| < margin` from the least
/// integer c with fl(c − thr) > −margin to the largest with fl(c − thr) < margin, each among
/// the integers next to floor(thr ∓ margin) (the rounding of c − thr, under 2e-5 for the
/// values here, moves an end by at most one), by the same f32 subtraction and comparisons.
#[inline(always)]
fn gray_thresholds(params: &DecodeParams, plan: &GrayPlan, i: usize) -> GrayThr {
    let mut t = GrayThr::default();
    let white_b = bytes32(plan.frames[params.white as usize], i);
    let black_b = bytes32(plan.frames[params.black as usize], i);
    let margin = params.min_bit_margin;
    let byte = |x: F| x.clamp(0.0, 255.0).to_i();
    let flag = |m: B| U::from_mask(m) & U::splat(0xff);
    for o in (0..G).step_by(L) {
        let white = F::from_u(U::from_bytes(&white_b[o..]));
        let black = F::from_u(U::from_bytes(&black_b[o..]));
        let contrast = white - black;
        let thr = contrast.mul_add(F::splat(params.gray_edge_level), black);
        let k = thr.floor() + 1.0;
        byte(k).store_bytes(&mut t.gt[o..o + L]);
        flag(k.lt(F::splat(256.0))).store_bytes(&mut t.gt_en[o..o + L]);
        let above = |c: F| (c - thr).gt(F::splat(-margin));
        let below = |c: F| (c - thr).lt(F::splat(margin));
        let a = (thr - margin).floor();
        let lo = select(select(a + 2.0, a + 1.0, above(a + 1.0)), a, above(a));
        let b = (thr + margin).floor();
        let hi = select(select(b - 1.0, b, below(b)), b + 1.0, below(b + 1.0));
        byte(lo).store_bytes(&mut t.lo[o..o + L]);
        byte(hi).store_bytes(&mut t.hi[o..o + L]);
        let en = !lo.gt(hi) & lo.lt(F::splat(256.0)) & hi.ge(F::splat(0.0));
        flag(en).store_bytes(&mut t.weak_en[o..o + L]);
    }
    t
}

/// A boundary bit's difference `d = I − thr` without inverses, where the edge level e is not
/// 0.5 (the shader's `linear_diff`): the level `d / contrast + e` linearised by the inverse
/// power law that puts the edge at e, its distance from 0.5, times the contrast.
#[inline(always)]
fn linear_diff(params: &DecodeParams, d: F, contrast: F) -> F {
    let v = (d / contrast + params.gray_edge_level).max(F::splat(1e-6));
    let lin = exp_poly(ln_poly(v) * params.gray_inv_gamma);
    (lin - 0.5).abs() * contrast
}

/// The Gray bits finer than the line period (the shader's `fine_gray`): the full-resolution
/// stripe, the running XOR continued below the period's raw `stripe`, and whether any of
/// these bits is weak (`|d| < min_bit_margin`). Returns (fine stripe, weak).
#[inline(always)]
fn fine_gray<T: Sample>(
    params: &DecodeParams,
    fr: &Frames<T>,
    a: usize,
    i: usize,
    thr: F,
    stripe: U,
    pre: Pre,
) -> (U, B) {
    let fine = params.axis[a].fine_bits;
    if let Some((b, o)) = pre {
        let sf = stripe.shl(fine) | U::from_bytes(&b.fine[o..]);
        return (sf, !U::from_bytes(&b.fine_weak[o..]).eq(U::splat(0)));
    }
    let zero = F::splat(0.0);
    let margin = F::splat(params.min_bit_margin);
    let mut binary = stripe & U::splat(1);
    let mut sf = stripe;
    let mut weak = U::splat(0).eq(U::splat(1));
    for j in 0..fine {
        let b = fine - 1 - j;
        let d = bit_diff(params, fr, a, b, i, thr);
        binary = binary ^ (U::splat(1) & U::from_mask(d.gt(zero)));
        sf = sf.shl(1) | binary;
        weak = weak | d.abs().lt(margin);
    }
    (sf, weak)
}

/// One edge of a pure Gray stripe (the shader's `gray_edge`): the distance x (px, uncapped) of
/// the pixel from it, x = sqrt(2) σ_e erfinv(t), and the inverse variance of x, the linearised
/// (dt/dx)² / var_t. Returns (x, weight).
#[inline(always)]
fn gray_edge(params: &DecodeParams, d: F, inv_full: F, var_d: F, var_full: F) -> (F, F) {
    let t = (d * inv_full).clamp(0.0, 0.999_999);
    let var_t = (t * t).mul_add(var_full, var_d) * (inv_full * inv_full);
    let x = erfinv_poly(t) * params.gray_erfinv_scale;
    (
        x,
        params.gray_slope2 * exp_poly(-(x * x) * params.gray_inv_blur2) / var_t,
    )
}

/// The position inside a pure Gray stripe from its two boundary bits (the shader's
/// `gray_refine`; src/decode/mod.rs, "Pure Gray code"): the two edges' distances (capped at the
/// unit) and the stripe centre averaged with inverse-variance weights, the centre's 12 / unit²;
/// σ² = 1 / Σ weights. Returns (coord, sigma).
#[inline(always)]
fn gray_refine(
    params: &DecodeParams,
    g: &Gray,
    stripes: u32,
    unit: f32,
    d_full: F,
    var_s: F,
) -> (F, F) {
    // With inverses d = I - I_inv and d_full = white - black (two samples each); without,
    // d = I - (white + black) / 2 and d_full = (white - black) / 2.
    let (var_d, var_full) = if params.has_inverse == 1 {
        (2.0 * var_s, 2.0 * var_s)
    } else {
        (1.5 * var_s, 0.5 * var_s)
    };
    let inv_full = F::splat(1.0) / d_full.max(F::splat(1e-6));
    let (x_lo, w_lo) = gray_edge(params, g.d_lo, inv_full, var_d, var_full);
    let (x_hi, w_hi) = gray_edge(params, g.d_hi, inv_full, var_d, var_full);
    // Zero weight where the stripe has no such edge (the first and the last stripe).
    let zero = F::splat(0.0);
    let w_lo = select(zero, w_lo, g.stripe.gt(U::splat(0)));
    let w_hi = select(zero, w_hi, (g.stripe + U::splat(1)).lt(U::splat(stripes)));
    // The centre: a uniform prior over the stripe, variance unit² / 12.
    let w_c = 12.0 / (unit * unit);
    let inv_w = F::splat(1.0) / (w_lo + w_hi + F::splat(w_c));
    let unit_v = F::splat(unit);
    let x_lo = x_lo.min(unit_v);
    let x_hi = x_hi.min(unit_v);
    let r = w_lo.mul_add(x_lo, w_hi.mul_add(unit - x_hi, F::splat(0.5 * unit * w_c))) * inv_w;
    (
        F::from_u(g.stripe).mul_add(unit_v, r.clamp(0.0, unit)),
        inv_w.sqrt().min(F::splat(unit * 0.288_675_13)),
    )
}

/// Decodes axis a of the L pixels at i. The line shift is estimated before the Gray code is
/// read, so that the estimator's state and the Gray code's are not live together. `N`: the
/// axis's shift count where the kernel is compiled for it ([`SPECIAL_SHIFTS`]), else 0.
#[expect(
    clippy::too_many_arguments,
    reason = "the shader's arguments plus the Gray code read on bytes"
)]
#[inline(always)]
fn decode_axis<T: Sample, const N: u32>(
    params: &DecodeParams,
    tw: &Twiddles,
    fr: &Frames<T>,
    a: usize,
    i: usize,
    white: F,
    black: F,
    pre: Pre,
) -> AxisResult {
    let ax = &params.axis[a];
    let stripes = ax.stripes;
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    // Without inverses a Gray bit is read against black + e (white - black) ("Gray edge level").
    let thr = contrast.mul_add(F::splat(params.gray_edge_level), black);
    let zero = F::splat(0.0);
    let unit = ax.unit_px as f32;
    if ax.shifts == 0 {
        let g = gray(params, fr, a, i, thr, contrast, pre);
        let out_of_range = g.stripe.ge(U::splat(stripes));
        // The stripe's two boundary bits are exempt from the ambiguity check (src/decode/mod.rs,
        // "Pure Gray code"): a weak one places the pixel at the edge both readings share.
        let next = g.stripe + U::splat(1);
        let exempt = (g.stripe.lowbit() & U::from_mask(g.stripe.gt(U::splat(0))))
            | (next.lowbit() & U::from_mask(next.lt(U::splat(stripes))));
        let ambiguous = !(g.weak & !exempt).eq(U::splat(0));
        // The stripe centre, or (gray_edge_blur > 0) the position from the boundary bits.
        let (coord, sigma) = if params.gray_edge_blur > 0.0 {
            let d_full = if params.has_inverse == 1 {
                contrast
            } else {
                0.5 * contrast
            };
            let var_s = mid.max(zero).mul_add(
                F::splat(params.shot_noise_gain),
                F::splat(params.read_noise_var),
            );
            gray_refine(params, &g, stripes, unit, d_full, var_s)
        } else {
            (
                F::from_u(g.stripe).mul_add(F::splat(unit), F::splat(0.5 * unit)),
                F::splat(unit * 0.288_675_13),
            )
        };
        return AxisResult {
            coord,
            sigma,
            stripe: g.stripe,
            reason: select(
                select(U::splat(VALID), U::splat(AMBIGUOUS), ambiguous),
                U::splat(OUT_OF_RANGE),
                out_of_range,
            ),
        };
    }

    let n = if N > 0 { N } else { ax.shifts };
    let fn_ = n as f32;
    let p = ax.period_px;
    let mut sum = zero;
    let mut x1 = C { re: zero, im: zero };
    let mut x2 = x1;
    let mut x3 = x1;
    if n % 2 == 0 {
        // e_m(k + n/2) = (-1)^m e_m(k): odd harmonics see v_k - v_{k+n/2}, even ones the sum.
        let h = n / 2;
        for k in 0..h {
            let va = sample(fr, ax.line_frame0 + k, i);
            let vb = sample(fr, ax.line_frame0 + k + h, i);
            let e = &tw[k as usize];
            let d = va - vb;
            let s = va + vb;
            sum = sum + s;
            x1 = dft_add(x1, d, e[0], e[1]);
            x2 = dft_add(x2, s, e[2], e[3]);
            x3 = dft_add(x3, d, e[4], e[5]);
        }
    } else {
        for k in 0..n {
            let v = sample(fr, ax.line_frame0 + k, i);
            let e = &tw[k as usize];
            sum = sum + v;
            x1 = dft_add(x1, v, e[0], e[1]);
            x2 = dft_add(x2, v, e[2], e[3]);
            x3 = dft_add(x3, v, e[4], e[5]);
        }
    }
    let p1 = dot4(x1);
    let p2 = dot4(x2);
    let p3 = dot4(x3);
    // 2 |X_1| / n < ratio * contrast, squared (contrast >= 0 where it matters).
    let lim = params.min_line_ratio * contrast;
    let line_weak = ((4.0 / (fn_ * fn_)) * p1).lt(lim * lim);
    // Blur factor beta: harmonic j is damped by exp(-beta j^2), so
    // beta = ln(|F_m2| |X_1| / (F_1 |X_m2|)) / (m2^2 - 1).
    let mut beta = F::splat(ax.beta_default);
    let m2 = ax.beta_harmonic;
    if m2 > 0 {
        let pm = if m2 == 3 { p3 } else { p2 };
        let bm = ax.box_coef[(m2 - 1) as usize][0] / ax.box_coef[0][0];
        let q = (bm * bm) * p1 / pm.max(F::splat(1e-12));
        beta = ln_poly(q) * (0.5 / (m2 * m2 - 1) as f32);
        beta = beta.clamp(0.0, ax.beta_max);
    }
    // Alias ratios F_{n-m}/F_m = ra0 exp(-beta n (n - 2m)), F_{n+m}/F_m = rb0 exp(-beta n (n + 2m)).
    let c2 = exp_poly(beta * (-2.0 * fn_));
    let c1 = exp_poly(beta * (-fn_ * (fn_ - 6.0)));
    let c22 = c2 * c2;
    let ra3 = ax.box_coef[2][1] * c1;
    let ra2 = ax.box_coef[1][1] * c1 * c2;
    let ra1 = ax.box_coef[0][1] * c1 * c22;
    let cb = c1 * c22 * c22;
    let rb1 = ax.box_coef[0][2] * cb;
    let rb2 = ax.box_coef[1][2] * cb * c2;
    let rb3 = ax.box_coef[2][2] * cb * c22;
    // Inverse-variance weights w_m = m^2 |X_m|^2 (zero for harmonics not used); harmonic m
    // turns z by k_m sin(phi_m), k_m = sign(F_m) w_m / (m W).
    let mut w2 = zero;
    let mut w3 = zero;
    if ax.harmonics & 2 != 0 {
        w2 = 4.0 * p2;
    }
    if ax.harmonics & 4 != 0 {
        w3 = 9.0 * p3;
    }
    let inv_w = F::splat(1.0) / (p1 + w2 + w3);
    let k1 = (ax.box_coef[0][3] * p1) * inv_w;
    let k2 = (0.5 * ax.box_coef[1][3] * w2) * inv_w;
    let k3 = (ax.box_coef[2][3] / 3.0 * w3) * inv_w;
    let inv_amp1 = rsqrt(p1);
    let mut z = C {
        re: x1.re * inv_amp1,
        im: x1.im * inv_amp1,
    };
    let (mut s2o, mut s3o) = (zero, zero);
    for _it in 0..1 {
        let z2 = cmul4(z, z);
        let z3 = cmul4(z2, z);
        // z^n by binary powering from the top bit.
        let mut zn = z;
        let top = 31 - n.leading_zeros();
        for bit in (0..top).rev() {
            zn = cmul4(zn, zn);
            if (n >> bit) & 1 == 1 {
                zn = cmul4(zn, z);
            }
        }
        let s1 = harmonic_sin(x1, z, ra1, rb1, zn);
        let s2 = harmonic_sin(x2, z2, ra2, rb2, zn);
        let s3 = harmonic_sin(x3, z3, ra3, rb3, zn);
        s2o = s2;
        s3o = s3;
        // Rotate z by th (third-order series), then back onto the unit circle (one Newton step).
        let th = k1.mul_add(s1, k2.mul_add(s2, k3 * s3));
        let th2 = th * th;
        let rot = C {
            re: th2.mul_add(F::splat(-0.5), F::splat(1.0)),
            im: th * th2.mul_add(F::splat(-1.0 / 6.0), F::splat(1.0)),
        };
        z = cmul4(z, rot);
        let g = dot4(z).mul_add(F::splat(-0.5), F::splat(1.5));
        z = C {
            re: z.re * g,
            im: z.im * g,
        };
    }
    let inv_p = 1.0 / p;
    let v = wrap(fast_atan2(z.im, z.re) * (-p / TAU), p, inv_p);
    let u_ls = wrap(v + 0.5 * ax.line_width_px, p, inv_p);

    // sigma_v^2 = var (n/2) sum_m (w_m/W)^2 (p/(2 pi m))^2 / |X_m|^2 = var (n/2) (p/2pi)^2 / W.
    let var_s = (sum * (1.0 / fn_)).max(zero).mul_add(
        F::splat(params.shot_noise_gain),
        F::splat(params.read_noise_var),
    );
    let qq = p / TAU;
    let var_v = var_s * inv_w * (0.5 * fn_ * qq * qq);
    // Mixed pixels (src/decode/mod.rs, "Mixed pixels"): the residual phases of harmonics 2 and 3
    // against the first, in units of their noise, var (n/2) (1/|X_m|^2 + m^2/|X_1|^2).
    let mut mixed = zero.gt(zero);
    if ax.mixed_chi2 > 0.0 {
        let c = var_s * (0.5 * fn_);
        let mut q = zero;
        if ax.harmonics & 2 != 0 {
            q = s2o * s2o * p1 * p2 / (c * F::splat(4.0).mul_add(p2, p1)).max(F::splat(1e-30));
        }
        if ax.harmonics & 4 != 0 {
            q = q + s3o * s3o * p1 * p3 / (c * F::splat(9.0).mul_add(p3, p1)).max(F::splat(1e-30));
        }
        mixed = q.gt(F::splat(ax.mixed_chi2));
    }

    let g = gray(params, fr, a, i, thr, contrast, pre);
    let stripe = g.stripe;
    let has_lo = stripe.gt(U::splat(0));
    let next = stripe + U::splat(1);
    let has_hi = next.lt(U::splat(stripes));
    let out_of_range = stripe.ge(U::splat(stripes));
    // Boundary bits (the lowest set bit of the stripe and of stripe + 1) are exempt from the
    // ambiguity check (the line shift settles them).
    let exempt = (stripe.lowbit() & U::from_mask(has_lo)) | (next.lowbit() & U::from_mask(has_hi));
    let ambiguous = !(g.weak & !exempt).eq(U::splat(0));
    let mut d_full = contrast;
    if params.has_inverse == 0 {
        d_full = 0.5 * contrast;
    }
    let (d_lo, d_hi) = (g.d_lo, g.d_hi);

    let quarter = 0.25 * p;
    let first_quarter = u_ls.lt(F::splat(quarter));
    let last_quarter = !first_quarter & u_ls.ge(F::splat(p - quarter));
    let up_weak = first_quarter & has_hi & d_hi.lt(params.switch_ratio * d_full);
    let down_weak = last_quarter & has_lo & d_lo.lt(params.switch_ratio * d_full);
    // A move needs the pixel within reach of the edge, switch_reach blur sigmas (sigma^2 =
    // beta p^2 / 2 pi^2, at least a pixel's 1/12), and the stripe's other boundary bit strong
    // (src/decode/mod.rs, "Stripe boundaries").
    let reach2 = (beta * (p * p * INV_2PI2))
        .max(F::splat(1.0 / 12.0))
        * params.switch_reach2;
    let to_hi = F::splat(p) - u_ls;
    let up = up_weak & (u_ls * u_ls).lt(reach2);
    let down = down_weak & (to_hi * to_hi).lt(reach2);
    let far = params.switch_far_ratio * d_full;
    let washed = (up & has_lo & d_lo.lt(far))
        | (down & has_hi & d_hi.lt(far))
        | (up_weak & !up)
        | (down_weak & !down);
    let inconsistent = washed
        | (!first_quarter
            & !last_quarter
            & ((has_lo & d_lo.lt(params.consistency_ratio * d_full))
                | (has_hi & d_hi.lt(params.consistency_ratio * d_full))));
    let final_stripe = select(select(stripe, stripe - U::splat(1), down), next, up);
    let coord = F::from_u(final_stripe).mul_add(F::splat(unit), u_ls);
    let mut inconsistent = inconsistent;
    if ax.fine_bits > 0 {
        // Gray bits finer than the period (src/decode/mod.rs, "Finer Gray bits"): where all of them
        // are strong, the full-resolution stripe must hold the coordinate within one stripe.
        let (sf, fine_weak) = fine_gray(params, fr, a, i, thr, stripe, pre);
        let fu = unit / (1u32 << ax.fine_bits) as f32;
        let lo = F::from_u(sf) * fu;
        let off = (lo - coord).max(coord - (lo + fu));
        inconsistent = inconsistent | (!fine_weak & off.gt(F::splat(fu)));
    }

    // A mixed pixel is not left to be settled (src/decode/passes/settle.rs): mixed outranks inconsistent.
    let mut reason = select(U::splat(VALID), U::splat(INCONSISTENT), inconsistent);
    reason = select(reason, U::splat(MIXED), mixed);
    reason = select(reason, U::splat(LINE_WEAK), line_weak);
    reason = select(reason, U::splat(AMBIGUOUS), ambiguous);
    reason = select(reason, U::splat(OUT_OF_RANGE), out_of_range);
    let valid = reason.eq(U::splat(VALID));
    // Inconsistent: the Gray stripe, flagged, and its coordinate, for the settling pass.
    let unsettled = reason.eq(U::splat(INCONSISTENT));
    AxisResult {
        coord: select(coord, F::from_u(stripe).mul_add(F::splat(unit), u_ls), unsettled),
        sigma: var_v.sqrt(),
        stripe: select(
            select(stripe, final_stripe, valid),
            stripe | U::splat(UNSETTLED_STRIPE),
            unsettled,
        ),
        reason,
    }
}

/// L pixels' complex values (the shader's `C4`).
#[derive(Clone, Copy)]
struct C {
    re: F,
    im: F,
}

#[derive(Clone, Copy)]
struct AxisResult {
    coord: F,
    sigma: F,
    stripe: U,
    reason: U,
}

/// The shader's `decode_quad` for the L pixels at `chunk.start + j`, sample i of `fr`; `pre`:
/// the axes' Gray codes read on bytes, and the offset of these pixels in them.
#[inline(always)]
fn decode_lanes<T: Sample, const N: u32>(
    params: &DecodeParams,
    tw: &[Twiddles; 2],
    fr: &Frames<T>,
    i: usize,
    chunk: &mut Chunk,
    j: usize,
    pre: Option<(&[GrayBytes; 2], usize)>,
) {
    let len = L.min(chunk.mask.len() - j);
    let white = sample(fr, params.white, i);
    let black = sample(fr, params.black, i);
    let contrast = white - black;
    let mut reason = select(
        U::splat(VALID),
        U::splat(SATURATED),
        white.ge(F::splat(params.saturation)),
    );
    reason = select(
        reason,
        U::splat(NO_SIGNAL),
        contrast.lt(F::splat(params.min_contrast)),
    );
    // Axes in axis order: an axis is decoded where every earlier one is valid or inconsistent
    // (left to be settled); its reason then replaces the pixel's unless it is valid.
    for out in chunk.axes.iter_mut() {
        let a = out.axis;
        let decoded = reason.eq(U::splat(VALID)) | reason.eq(U::splat(INCONSISTENT));
        let r = decode_axis::<T, N>(
            params,
            &tw[a],
            fr,
            a,
            i,
            white,
            black,
            pre.map(|(g, o)| (&g[a], o)),
        );
        let axis_valid = r.reason.eq(U::splat(VALID));
        reason = select(reason, r.reason, decoded & !axis_valid);
        let kept = decoded & (axis_valid | r.reason.eq(U::splat(INCONSISTENT)));
        let nan = F::splat(f32::NAN);
        select(nan, r.coord, kept).store(&mut out.coord[j..j + len]);
        select(nan, r.sigma, kept).store(&mut out.sigma[j..j + len]);
        select(U::splat(NO_STRIPE), r.stripe, decoded).store(&mut out.stripe[j..j + len]);
    }
    reason.store_bytes(&mut chunk.mask[j..j + len]);
    contrast.store(&mut chunk.modulation[j..j + len]);
}

/// Decodes one chunk, L pixels at a time; where `plan` is given, the Gray codes of each G
/// pixels are first read on bytes (`gray_bytes`). Compiled for any line-shift count and,
/// where the module is `SPECIALISED`, for [`SPECIAL_SHIFTS`] as well.
#[inline(always)]
fn decode_chunk<T: Sample>(
    params: &DecodeParams,
    fr: &Frames<T>,
    plan: Option<&GrayPlan>,
    chunk: &mut Chunk,
) {
    if SPECIALISED && special_shifts(params) {
        decode_chunk_n::<T, SPECIAL_SHIFTS>(params, fr, plan, chunk)
    } else {
        decode_chunk_n::<T, 0>(params, fr, plan, chunk)
    }
}

/// [`decode_chunk`] for `N` line shifts on every decoded axis that has them (0: any).
#[inline(always)]
fn decode_chunk_n<T: Sample, const N: u32>(
    params: &DecodeParams,
    fr: &Frames<T>,
    plan: Option<&GrayPlan>,
    chunk: &mut Chunk,
) {
    let tw = twiddles(params);
    let n = chunk.mask.len();
    let Some(plan) = plan else {
        for j in (0..n).step_by(L) {
            decode_lanes::<T, N>(params, &tw, fr, chunk.start + j, chunk, j, None);
        }
        return;
    };
    let mut blocks = [GrayBytes::default(); 2];
    for j0 in (0..n).step_by(G) {
        let th = (!plan.inverse).then(|| gray_thresholds(params, plan, chunk.start + j0));
        for a in 0..2 {
            if params.axes_mask & (1 << a) != 0 {
                blocks[a] = gray_bytes(params, plan, th.as_ref(), a, chunk.start + j0);
            }
        }
        for j in (j0..n.min(j0 + G)).step_by(L) {
            decode_lanes::<T, N>(
                params,
                &tw,
                fr,
                chunk.start + j,
                chunk,
                j,
                Some((&blocks, j - j0)),
            );
        }
    }
}
