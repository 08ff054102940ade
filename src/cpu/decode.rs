//! CPU twin of shaders/decode.wgsl: the same per-pixel math, line for line, over pixels in
//! parallel. Names follow the shader so the two can be read side by side.
//!
//! The shader decodes 4 pixels per invocation as `vec4` lanes with `select` instead of
//! branches; the twin does the same over [`L`] pixels at a time ([`F`], [`U`], [`B`] are
//! lane vectors whose element-wise loops LLVM turns into SIMD), so both evaluate every lane
//! with the same operations in the same order.
#![allow(
    clippy::needless_range_loop,
    reason = "keeps the code comparable to the shader"
)]

use std::ops::{Add, BitAnd, BitOr, BitXor, Div, Mul, Neg, Not, Shl, Sub};

use rayon::prelude::*;

use crate::decode::DecodeOutput;
use crate::gpu::decode::DecodeParams;
use crate::stack::{Samples, Stack};

pub const VALID: u32 = 0;
pub const NO_SIGNAL: u32 = 1;
pub const SATURATED: u32 = 2;
pub const OUT_OF_RANGE: u32 = 3;
pub const AMBIGUOUS: u32 = 4;
pub const LINE_WEAK: u32 = 5;
pub const INCONSISTENT: u32 = 6;
pub const NO_STRIPE: u32 = u32::MAX;
const TAU: f32 = std::f32::consts::TAU;

/// Pixels decoded together (the shader's vec4, wider).
pub const L: usize = 8;

/// L lanes of f32 (the shader's `vec4<f32>`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct F(pub [f32; L]);
/// L lanes of u32 (`vec4<u32>`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct U(pub [u32; L]);
/// L lanes of bool (`vec4<bool>`), as all-ones / all-zeros words (SIMD masks).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct B(pub [u32; L]);

macro_rules! lanes {
    ($t:ident, $e:ty) => {
        impl $t {
            #[inline(always)]
            pub fn splat(x: $e) -> Self {
                $t([x; L])
            }
            #[inline(always)]
            fn map(self, f: impl Fn($e) -> $e) -> Self {
                let mut r = self.0;
                for l in 0..L {
                    r[l] = f(self.0[l]);
                }
                $t(r)
            }
            #[inline(always)]
            fn zip(self, o: Self, f: impl Fn($e, $e) -> $e) -> Self {
                let mut r = self.0;
                for l in 0..L {
                    r[l] = f(self.0[l], o.0[l]);
                }
                $t(r)
            }
            #[inline(always)]
            fn cmp(self, o: Self, f: impl Fn($e, $e) -> bool) -> B {
                let mut r = [0u32; L];
                for l in 0..L {
                    r[l] = if f(self.0[l], o.0[l]) { u32::MAX } else { 0 };
                }
                B(r)
            }
            #[inline(always)]
            fn lt(self, o: Self) -> B {
                self.cmp(o, |a, b| a < b)
            }
            #[inline(always)]
            fn ge(self, o: Self) -> B {
                self.cmp(o, |a, b| a >= b)
            }
            #[inline(always)]
            fn gt(self, o: Self) -> B {
                self.cmp(o, |a, b| a > b)
            }
            #[inline(always)]
            fn eq(self, o: Self) -> B {
                self.cmp(o, |a, b| a == b)
            }
        }
        impl Add for $t {
            type Output = Self;
            #[inline(always)]
            fn add(self, o: Self) -> Self {
                self.zip(o, |a, b| a + b)
            }
        }
        impl Sub for $t {
            type Output = Self;
            #[inline(always)]
            fn sub(self, o: Self) -> Self {
                self.zip(o, |a, b| a - b)
            }
        }
        impl Mul for $t {
            type Output = Self;
            #[inline(always)]
            fn mul(self, o: Self) -> Self {
                self.zip(o, |a, b| a * b)
            }
        }
        impl Add<$e> for $t {
            type Output = Self;
            #[inline(always)]
            fn add(self, o: $e) -> Self {
                self.map(|a| a + o)
            }
        }
        impl Sub<$e> for $t {
            type Output = Self;
            #[inline(always)]
            fn sub(self, o: $e) -> Self {
                self.map(|a| a - o)
            }
        }
        impl Mul<$e> for $t {
            type Output = Self;
            #[inline(always)]
            fn mul(self, o: $e) -> Self {
                self.map(|a| a * o)
            }
        }
    };
}
lanes!(F, f32);
lanes!(U, u32);

impl Div for F {
    type Output = F;
    #[inline(always)]
    fn div(self, o: F) -> F {
        self.zip(o, |a, b| a / b)
    }
}
impl Div<f32> for F {
    type Output = F;
    #[inline(always)]
    fn div(self, o: f32) -> F {
        self.map(|a| a / o)
    }
}
impl Neg for F {
    type Output = F;
    #[inline(always)]
    fn neg(self) -> F {
        self.map(|a| -a)
    }
}
/// `s + v`, `s - v`, `s * v` with the scalar first, as the shader writes them.
impl Add<F> for f32 {
    type Output = F;
    #[inline(always)]
    fn add(self, o: F) -> F {
        o.map(|b| self + b)
    }
}
impl Sub<F> for f32 {
    type Output = F;
    #[inline(always)]
    fn sub(self, o: F) -> F {
        o.map(|b| self - b)
    }
}
impl Mul<F> for f32 {
    type Output = F;
    #[inline(always)]
    fn mul(self, o: F) -> F {
        o.map(|b| self * b)
    }
}
impl BitAnd for U {
    type Output = U;
    #[inline(always)]
    fn bitand(self, o: U) -> U {
        self.zip(o, |a, b| a & b)
    }
}
impl BitOr for U {
    type Output = U;
    #[inline(always)]
    fn bitor(self, o: U) -> U {
        self.zip(o, |a, b| a | b)
    }
}
impl BitXor for U {
    type Output = U;
    #[inline(always)]
    fn bitxor(self, o: U) -> U {
        self.zip(o, |a, b| a ^ b)
    }
}
impl Not for U {
    type Output = U;
    #[inline(always)]
    fn not(self) -> U {
        self.map(|a| !a)
    }
}
impl Shl<u32> for U {
    type Output = U;
    #[inline(always)]
    fn shl(self, b: u32) -> U {
        self.map(|a| a << b)
    }
}
impl BitAnd for B {
    type Output = B;
    #[inline(always)]
    fn bitand(self, o: B) -> B {
        let mut r = self.0;
        for l in 0..L {
            r[l] = self.0[l] & o.0[l];
        }
        B(r)
    }
}
impl BitOr for B {
    type Output = B;
    #[inline(always)]
    fn bitor(self, o: B) -> B {
        let mut r = self.0;
        for l in 0..L {
            r[l] = self.0[l] | o.0[l];
        }
        B(r)
    }
}
impl Not for B {
    type Output = B;
    #[inline(always)]
    fn not(self) -> B {
        let mut r = self.0;
        for l in 0..L {
            r[l] = !self.0[l];
        }
        B(r)
    }
}

/// WGSL `select(f, t, c)`: `t` where `c`, else `f`.
trait Select: Sized {
    fn select(f: Self, t: Self, c: B) -> Self;
}
impl Select for F {
    #[inline(always)]
    fn select(f: F, t: F, c: B) -> F {
        let mut r = f.0;
        for l in 0..L {
            r[l] = f32::from_bits((t.0[l].to_bits() & c.0[l]) | (f.0[l].to_bits() & !c.0[l]));
        }
        F(r)
    }
}
impl Select for U {
    #[inline(always)]
    fn select(f: U, t: U, c: B) -> U {
        let mut r = f.0;
        for l in 0..L {
            r[l] = (t.0[l] & c.0[l]) | (f.0[l] & !c.0[l]);
        }
        U(r)
    }
}
#[inline(always)]
fn select<T: Select>(f: T, t: T, c: B) -> T {
    T::select(f, t, c)
}

impl F {
    #[inline(always)]
    fn abs(self) -> F {
        self.map(f32::abs)
    }
    #[inline(always)]
    fn sqrt(self) -> F {
        self.map(f32::sqrt)
    }
    #[inline(always)]
    fn floor(self) -> F {
        self.map(f32::floor)
    }
    #[inline(always)]
    fn max(self, o: F) -> F {
        self.zip(o, f32::max)
    }
    #[inline(always)]
    fn min(self, o: F) -> F {
        self.zip(o, f32::min)
    }
    #[inline(always)]
    fn ln(self) -> F {
        self.map(f32::ln)
    }
    #[inline(always)]
    fn exp(self) -> F {
        self.map(f32::exp)
    }
    #[inline(always)]
    fn clamp(self, lo: f32, hi: f32) -> F {
        self.map(|a| a.clamp(lo, hi))
    }
    #[inline(always)]
    fn from_u(u: U) -> F {
        let mut r = [0f32; L];
        for l in 0..L {
            r[l] = u.0[l] as f32;
        }
        F(r)
    }
}

impl U {
    #[inline(always)]
    fn trailing_zeros(self) -> U {
        self.map(u32::trailing_zeros)
    }
    /// `1u << self` per lane (shift taken modulo 32, as the shader's).
    #[inline(always)]
    fn one_shl(self) -> U {
        self.map(|a| 1u32.wrapping_shl(a))
    }
}

/// Four pixels' complex values in the shader; L here.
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

fn dft_entry(params: &DecodeParams, e: u32) -> [f32; 2] {
    let v = params.dft[(e >> 1) as usize];
    if e & 1 == 0 {
        [v[0], v[1]]
    } else {
        [v[2], v[3]]
    }
}

fn cmul(a: [f32; 2], b: [f32; 2]) -> [f32; 2] {
    [a[0] * b[0] - a[1] * b[1], a[0] * b[1] + a[1] * b[0]]
}

#[inline(always)]
fn cmul4(a: C, b: C) -> C {
    C {
        re: a.re * b.re - a.im * b.im,
        im: a.re * b.im + a.im * b.re,
    }
}

#[inline(always)]
fn conj4(a: C) -> C {
    C {
        re: a.re,
        im: -a.im,
    }
}

#[inline(always)]
fn dot4(a: C) -> F {
    a.re * a.re + a.im * a.im
}

#[inline(always)]
fn wrap(x: F, p: f32) -> F {
    let r = x - (x / p).floor() * p;
    select(r, F::splat(0.0), r.ge(F::splat(p)))
}

/// Same polynomial as the shader's `fast_atan2`, per lane.
#[allow(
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
    let mut r = t
        * (1.0
            + s * (-0.333_331_45
                + s * (0.199_935_51
                    + s * (-0.142_088_99
                        + s * (0.106_562_64
                            + s * (-0.075_289_64
                                + s * (0.042_909_614
                                    + s * (-0.016_165_737 + s * 0.002_866_225_7))))))));
    // Branch-free octant fix-up (same arithmetic as the shader).
    let zero = F::splat(0.0);
    let one = F::splat(1.0);
    let swap = select(zero, one, ay.gt(ax));
    let neg_x = select(zero, one, x.lt(zero));
    let neg_y = select(zero, one, y.lt(zero));
    r = r + swap * (std::f32::consts::FRAC_PI_2 - 2.0 * r);
    r = r + neg_x * (std::f32::consts::PI - 2.0 * r);
    r = r * (1.0 - 2.0 * neg_y);
    select(r, zero, mx.eq(zero))
}

/// Scalar atan2 of the shader's polynomial (one lane of [`fast_atan2`]).
pub fn fast_atan2_scalar(y: f32, x: f32) -> f32 {
    fast_atan2(F::splat(y), F::splat(x)).0[0]
}

/// The frames of a band, in canonical order, at their sample type.
struct Frames<'a, T> {
    frames: Vec<&'a [T]>,
}

impl<T: Copy + Into<f32> + Default> Frames<'_, T> {
    /// Pixels i .. i + L of `frame` (zero past the end).
    #[inline(always)]
    fn sample(&self, frame: u32, i: usize) -> F {
        let f = self.frames[frame as usize];
        let mut r = [0f32; L];
        if let Some(s) = f.get(i..i + L) {
            for l in 0..L {
                r[l] = s[l].into();
            }
        } else {
            for l in 0..L {
                r[l] = f.get(i + l).copied().unwrap_or_default().into();
            }
        }
        F(r)
    }
}

#[inline(always)]
fn bit_diff<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    a: usize,
    b: u32,
    i: usize,
    mid: F,
) -> F {
    let f = params.axis[a].gray_frame0 + b;
    let v = fr.sample(f, i);
    if params.has_inverse == 1 {
        return v - fr.sample(f + params.axis[a].bits, i);
    }
    v - mid
}

#[allow(clippy::too_many_arguments, reason = "mirrors the shader's helper")]
#[inline(always)]
fn harmonic_dv(xm: C, zm: C, ra: F, rb: F, sign: f32, zn: C, m: f32, p: f32) -> F {
    let corr = C {
        re: 1.0 + (ra + rb) * zn.re,
        im: -(ra - rb) * zn.im,
    };
    let y = cmul4(cmul4(xm, conj4(zm)), conj4(corr));
    -fast_atan2(y.im * sign, y.re * sign) * p / (TAU * m)
}

#[inline(always)]
fn decode_axis<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    a: usize,
    i: usize,
    white: F,
    black: F,
) -> AxisResult {
    let ax = &params.axis[a];
    let bits = ax.bits;
    let stripes = ax.stripes;
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    let zero = F::splat(0.0);
    let mut stripe = U::splat(0);
    let mut binary = U::splat(0);
    let mut weak = U::splat(0);
    let mut d_lo = zero;
    let mut d_hi = zero;
    for j in 0..bits {
        let b = bits - 1 - j;
        let d = bit_diff(params, fr, a, b, i, mid);
        binary = binary ^ select(U::splat(0), U::splat(1), d.gt(zero));
        stripe = stripe | (binary << b);
        weak = weak
            | select(
                U::splat(0),
                U::splat(1 << b),
                d.abs().lt(F::splat(params.min_bit_margin)),
            );
        let one = binary.eq(U::splat(1));
        d_lo = select(d_lo, d.abs(), one);
        d_hi = select(d.abs(), d_hi, one);
    }
    let has_lo = stripe.gt(U::splat(0));
    let has_hi = (stripe + 1).lt(U::splat(stripes));
    let out_of_range = stripe.ge(U::splat(stripes));
    let unit = ax.unit_px as f32;
    let mut res = AxisResult {
        coord: F::splat(f32::NAN),
        sigma: F::splat(f32::NAN),
        stripe,
        reason: U::splat(VALID),
    };
    if ax.shifts == 0 {
        let ambiguous = !weak.eq(U::splat(0));
        res.reason = select(
            select(U::splat(VALID), U::splat(AMBIGUOUS), ambiguous),
            U::splat(OUT_OF_RANGE),
            out_of_range,
        );
        res.coord = F::from_u(stripe) * unit + 0.5 * unit;
        res.sigma = F::splat(unit * 0.288_675_13);
        return res;
    }
    let exempt = select(U::splat(0), stripe.trailing_zeros().one_shl(), has_lo)
        | select(U::splat(0), (stripe + 1).trailing_zeros().one_shl(), has_hi);
    let ambiguous = !(weak & !exempt).eq(U::splat(0));
    let mut d_full = contrast;
    if params.has_inverse == 0 {
        d_full = 0.5 * contrast;
    }

    let n = ax.shifts;
    let fn_ = n as f32;
    let p = ax.period_px;
    let mut sum = zero;
    let mut x1 = C { re: zero, im: zero };
    let mut x2 = x1;
    let mut x3 = x1;
    for k in 0..n {
        let v = fr.sample(ax.line_frame0 + k, i);
        let cs = dft_entry(params, 32 * a as u32 + k);
        let e1 = [cs[0], -cs[1]];
        let e2 = cmul(e1, e1);
        let e3 = cmul(e2, e1);
        sum = sum + v;
        x1 = C {
            re: x1.re + v * e1[0],
            im: x1.im + v * e1[1],
        };
        x2 = C {
            re: x2.re + v * e2[0],
            im: x2.im + v * e2[1],
        };
        x3 = C {
            re: x3.re + v * e3[0],
            im: x3.im + v * e3[1],
        };
    }
    let p1 = dot4(x1);
    let amp1 = p1.sqrt();
    let line_weak = (2.0 * amp1 / fn_).lt(params.min_line_ratio * contrast);
    let p2 = dot4(x2);
    let p3 = dot4(x3);
    let mut beta = F::splat(ax.beta_default);
    let m2 = ax.beta_harmonic;
    if m2 > 0 {
        let pm = if m2 == 3 { p3 } else { p2 };
        let ratio = (pm.max(F::splat(1e-12)) / p1).sqrt();
        beta = (F::splat(ax.box_coef[(m2 - 1) as usize][0].abs()) / (ax.box_coef[0][0] * ratio))
            .ln()
            / (m2 * m2 - 1) as f32;
        beta = beta.clamp(0.0, ax.beta_max);
    }
    let c2 = (-2.0 * beta * fn_).exp();
    let c1 = (-beta * fn_ * (fn_ - 6.0)).exp();
    let ra3 = ax.box_coef[2][1] * c1;
    let ra2 = ax.box_coef[1][1] * c1 * c2;
    let ra1 = ax.box_coef[0][1] * c1 * c2 * c2;
    let cb = c1 * c2 * c2 * c2 * c2;
    let rb1 = ax.box_coef[0][2] * cb;
    let rb2 = ax.box_coef[1][2] * cb * c2;
    let rb3 = ax.box_coef[2][2] * cb * c2 * c2;
    let w1 = p1;
    let mut w2 = zero;
    let mut w3 = zero;
    if ax.harmonics & 2 != 0 {
        w2 = 4.0 * p2;
    }
    if ax.harmonics & 4 != 0 {
        w3 = 9.0 * p3;
    }
    let wsum = w1 + w2 + w3;
    let mut z = C {
        re: x1.re / amp1,
        im: x1.im / amp1,
    };
    for _it in 0..2 {
        let z2 = cmul4(z, z);
        let z3 = cmul4(z2, z);
        let mut zn = C {
            re: F::splat(1.0),
            im: zero,
        };
        let mut base = z;
        let mut e = n;
        while e != 0 {
            if e & 1 == 1 {
                zn = cmul4(zn, base);
            }
            base = cmul4(base, base);
            e >>= 1;
        }
        let dv1 = harmonic_dv(x1, z, ra1, rb1, ax.box_coef[0][3], zn, 1.0, p);
        let dv2 = harmonic_dv(x2, z2, ra2, rb2, ax.box_coef[1][3], zn, 2.0, p);
        let dv3 = harmonic_dv(x3, z3, ra3, rb3, ax.box_coef[2][3], zn, 3.0, p);
        let dv = (w1 * dv1 + w2 * dv2 + w3 * dv3) / wsum;
        let th = -TAU * dv / p;
        let rot = C {
            re: 1.0 - 0.5 * th * th,
            im: th - th * th * th / 6.0,
        };
        z = cmul4(z, rot);
        let len = dot4(z).sqrt();
        z = C {
            re: z.re / len,
            im: z.im / len,
        };
    }
    let v = wrap(-fast_atan2(z.im, z.re) * p / TAU, p);
    let u_ls = wrap(v + 0.5 * ax.line_width_px, p);

    let var_s = params.read_noise_var + params.shot_noise_gain * (sum / fn_).max(zero);
    let qq = p / TAU;
    let mut g2 = (w1 / wsum) * (w1 / wsum) * qq * qq / p1;
    g2 = g2
        + select(
            zero,
            (w2 / wsum) * (w2 / wsum) * (qq * qq / 4.0) / p2,
            w2.gt(zero),
        );
    g2 = g2
        + select(
            zero,
            (w3 / wsum) * (w3 / wsum) * (qq * qq / 9.0) / p3,
            w3.gt(zero),
        );
    let var_v = var_s * 0.5 * fn_ * g2;

    let quarter = 0.25 * p;
    let first_quarter = u_ls.lt(F::splat(quarter));
    let last_quarter = !first_quarter & u_ls.ge(F::splat(p - quarter));
    let up = first_quarter & has_hi & d_hi.lt(params.switch_ratio * d_full);
    let down = last_quarter & has_lo & d_lo.lt(params.switch_ratio * d_full);
    let inconsistent = !first_quarter
        & !last_quarter
        & ((has_lo & d_lo.lt(params.consistency_ratio * d_full))
            | (has_hi & d_hi.lt(params.consistency_ratio * d_full)));
    let final_stripe = select(select(stripe, stripe - 1, down), stripe + 1, up);

    let mut reason = select(U::splat(VALID), U::splat(INCONSISTENT), inconsistent);
    reason = select(reason, U::splat(LINE_WEAK), line_weak);
    reason = select(reason, U::splat(AMBIGUOUS), ambiguous);
    reason = select(reason, U::splat(OUT_OF_RANGE), out_of_range);
    let valid = reason.eq(U::splat(VALID));
    res.reason = reason;
    res.stripe = select(stripe, final_stripe, valid);
    res.coord = F::from_u(final_stripe) * unit + u_ls;
    res.sigma = var_v.sqrt();
    res
}

/// One axis's output slices of a chunk.
struct AxisChunk<'a> {
    axis: usize,
    coord: &'a mut [f32],
    sigma: &'a mut [f32],
    stripe: &'a mut [u32],
}

/// A chunk of pixels and its outputs.
struct Chunk<'a> {
    start: usize,
    mask: &'a mut [u8],
    modulation: &'a mut [f32],
    axes: Vec<AxisChunk<'a>>,
}

/// Writes lanes `..len` of `v` into `dst` at `j`.
#[inline(always)]
fn put<T: Copy>(dst: &mut [T], j: usize, v: [T; L], len: usize) {
    dst[j..j + len].copy_from_slice(&v[..len]);
}

/// The shader's `decode_quad` for the L pixels at `chunk.start + j`.
#[inline(always)]
fn decode_lanes<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    chunk: &mut Chunk,
    j: usize,
) {
    let i = chunk.start + j;
    let len = L.min(chunk.mask.len() - j);
    let white = fr.sample(params.white, i);
    let black = fr.sample(params.black, i);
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
    for a in 0..2 {
        if params.axes_mask & (1 << a) == 0 {
            continue;
        }
        let decoded = reason.eq(U::splat(VALID));
        let r = decode_axis(params, fr, a, i, white, black);
        reason = select(reason, r.reason, decoded);
        let valid = decoded & r.reason.eq(U::splat(VALID));
        let nan = F::splat(f32::NAN);
        let out = chunk
            .axes
            .iter_mut()
            .find(|c| c.axis == a)
            .expect("coded axis has maps");
        put(out.coord, j, select(nan, r.coord, valid).0, len);
        put(out.sigma, j, select(nan, r.sigma, valid).0, len);
        put(
            out.stripe,
            j,
            select(U::splat(NO_STRIPE), r.stripe, decoded).0,
            len,
        );
    }
    let mut m = [0u8; L];
    for l in 0..L {
        m[l] = reason.0[l] as u8;
    }
    put(chunk.mask, j, m, len);
    put(chunk.modulation, j, contrast.0, len);
}

#[inline(always)]
fn decode_chunk<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    chunk: &mut Chunk,
) {
    for j in (0..chunk.mask.len()).step_by(L) {
        decode_lanes(params, fr, chunk, j);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn decode_chunk_avx2<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    chunk: &mut Chunk,
) {
    decode_chunk(params, fr, chunk)
}

fn run_chunk<T: Copy + Into<f32> + Default>(
    params: &DecodeParams,
    fr: &Frames<T>,
    chunk: &mut Chunk,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above). AVX2 only widens the lanes: no FMA
        // contraction, so the results are those of `decode_chunk`.
        unsafe { decode_chunk_avx2(params, fr, chunk) };
        return;
    }
    decode_chunk(params, fr, chunk)
}

fn decode_typed<T: Copy + Into<f32> + Default + Sync>(
    frames: Vec<&[T]>,
    params: &DecodeParams,
    out: &mut DecodeOutput,
    pixel0: usize,
) {
    const CHUNK: usize = 16 * 1024;
    let n = frames[0].len();
    let px = pixel0..pixel0 + n;
    let fr = Frames { frames };
    let mut axes: Vec<_> = out
        .axes
        .iter_mut()
        .map(|m| {
            (
                m.axis.index(),
                m.coord_px[px.clone()].chunks_mut(CHUNK),
                m.sigma_px[px.clone()].chunks_mut(CHUNK),
                m.stripe[px.clone()].chunks_mut(CHUNK),
            )
        })
        .collect();
    let chunks: Vec<Chunk> = out.mask[px.clone()]
        .chunks_mut(CHUNK)
        .zip(out.modulation_lsb[px].chunks_mut(CHUNK))
        .enumerate()
        .map(|(c, (mask, modulation))| Chunk {
            start: c * CHUNK,
            mask,
            modulation,
            axes: axes
                .iter_mut()
                .map(|(axis, co, si, st)| AxisChunk {
                    axis: *axis,
                    coord: co.next().expect("same length"),
                    sigma: si.next().expect("same length"),
                    stripe: st.next().expect("same length"),
                })
                .collect(),
        })
        .collect();
    chunks
        .into_par_iter()
        .for_each(|mut chunk| run_chunk(params, &fr, &mut chunk));
}

/// Decodes the whole stack on the CPU: chunks of pixels in parallel, L pixels at a time,
/// written straight into the output maps from pixel `pixel0` on (`out` may be taller than the
/// stack, which is then one band of it).
pub fn decode(stack: &Stack, params: &DecodeParams, out: &mut DecodeOutput, pixel0: usize) {
    let order = crate::gpu::decode::canonical_order(&stack.manifest);
    match &stack.frames[order[0]] {
        Samples::U8(_) => {
            let frames = order
                .iter()
                .map(|&f| match &stack.frames[f] {
                    Samples::U8(v) => v.as_slice(),
                    Samples::U16(_) => panic!("mixed sample types"),
                })
                .collect();
            decode_typed::<u8>(frames, params, out, pixel0)
        }
        Samples::U16(_) => {
            let frames = order
                .iter()
                .map(|&f| match &stack.frames[f] {
                    Samples::U16(v) => v.as_slice(),
                    Samples::U8(_) => panic!("mixed sample types"),
                })
                .collect();
            decode_typed::<u16>(frames, params, out, pixel0)
        }
    }
}
