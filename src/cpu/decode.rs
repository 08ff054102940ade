//! CPU twin of shaders/decode.wgsl: the same per-pixel math, line for line, over pixels in
//! parallel. Names follow the shader so the two can be read side by side.
#![allow(
    clippy::needless_range_loop,
    reason = "keeps the code comparable to the shader"
)]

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

#[derive(Clone, Copy)]
struct AxisResult {
    coord: f32,
    sigma: f32,
    stripe: u32,
    reason: u32,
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

fn dot(a: [f32; 2]) -> f32 {
    a[0] * a[0] + a[1] * a[1]
}

fn wrap(x: f32, p: f32) -> f32 {
    let r = x - (x / p).floor() * p;
    if r >= p {
        0.0
    } else {
        r
    }
}

/// Same polynomial as the shader's `fast_atan2`.
#[allow(
    clippy::excessive_precision,
    reason = "coefficients as published (Abramowitz & Stegun 4.4.49), as in the shader"
)]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    let ax = x.abs();
    let ay = y.abs();
    let mx = ax.max(ay);
    let mn = ax.min(ay);
    if mx == 0.0 {
        return 0.0;
    }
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
    let swap = (ay > ax) as u32 as f32;
    let neg_x = (x < 0.0) as u32 as f32;
    let neg_y = (y < 0.0) as u32 as f32;
    r += swap * (std::f32::consts::FRAC_PI_2 - 2.0 * r);
    r += neg_x * (std::f32::consts::PI - 2.0 * r);
    r *= 1.0 - 2.0 * neg_y;
    r
}

fn bit_diff(params: &DecodeParams, sample: &impl Fn(u32) -> f32, a: u32, b: u32, mid: f32) -> f32 {
    let f = params.axis[a as usize].gray_frame0 + b;
    let v = sample(f);
    if params.has_inverse == 1 {
        return v - sample(f + params.axis[a as usize].bits);
    }
    v - mid
}

#[allow(clippy::too_many_arguments, reason = "mirrors the shader's helper")]
fn harmonic_dv(
    xm: [f32; 2],
    zm: [f32; 2],
    ra: f32,
    rb: f32,
    sign: f32,
    zn: [f32; 2],
    m: f32,
    p: f32,
) -> f32 {
    let corr = [1.0 + (ra + rb) * zn[0], -(ra - rb) * zn[1]];
    let y = cmul(cmul(xm, [zm[0], -zm[1]]), [corr[0], -corr[1]]);
    let y = [y[0] * sign, y[1] * sign];
    -fast_atan2(y[1], y[0]) * p / (TAU * m)
}

fn decode_axis(
    params: &DecodeParams,
    sample: &impl Fn(u32) -> f32,
    a: usize,
    white: f32,
    black: f32,
) -> AxisResult {
    let ax = &params.axis[a];
    let au = a as u32;
    let mut res = AxisResult {
        coord: f32::NAN,
        sigma: f32::NAN,
        stripe: NO_STRIPE,
        reason: VALID,
    };
    let contrast = white - black;
    let mid = 0.5 * (white + black);
    let mut gray = 0u32;
    let mut weak = 0u32;
    for b in 0..ax.bits {
        let d = bit_diff(params, sample, au, b, mid);
        if d > 0.0 {
            gray |= 1 << b;
        }
        if d.abs() < params.min_bit_margin {
            weak |= 1 << b;
        }
    }
    let mut stripe = gray;
    let mut g = gray >> 1;
    while g != 0 {
        stripe ^= g;
        g >>= 1;
    }
    res.stripe = stripe;
    if stripe >= ax.stripes {
        res.reason = OUT_OF_RANGE;
        return res;
    }
    let d_full = if params.has_inverse == 0 {
        0.5 * contrast
    } else {
        contrast
    };
    let mut bl = 99u32;
    let mut bu = 99u32;
    let mut exempt = 0u32;
    if stripe > 0 {
        bl = stripe.trailing_zeros();
    }
    if stripe + 1 < ax.stripes {
        bu = (stripe + 1).trailing_zeros();
    }
    if ax.shifts > 0 {
        if bl != 99 {
            exempt |= 1 << bl;
        }
        if bu != 99 {
            exempt |= 1 << bu;
        }
    }
    if weak & !exempt != 0 {
        res.reason = AMBIGUOUS;
        return res;
    }
    let unit = ax.unit_px as f32;
    if ax.shifts == 0 {
        res.coord = stripe as f32 * unit + 0.5 * unit;
        res.sigma = unit * 0.288_675_13;
        return res;
    }

    let n = ax.shifts;
    let fn_ = n as f32;
    let p = ax.period_px;
    let mut sum = 0.0;
    let mut x1 = [0f32; 2];
    let mut x2 = [0f32; 2];
    let mut x3 = [0f32; 2];
    for k in 0..n {
        let v = sample(ax.line_frame0 + k);
        let cs = dft_entry(params, 32 * au + k);
        let e1 = [cs[0], -cs[1]];
        let e2 = cmul(e1, e1);
        let e3 = cmul(e2, e1);
        sum += v;
        x1 = [x1[0] + v * e1[0], x1[1] + v * e1[1]];
        x2 = [x2[0] + v * e2[0], x2[1] + v * e2[1]];
        x3 = [x3[0] + v * e3[0], x3[1] + v * e3[1]];
    }
    let p1 = dot(x1);
    let amp1 = p1.sqrt();
    if 2.0 * amp1 / fn_ < params.min_line_ratio * contrast {
        res.reason = LINE_WEAK;
        return res;
    }
    let p2 = dot(x2);
    let p3 = dot(x3);
    let mut beta = ax.beta_default;
    if ax.beta_harmonic > 0 {
        let m2 = ax.beta_harmonic;
        let pm = if m2 == 3 { p3 } else { p2 };
        let ratio = (pm.max(1e-12) / p1).sqrt();
        beta = (ax.box_coef[(m2 - 1) as usize][0].abs() / (ax.box_coef[0][0] * ratio)).ln()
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
    let mut w2 = 0.0;
    let mut w3 = 0.0;
    if ax.harmonics & 2 != 0 {
        w2 = 4.0 * p2;
    }
    if ax.harmonics & 4 != 0 {
        w3 = 9.0 * p3;
    }
    let wsum = w1 + w2 + w3;
    let mut z = [x1[0] / amp1, x1[1] / amp1];
    for _it in 0..2 {
        let z2 = cmul(z, z);
        let z3 = cmul(z2, z);
        let mut zn = [1.0, 0.0];
        let mut base = z;
        let mut e = n;
        while e != 0 {
            if e & 1 == 1 {
                zn = cmul(zn, base);
            }
            base = cmul(base, base);
            e >>= 1;
        }
        let dv1 = harmonic_dv(x1, z, ra1, rb1, ax.box_coef[0][3], zn, 1.0, p);
        let dv2 = harmonic_dv(x2, z2, ra2, rb2, ax.box_coef[1][3], zn, 2.0, p);
        let dv3 = harmonic_dv(x3, z3, ra3, rb3, ax.box_coef[2][3], zn, 3.0, p);
        let dv = (w1 * dv1 + w2 * dv2 + w3 * dv3) / wsum;
        let th = -TAU * dv / p;
        let rot = [1.0 - 0.5 * th * th, th - th * th * th / 6.0];
        z = cmul(z, rot);
        let len = dot(z).sqrt();
        z = [z[0] / len, z[1] / len];
    }
    let v = wrap(-fast_atan2(z[1], z[0]) * p / TAU, p);
    let u_ls = wrap(v + 0.5 * ax.line_width_px, p);

    let var_s = params.read_noise_var + params.shot_noise_gain * (sum / fn_).max(0.0);
    let q = p / TAU;
    let mut g2 = (w1 / wsum) * (w1 / wsum) * q * q / p1;
    if w2 > 0.0 {
        g2 += (w2 / wsum) * (w2 / wsum) * (q * q / 4.0) / p2;
    }
    if w3 > 0.0 {
        g2 += (w3 / wsum) * (w3 / wsum) * (q * q / 9.0) / p3;
    }
    let var_v = var_s * 0.5 * fn_ * g2;

    let mut d_lo = 0.0;
    let mut d_hi = 0.0;
    if bl != 99 {
        d_lo = bit_diff(params, sample, au, bl, mid).abs();
    }
    if bu != 99 {
        d_hi = bit_diff(params, sample, au, bu, mid).abs();
    }
    let mut final_stripe = stripe;
    let quarter = 0.25 * p;
    if u_ls < quarter {
        if bu != 99 && d_hi < params.switch_ratio * d_full {
            final_stripe = stripe + 1;
        }
    } else if u_ls >= p - quarter {
        if bl != 99 && d_lo < params.switch_ratio * d_full {
            final_stripe = stripe - 1;
        }
    } else {
        let weak_lo = bl != 99 && d_lo < params.consistency_ratio * d_full;
        let weak_hi = bu != 99 && d_hi < params.consistency_ratio * d_full;
        if weak_lo || weak_hi {
            res.reason = INCONSISTENT;
            return res;
        }
    }
    res.stripe = final_stripe;
    res.coord = final_stripe as f32 * unit + u_ls;
    res.sigma = var_v.sqrt();
    res
}

/// Per-pixel outputs of one pixel: (coord, sigma, stripe) per axis, mask, modulation.
struct PixelOut {
    coord: [f32; 2],
    sigma: [f32; 2],
    stripe: [u32; 2],
    mask: u32,
    modulation: f32,
}

fn decode_pixel(params: &DecodeParams, sample: impl Fn(u32) -> f32) -> PixelOut {
    let white = sample(params.white);
    let black = sample(params.black);
    let contrast = white - black;
    let mut out = PixelOut {
        coord: [f32::NAN; 2],
        sigma: [f32::NAN; 2],
        stripe: [NO_STRIPE; 2],
        mask: VALID,
        modulation: contrast,
    };
    let mut reason = VALID;
    if contrast < params.min_contrast {
        reason = NO_SIGNAL;
    } else if white >= params.saturation {
        reason = SATURATED;
    }
    for a in 0..2 {
        if params.axes_mask & (1 << a) == 0 {
            continue;
        }
        if reason != VALID {
            continue;
        }
        let r = decode_axis(params, &sample, a, white, black);
        out.coord[a] = r.coord;
        out.sigma[a] = r.sigma;
        out.stripe[a] = r.stripe;
        reason = r.reason;
        if reason != VALID {
            out.coord[a] = f32::NAN;
            out.sigma[a] = f32::NAN;
        }
    }
    out.mask = reason;
    out
}

/// Decodes the whole stack on the CPU: bands of pixels, chunks of a band in parallel, results
/// scattered into the output arrays in parallel (memory stays bounded by one band).
pub fn decode(stack: &Stack, params: &DecodeParams, out: &mut DecodeOutput) {
    const CHUNK: usize = 4096;
    const BAND: usize = 256 * CHUNK;
    let order = crate::gpu::decode::canonical_order(&stack.manifest);
    let frames: Vec<&Samples> = order.iter().map(|&f| &stack.frames[f]).collect();
    let frames = &frames;
    let n = stack.pixels();
    let mut lo = 0;
    while lo < n {
        let hi = (lo + BAND).min(n);
        let results: Vec<PixelOut> = (lo..hi)
            .into_par_iter()
            .with_min_len(CHUNK)
            .map(|i| {
                decode_pixel(params, |f: u32| match frames[f as usize] {
                    Samples::U8(v) => v[i] as f32,
                    Samples::U16(v) => v[i] as f32,
                })
            })
            .collect();
        out.mask[lo..hi]
            .par_iter_mut()
            .zip(&results)
            .for_each(|(m, px)| *m = px.mask as u8);
        out.modulation_lsb[lo..hi]
            .par_iter_mut()
            .zip(&results)
            .for_each(|(m, px)| *m = px.modulation);
        for maps in out.axes.iter_mut() {
            let a = maps.axis.index();
            maps.coord_px[lo..hi]
                .par_iter_mut()
                .zip(&results)
                .for_each(|(c, px)| *c = px.coord[a]);
            maps.sigma_px[lo..hi]
                .par_iter_mut()
                .zip(&results)
                .for_each(|(c, px)| *c = px.sigma[a]);
            maps.stripe[lo..hi]
                .par_iter_mut()
                .zip(&results)
                .for_each(|(c, px)| *c = px.stripe[a]);
        }
        lo = hi;
    }
}
