//! CPU twin of shaders/sensor.wgsl: camera blur, vignetting, colour-filter gains, shot and read noise from the same
//! counter-based RNG, saturation and quantization, written as samples of the frame (the
//! shader's packed words, unpacked: four 8-bit or two 16-bit samples per little-endian word).
//!
//! Without camera blur the shader's `SHADE_IN` variant shades and quantizes in one pass, with
//! no irradiance buffer between them; here [`sensor_shaded`] does the same, for every frame
//! of a band in one sweep over its samples: per block of pixels the steps that no frame
//! changes (where each sample reads the profiles, its weights, a profile table the frames
//! share) once, kept in cache, then for each frame the profile loads, shading, noise and
//! quantization.
//!
//! The per-pixel math is written once on scalars, in the shader's order, with the shader's
//! polynomial `ln`, `cos` and `sin` ([`ln_unit`], [`cos_sin_quadrant`]) so that both sides do
//! the same operations; lane loops of [`L`] pixels let LLVM emit SIMD (AVX2 where present).

use glam::Vec4;
use rayon::prelude::*;

use crate::synth::cpu::shade::{self, Lanes, L};
use crate::synth::params::ShadeParams;
use crate::synth::params::{filter_gain, vignetting_factor, SensorParams};

/// The PCG hash (Jarzynski & Olano 2020), as in the shader.
#[inline(always)]
pub fn pcg(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// The noise key of frame `frame` under `seed`, hashed once per frame (the shader reads it
/// from its parameters): the first hash of a pixel's noise pair `n` ([`noise_pair`]) is
/// `pcg(n ^ key)`.
pub fn frame_key(seed: u32, frame: u32) -> u32 {
    pcg(frame ^ pcg(seed))
}

/// Uniform in (0, 1] from the top 24 bits.
#[inline(always)]
fn unit(h: u32) -> f32 {
    ((h >> 8) as f32 + 0.5) * (1.0 / 16777216.0)
}

/// ln x for positive normal `x` (the shader's `ln_unit`): x = 2^e · m with m in [√½, √2),
/// ln m = 2·atanh(s), s = (m − 1)/(m + 1), |s| ≤ 0.172, by its series to s⁹ (truncation
/// below 1e-9; the result is within 1e-6 absolute, a few f32 ulps, of ln x on (0, 1]).
#[inline(always)]
pub fn ln_unit(x: f32) -> f32 {
    let t = x.to_bits().wrapping_sub(0x3f35_04f3);
    let e = ((t as i32) >> 23) as f32;
    let m = f32::from_bits((t & 0x007f_ffff).wrapping_add(0x3f35_04f3));
    let s = (m - 1.0) / (m + 1.0);
    let z = s * s;
    let series = s * (2.0 + z * (0.6666667 + z * (0.4 + z * (0.2857143 + z * 0.22222222))));
    // LN_2, FRAC_PI_2 and FRAC_PI_4 as f32 are the shader's literals 0.6931472, 1.5707964
    // and 0.7853982.
    e * std::f32::consts::LN_2 + series
}

/// (cos θ, sin θ) of the angle θ = q·π/2 + φ taken from hash `h`: quadrant q from its top two
/// bits, φ uniform in (−π/4, π/4) from the next 22, so θ is uniform over the turn. cos φ and
/// sin φ by their Taylor series to φ⁸ and φ⁹ (error below 1e-7), then the quadrant's exact
/// swap and signs.
#[inline(always)]
pub fn cos_sin_quadrant(h: u32) -> (f32, f32) {
    let q = h >> 30;
    let f = (((h >> 8) & 0x003f_ffff) as f32 + 0.5) * (1.0 / 4194304.0);
    let phi = f * std::f32::consts::FRAC_PI_2 - std::f32::consts::FRAC_PI_4;
    let z = phi * phi;
    let s = phi
        * (1.0 + z * (-0.16666667 + z * (0.008333334 + z * (-0.0001984127 + z * 2.7557319e-06))));
    let c = 1.0 + z * (-0.5 + z * (0.041666668 + z * (-0.0013888889 + z * 2.4801588e-05)));
    let swap = q & 1 == 1;
    let (c, s) = if swap { (s, c) } else { (c, s) };
    // cos θ is negative in quadrants 1 and 2, sin θ in 2 and 3.
    let neg_c = ((q + 1) >> 1) & 1;
    let neg_s = q >> 1;
    (
        f32::from_bits(c.to_bits() ^ (neg_c << 31)),
        f32::from_bits(s.to_bits() ^ (neg_s << 31)),
    )
}

/// The noise pair of camera pixel `index` (row-major) and whether the pixel takes the pair's
/// second value: in each run of 16 pixels from a multiple of 16, pixel `j` and pixel `j + 8`
/// share pair `8·(index / 16) + j` (`j` < 8), the first taking its first value. One Box–Muller
/// step thus serves two pixels, and 16 pixels from a multiple of 16 (two 8-lane registers)
/// take 8 pairs' first values and then their second values, with no shuffle between them.
#[inline(always)]
pub fn noise_pair(index: u32) -> (u32, bool) {
    (((index >> 4) << 3) | (index & 7), index & 8 != 0)
}

/// The Box–Muller terms of noise pair `pair` ([`noise_pair`]) of the frame with noise key
/// `key`, from two chained PCG hashes: `t = −2 ln u` and `(cos θ, sin θ)`, so that the
/// pair's two independent standard normal values are `√t·cos θ` and `√t·sin θ`.
#[inline(always)]
fn pair_terms(pair: u32, key: u32) -> (f32, f32, f32) {
    let h1 = pcg(pair ^ key);
    let h2 = pcg(h1);
    let t = (-2.0 * ln_unit(unit(h1))).max(0.0);
    let (c, s) = cos_sin_quadrant(h2);
    (t, c, s)
}

/// The Box–Muller term `t` of camera pixel `index` and its cos θ or sin θ ([`noise_pair`],
/// [`pair_terms`]).
#[inline(always)]
fn pixel_terms(index: u32, key: u32) -> (f32, f32) {
    let (pair, second) = noise_pair(index);
    let (t, c, s) = pair_terms(pair, key);
    (t, if second { s } else { c })
}

/// The two independent standard normal values of noise pair `pair` ([`noise_pair`]).
pub fn gaussian_pair(pair: u32, key: u32) -> (f32, f32) {
    let (t, c, s) = pair_terms(pair, key);
    (t.sqrt() * c, t.sqrt() * s)
}

/// The standard normal value of camera pixel `index` (row-major) of the frame with noise key
/// `key`: one of its noise pair's two values ([`noise_pair`], [`gaussian_pair`]).
pub fn gaussian(index: u32, key: u32) -> f32 {
    let (t, w) = pixel_terms(index, key);
    t.sqrt() * w
}

/// `e` electrons with shot and read noise (the shader's `quantize`): the pixel's normal
/// value `√t·w` ([`pixel_terms`]) times the standard deviation of both, √(max(e, 0) +
/// σ_read²), taken under one square root as √(t·(max(e, 0) + σ_read²))·w. The sum of the
/// Gaussian shot noise (variance e) and the read noise (variance σ_read²) is a Gaussian of
/// the summed variance, so one value a pixel carries both.
#[inline(always)]
fn noisy(p: &SensorParams, e: f32, t: f32, w: f32) -> f32 {
    e + (t * (e.max(0.0) + p.read_noise_e * p.read_noise_e)).sqrt() * w
}

/// The digital number of `e` electrons, saturated (the end of the shader's `quantize`).
#[inline(always)]
fn to_dn(p: &SensorParams, e: f32) -> u32 {
    shade::to_index((e * p.dn_per_e + 0.5).floor().min(p.full_dn))
}

/// The digital number of irradiance `e` (electrons) at camera pixel `index`, with shot and
/// read noise when `NOISE` (the shader's `quantize`).
#[inline(always)]
pub fn digital_number<const NOISE: bool>(p: &SensorParams, e: f32, index: u32) -> u32 {
    if NOISE {
        let (t, w) = pixel_terms(index, p.key);
        return to_dn(p, noisy(p, e, t, w));
    }
    to_dn(p, e)
}

/// The Box–Muller terms `(t, w)` of the `N` pixels from camera pixel `index`
/// ([`pixel_terms`] of each): where they are 16 from a multiple of 16, one step for each of
/// their 8 pairs.
#[inline(always)]
fn noise_lanes<const N: usize>(index: u32, key: u32) -> ([f32; N], [f32; N]) {
    let (mut t, mut w) = ([0.0f32; N], [0.0f32; N]);
    if N == 16 && index % 16 == 0 {
        let pair0 = index >> 1;
        for k in 0..8 {
            let (pt, c, s) = pair_terms(pair0.wrapping_add(k as u32), key);
            (t[k], t[k + 8]) = (pt, pt);
            (w[k], w[k + 8]) = (c, s);
        }
        return (t, w);
    }
    for l in 0..N {
        (t[l], w[l]) = pixel_terms(index.wrapping_add(l as u32), key);
    }
    (t, w)
}

/// A sample type of a frame (the shader's 8- or 16-bit field of a packed word).
pub trait Dn: Copy + Default + Send + Sync {
    /// The digital number, already within the bit depth.
    fn from_dn(v: u32) -> Self;
}

impl Dn for u8 {
    #[inline(always)]
    fn from_dn(v: u32) -> Self {
        v as u8
    }
}

impl Dn for u16 {
    #[inline(always)]
    fn from_dn(v: u32) -> Self {
        v as u16
    }
}

/// Quantizes `N` irradiance values of consecutive pixels from camera pixel `index` into `out`
/// (up to `N` of them).
#[inline(always)]
fn quantize_lanes<const NOISE: bool, T: Dn, const N: usize>(
    p: &SensorParams,
    e: &[f32; N],
    index: u32,
    out: &mut [T],
) {
    let mut v = [0u32; N];
    if NOISE {
        let (t, w) = noise_lanes::<N>(index, p.key);
        for l in 0..N {
            v[l] = to_dn(p, noisy(p, e[l], t[l], w[l]));
        }
    } else {
        for l in 0..N {
            v[l] = to_dn(p, e[l]);
        }
    }
    if let Ok(out) = <&mut [T; N]>::try_from(&mut *out) {
        // Whole groups: packed stores.
        for l in 0..N {
            out[l] = T::from_dn(v[l]);
        }
        return;
    }
    for (o, v) in out.iter_mut().zip(v) {
        *o = T::from_dn(v);
    }
}

fn tap(p: &SensorParams, k: u32) -> f32 {
    p.weights[(k / 4) as usize][(k % 4) as usize]
}

/// The horizontal half of the camera blur, as the shader's `ROWS_PASS`: every row of the
/// irradiance band `irr` (`irr_rows` rows from `irr_row0`) convolved with the taps along x,
/// clamped at the image border. Rows in parallel.
pub fn blur_rows(p: &SensorParams, irr: &[f32]) -> Vec<f32> {
    let r = p.radius as i32;
    let w = p.width as usize;
    let mut out = vec![0.0f32; irr.len()];
    out.par_chunks_mut(w)
        .zip(irr.par_chunks(w))
        .for_each(|(o, row_in)| {
            for (x, o) in o.iter_mut().enumerate() {
                let mut row = 0.0f32;
                for dx in -r..=r {
                    let xx = (x as i32 + dx).clamp(0, p.width as i32 - 1) as usize;
                    row += tap(p, dx.unsigned_abs()) * row_in[xx];
                }
                *o = row;
            }
        });
    out
}

/// The camera blur at camera pixel (x, y), as the shader's `blurred`: the vertical taps over
/// `rows`, the irradiance after [`blur_rows`] (or the irradiance itself at radius 0). The
/// operations and their order are those of the direct 2-D sum Σ_dy t_dy (Σ_dx t_dx I).
fn blurred(p: &SensorParams, rows: &[f32], x: u32, y: u32) -> f32 {
    let r = p.radius as i32;
    let w = p.width as usize;
    if r == 0 {
        return rows[(y - p.irr_row0) as usize * w + x as usize];
    }
    let mut sum = 0.0f32;
    for dy in -r..=r {
        let yy = ((y as i32 + dy).clamp(0, p.height as i32 - 1) as u32 - p.irr_row0) as usize;
        sum += tap(p, dy.unsigned_abs()) * rows[yy * w + x as usize];
    }
    sum
}

#[inline(always)]
fn sensor_row<const NOISE: bool, T: Dn>(p: &SensorParams, irr: &[f32], y: u32, out: &mut [T]) {
    let index0 = y.wrapping_mul(p.width);
    let (vignetting, gains) = (p.vignetting_on(), p.gains_on());
    for (g, o) in out.chunks_mut(L).enumerate() {
        let mut e = [0.0f32; L];
        for (l, e) in e.iter_mut().enumerate().take(o.len()) {
            *e = blurred(p, irr, (g * L + l) as u32, y);
        }
        if vignetting {
            for (l, e) in e.iter_mut().enumerate() {
                *e *= vignetting_factor(p, (g * L + l) as u32, y);
            }
        }
        if gains {
            for (l, e) in e.iter_mut().enumerate() {
                *e *= filter_gain(p, (g * L + l) as u32, y);
            }
        }
        quantize_lanes::<NOISE, T, L>(p, &e, index0.wrapping_add((g * L) as u32), o);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sensor_row_avx2<const NOISE: bool, T: Dn>(p: &SensorParams, irr: &[f32], y: u32, out: &mut [T]) {
    sensor_row::<NOISE, T>(p, irr, y, out)
}

fn sensor_typed<const NOISE: bool, T: Dn>(p: &SensorParams, irr: &[f32], out: &mut [T]) {
    let lanes = Lanes::auto();
    out.par_chunks_mut(p.width as usize)
        .enumerate()
        .for_each(|(r, row)| {
            let y = p.row0 + r as u32;
            #[cfg(target_arch = "x86_64")]
            if lanes == Lanes::Avx2 {
                // SAFETY: `Lanes::Avx2` only where the CPU has AVX2; it only widens the lanes.
                unsafe { sensor_row_avx2::<NOISE, T>(p, irr, y, row) };
                return;
            }
            sensor_row::<NOISE, T>(p, irr, y, row)
        });
}

/// The sensor pass of one frame's band from its irradiance `irr` (rows `irr_row0..`): writes
/// the band's `rows × width` samples into `out`, rows in parallel. The camera blur is
/// separable and runs in two passes, [`blur_rows`] then the vertical taps, as on the GPU.
pub fn sensor<T: Dn>(p: &SensorParams, irr: &[f32], out: &mut [T]) {
    assert_eq!(out.len(), (p.rows * p.width) as usize, "band samples");
    let rows = if p.radius > 0 {
        std::borrow::Cow::Owned(blur_rows(p, irr))
    } else {
        std::borrow::Cow::Borrowed(irr)
    };
    if p.noise == 1 {
        sensor_typed::<true, T>(p, &rows, out)
    } else {
        sensor_typed::<false, T>(p, &rows, out)
    }
}

/// Pixels per parallel task of [`sensor_shaded`].
const CHUNK: usize = 4096;

/// Samples per block of [`sensor_shaded`]: the lookups of a block's samples (24–32 B each) stay
/// in the L1 cache while every frame of the sweep reads them.
const BLOCK_SAMPLES: usize = 512;

/// What a frame of [`sensor_shaded`] reads from its profiles per sample: both tables, or only
/// the column (row) pairs, the row (column) table being one the frames share, whose
/// interpolated value the block holds.
const READ_BOTH: u8 = 0;
const READ_COLUMNS: u8 = 1;
const READ_ROWS: u8 = 2;

/// The part of shading a block of pixels that is the same for every frame: the steps of
/// [`shade::lookup`] for each sample, its direct weight, the pixel's ambient term, vignetting
/// factor and colour-filter cell, and the interpolated value of a profile table the frames share.
/// Sample `j` of the pixels of group `g` (lane `l`: pixel `g·L + l` of the block) sits at
/// `[g·k + j][l]`, `k` samples a pixel; per-pixel values at `[g][l]`.
#[derive(Default)]
struct Block {
    ix: Vec<[u32; L]>,
    iy: Vec<[u32; L]>,
    tx: Vec<[f32; L]>,
    ty: Vec<[f32; L]>,
    /// All ones inside the projector frame, 0 outside (the pattern's mask).
    inside: Vec<[u32; L]>,
    /// The sample's direct weight (not positive: unlit).
    direct: Vec<[f32; L]>,
    /// `mix` of the shared column table at `(ix, tx)`, when the frames share one.
    shared_cols: Vec<[f32; L]>,
    /// `mix` of the shared row table at `(iy, ty)`, when the frames share one.
    shared_rows: Vec<[f32; L]>,
    /// The pixel's ambient weights summed, times `ambient_e`.
    ambient: Vec<[f32; L]>,
    /// The pixel's vignetting factor, when vignetting is on.
    vignetting: Vec<[f32; L]>,
    /// The pixel's colour-filter cell `(x & 1) + 2·(y & 1)`, when a frame has gains.
    cell: Vec<[u32; L]>,
}

/// Profile tables that several frames of a sweep share (compared bit for bit).
#[derive(Clone, Copy, Default)]
struct Shared<'a> {
    cols: Option<&'a [[f32; 2]]>,
    rows: Option<&'a [[f32; 2]]>,
}

/// Fills `blk` for the `pixels` pixels from camera pixel `index0` whose samples are `samples`
/// (`sp.samples` each); `p` holds the sweep's vignetting, `gains` whether a frame has gains.
#[inline(always)]
#[expect(
    clippy::too_many_arguments,
    reason = "the block's inputs, all read in its one pass"
)]
fn build_block(
    blk: &mut Block,
    p: &SensorParams,
    sp: &ShadeParams,
    shared: Shared<'_>,
    samples: &[Vec4],
    pixels: usize,
    index0: u32,
    gains: bool,
) {
    let k = sp.samples as usize;
    let (ncols, nrows) = shade::profile_pairs(sp);
    let (ncols, nrows) = (ncols as u32, nrows as u32);
    let vignetting = p.vignetting_on();
    for v in [&mut blk.ix, &mut blk.iy, &mut blk.inside, &mut blk.cell] {
        v.clear();
    }
    for v in [
        &mut blk.tx,
        &mut blk.ty,
        &mut blk.direct,
        &mut blk.shared_cols,
        &mut blk.shared_rows,
        &mut blk.ambient,
        &mut blk.vignetting,
    ] {
        v.clear();
    }
    for g in 0..pixels.div_ceil(L) {
        let mut ambient = [0.0f32; L];
        for j in 0..k {
            // Sample j of every lane, transposed; pixels past the end read as misses.
            let (mut u, mut v, mut direct, mut amb) = ([0.0f32; L], [0.0; L], [0.0; L], [0.0; L]);
            for l in 0..L {
                if g * L + l < pixels {
                    let s = samples[(g * L + l) * k + j];
                    (u[l], v[l], direct[l], amb[l]) = (s.x, s.y, s.z, s.w);
                }
            }
            let (mut ix, mut iy, mut inside) = ([0u32; L], [0u32; L], [0u32; L]);
            let (mut tx, mut ty) = ([0.0f32; L], [0.0f32; L]);
            for l in 0..L {
                let lk = shade::lookup(sp, u[l], v[l]);
                // The indices are within the tables already; the clamp makes it plain.
                (ix[l], iy[l]) = (lk.ix.min(ncols - 1), lk.iy.min(nrows - 1));
                (tx[l], ty[l]) = (lk.tx, lk.ty);
                inside[l] = if lk.inside { !0 } else { 0 };
            }
            if let Some(t) = shared.cols {
                let mut m = [0.0f32; L];
                for l in 0..L {
                    let a = t[ix[l] as usize];
                    m[l] = shade::mix(a[0], a[1], tx[l]);
                }
                blk.shared_cols.push(m);
            }
            if let Some(t) = shared.rows {
                let mut m = [0.0f32; L];
                for l in 0..L {
                    let b = t[iy[l] as usize];
                    m[l] = shade::mix(b[0], b[1], ty[l]);
                }
                blk.shared_rows.push(m);
            }
            for l in 0..L {
                ambient[l] += amb[l];
            }
            blk.ix.push(ix);
            blk.iy.push(iy);
            blk.tx.push(tx);
            blk.ty.push(ty);
            blk.inside.push(inside);
            blk.direct.push(direct);
        }
        for a in ambient.iter_mut() {
            *a *= sp.ambient_e;
        }
        blk.ambient.push(ambient);
        if vignetting || gains {
            let (mut f, mut cell) = ([0.0f32; L], [0u32; L]);
            for l in 0..L {
                let i = index0.wrapping_add((g * L + l) as u32);
                let (x, y) = (i % p.width, i / p.width);
                f[l] = vignetting_factor(p, x, y);
                cell[l] = (x & 1) + 2 * (y & 1);
            }
            blk.vignetting.push(f);
            blk.cell.push(cell);
        }
    }
}

/// The pairs `table[i[l]]` of `L` lanes, split into their first and second values, one load a
/// lane (AVX2 gathers and SSE2 pair loads were tried: docs/benchmarks.md, "Synthesis").
#[inline(always)]
fn pairs(table: &[[f32; 2]], i: &[u32; L]) -> ([f32; L], [f32; L]) {
    let (mut a, mut b) = ([0.0f32; L], [0.0f32; L]);
    for l in 0..L {
        [a[l], b[l]] = table[i[l] as usize];
    }
    (a, b)
}

/// One frame's samples of a block: per sample the profile loads `READS` names, the pattern,
/// the projector's response and the pixel's direct sum, then irradiance, vignetting, gains,
/// noise and quantization (the operations of [`shade::irradiance_lanes`] and
/// [`quantize_lanes`], in their order).
#[inline(always)]
fn frame_block<const NOISE: bool, const READS: u8, T: Dn>(
    blk: &Block,
    p: &SensorParams,
    sp: &ShadeParams,
    profiles: &[[f32; 2]],
    index0: u32,
    out: &mut [T],
) {
    for (g, o) in out.chunks_mut(L).enumerate() {
        let e = group_irradiance::<READS>(blk, p, sp, profiles, g);
        quantize_lanes::<NOISE, T, L>(p, &e, index0.wrapping_add((g * L) as u32), o);
    }
}

/// The irradiance of group `g` of a block in one frame (see [`frame_block`]), after
/// vignetting and gains.
#[inline(always)]
fn group_irradiance<const READS: u8>(
    blk: &Block,
    p: &SensorParams,
    sp: &ShadeParams,
    profiles: &[[f32; 2]],
    g: usize,
) -> [f32; L] {
    let k = sp.samples as usize;
    let (cols, rows) = shade::split_profiles(sp, profiles);
    let span = 1.0 - sp.black_level;
    let n = sp.samples as f32;
    let (pow2, inv_n) = (sp.samples.is_power_of_two(), 1.0 / n);
    let (vignetting, gains, gamma) = (p.vignetting_on(), p.gains_on(), sp.gamma != 1.0);
    let mut direct = [0.0f32; L];
    for j in 0..k {
        let s = g * k + j;
        let mut pattern = [0.0f32; L];
        match READS {
            READ_COLUMNS => {
                let (a0, a1) = pairs(cols, &blk.ix[s]);
                let (tx, b) = (&blk.tx[s], &blk.shared_rows[s]);
                for l in 0..L {
                    pattern[l] = shade::mix(a0[l], a1[l], tx[l]) * b[l];
                }
            }
            READ_ROWS => {
                let (b0, b1) = pairs(rows, &blk.iy[s]);
                let (a, ty) = (&blk.shared_cols[s], &blk.ty[s]);
                for l in 0..L {
                    pattern[l] = a[l] * shade::mix(b0[l], b1[l], ty[l]);
                }
            }
            _ => {
                let (a0, a1) = pairs(cols, &blk.ix[s]);
                let (b0, b1) = pairs(rows, &blk.iy[s]);
                let (tx, ty) = (&blk.tx[s], &blk.ty[s]);
                for l in 0..L {
                    pattern[l] = shade::mix(a0[l], a1[l], tx[l]) * shade::mix(b0[l], b1[l], ty[l]);
                }
            }
        }
        // 0 outside the frame (the `if inside` of `Lookup::value`, as a mask).
        let inside = &blk.inside[s];
        for l in 0..L {
            pattern[l] = f32::from_bits(pattern[l].to_bits() & inside[l]);
        }
        if gamma {
            for x in pattern.iter_mut() {
                *x = shade::projector_response(sp, *x);
            }
        }
        // `shade::accumulate`'s direct sum.
        let z = &blk.direct[s];
        for l in 0..L {
            let light = sp.black_level + span * pattern[l];
            direct[l] += if z[l] > 0.0 { z[l] * light } else { 0.0 };
        }
    }
    // `shade::irradiance`, the ambient product taken from the block. Over a power of two
    // the quotient is the product with the reciprocal, bit for bit (both round the same
    // real number), and a multiplication is cheaper.
    let mut e = [0.0f32; L];
    for l in 0..L {
        e[l] = direct[l] * sp.white_e + blk.ambient[g][l];
    }
    if pow2 {
        for x in e.iter_mut() {
            *x *= inv_n;
        }
    } else {
        for x in e.iter_mut() {
            *x /= n;
        }
    }
    if vignetting {
        for l in 0..L {
            e[l] *= blk.vignetting[g][l];
        }
    }
    if gains {
        for l in 0..L {
            e[l] *= p.gains[(blk.cell[g][l] & 3) as usize];
        }
    }
    e
}

/// [`sensor_shaded`] over one chunk of pixels from camera pixel `index0`: block by block, the
/// block's lookups once ([`build_block`]), then every frame from them ([`frame_block`]).
#[inline(always)]
fn shaded_chunk<const NOISE: bool, T: Dn>(
    sweep: &Sweep<'_>,
    samples: &[Vec4],
    index0: u32,
    outs: &mut [&mut [T]],
) {
    let (frames, sp) = (sweep.frames, sweep.sp);
    let k = sp.samples as usize;
    let block_px = (BLOCK_SAMPLES / k / L).max(1) * L;
    let pixels = samples.len() / k;
    let mut blk = Block::default();
    for b0 in (0..pixels).step_by(block_px) {
        let n = block_px.min(pixels - b0);
        let at = index0.wrapping_add(b0 as u32);
        build_block(
            &mut blk,
            &frames[0].0,
            sp,
            sweep.shared,
            &samples[b0 * k..(b0 + n) * k],
            n,
            at,
            sweep.gains,
        );
        for (((p, profiles), out), &reads) in frames.iter().zip(outs.iter_mut()).zip(&sweep.reads) {
            let o = &mut out[b0..b0 + n];
            match reads {
                READ_COLUMNS => frame_block::<NOISE, READ_COLUMNS, T>(&blk, p, sp, profiles, at, o),
                READ_ROWS => frame_block::<NOISE, READ_ROWS, T>(&blk, p, sp, profiles, at, o),
                _ => frame_block::<NOISE, READ_BOTH, T>(&blk, p, sp, profiles, at, o),
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn shaded_chunk_avx2<const NOISE: bool, T: Dn>(
    sweep: &Sweep<'_>,
    samples: &[Vec4],
    index0: u32,
    outs: &mut [&mut [T]],
) {
    shaded_chunk::<NOISE, T>(sweep, samples, index0, outs)
}

/// A sweep of [`sensor_shaded`]: its frames, what each reads, and the tables they share.
struct Sweep<'a> {
    frames: &'a [(SensorParams, &'a [[f32; 2]])],
    sp: &'a ShadeParams,
    shared: Shared<'a>,
    reads: Vec<u8>,
    gains: bool,
}

impl<'a> Sweep<'a> {
    fn new(frames: &'a [(SensorParams, &'a [[f32; 2]])], sp: &'a ShadeParams) -> Self {
        let split = |f: &(SensorParams, &'a [[f32; 2]])| shade::split_profiles(sp, f.1);
        let same = |a: &[[f32; 2]], b: &[[f32; 2]]| {
            bytemuck::cast_slice::<[f32; 2], u32>(a) == bytemuck::cast_slice::<[f32; 2], u32>(b)
        };
        // The table most frames share, if at least two do.
        let most_shared = |tables: Vec<&'a [[f32; 2]]>| {
            let mut best: Option<(&'a [[f32; 2]], usize)> = None;
            for (i, t) in tables.iter().enumerate() {
                if tables[..i].iter().any(|u| same(t, u)) {
                    continue;
                }
                let n = tables[i..].iter().filter(|u| same(t, u)).count();
                if n >= 2 && best.is_none_or(|(_, m)| n > m) {
                    best = Some((t, n));
                }
            }
            best.map(|(t, _)| t)
        };
        let shared = Shared {
            cols: most_shared(frames.iter().map(|f| split(f).0).collect()),
            rows: most_shared(frames.iter().map(|f| split(f).1).collect()),
        };
        let reads = frames
            .iter()
            .map(|f| {
                let (cols, rows) = split(f);
                if shared.rows.is_some_and(|t| same(t, rows)) {
                    READ_COLUMNS
                } else if shared.cols.is_some_and(|t| same(t, cols)) {
                    READ_ROWS
                } else {
                    READ_BOTH
                }
            })
            .collect();
        Sweep {
            frames,
            sp,
            shared,
            reads,
            gains: frames.iter().any(|(p, _)| p.gains_on()),
        }
    }
}

fn shaded_typed<const NOISE: bool, T: Dn>(
    sweep: &Sweep<'_>,
    lanes: Lanes,
    samples: &[Vec4],
    outs: Vec<&mut [T]>,
) {
    let k = sweep.sp.samples as usize;
    let first = &sweep.frames[0].0;
    let index0 = first.row0.wrapping_mul(first.width);
    // Per chunk of pixels, its slice of every frame.
    let mut per_frame: Vec<_> = outs.into_iter().map(|o| o.chunks_mut(CHUNK)).collect();
    let mut tasks = Vec::new();
    for (c, s) in samples.chunks(CHUNK * k).enumerate() {
        let o: Vec<&mut [T]> = per_frame
            .iter_mut()
            .map(|it| it.next().expect("a slice per chunk"))
            .collect();
        tasks.push((c, s, o));
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = lanes;
    tasks.into_par_iter().for_each(|(c, s, mut o)| {
        let index0 = index0.wrapping_add((c * CHUNK) as u32);
        #[cfg(target_arch = "x86_64")]
        if lanes == Lanes::Avx2 {
            // SAFETY: `Lanes::Avx2` only where the CPU has AVX2 (`Lanes::available`).
            unsafe { shaded_chunk_avx2::<NOISE, T>(sweep, s, index0, &mut o) };
            return;
        }
        shaded_chunk::<NOISE, T>(sweep, s, index0, &mut o)
    });
}

/// Shading and sensor passes in one, without camera blur (the shader's `SHADE_IN` variant),
/// for several frames of one band: frame `k` has parameters `frames[k].0` (radius 0, rows
/// `row0..row0 + rows`) and pattern profiles `frames[k].1`, and its `rows × width` samples go
/// to `outs[k]`. `samples` are the band's (`sp.samples` per pixel). The frames differ only in
/// their noise key, gains and profiles (they share the band, vignetting and noise switch).
///
/// Per block of pixels the lookups of their samples (where each reads the profiles, the
/// interpolation weights, the direct weight, the ambient term, vignetting, and the value of a
/// profile table that several frames share, such as the constant rows of a column code) are
/// computed once for all frames; each frame then loads its profile pairs, and shades, adds
/// noise and quantizes. The operations on each value are
/// those of [`shade::irradiance_lanes`] and [`sensor`], in their order, so the bytes are
/// those of the frame-by-frame passes.
pub fn sensor_shaded<T: Dn>(
    frames: &[(SensorParams, &[[f32; 2]])],
    sp: &ShadeParams,
    samples: &[Vec4],
    outs: Vec<&mut [T]>,
) {
    sensor_shaded_on(Lanes::auto(), frames, sp, samples, outs)
}

/// [`sensor_shaded`] on `lanes` (the portable lanes where the CPU lacks AVX2).
pub fn sensor_shaded_on<T: Dn>(
    lanes: Lanes,
    frames: &[(SensorParams, &[[f32; 2]])],
    sp: &ShadeParams,
    samples: &[Vec4],
    outs: Vec<&mut [T]>,
) {
    let Some((first, _)) = frames.first() else {
        return;
    };
    let pixels = (first.rows * first.width) as usize;
    assert_eq!(samples.len(), pixels * sp.samples as usize, "band samples");
    assert_eq!(outs.len(), frames.len(), "an output per frame");
    for ((p, profiles), o) in frames.iter().zip(&outs) {
        assert_eq!(
            p.radius, 0,
            "shading in the sensor pass needs no camera blur"
        );
        assert_eq!(o.len(), pixels, "band samples");
        assert!(
            (p.width, p.height, p.row0, p.rows, p.noise)
                == (
                    first.width,
                    first.height,
                    first.row0,
                    first.rows,
                    first.noise
                )
                && p.vignetting == first.vignetting
                && p.vignetting_centre_px == first.vignetting_centre_px,
            "the frames of a sweep share the band, vignetting and noise switch"
        );
        shade::check_profiles(sp, profiles);
    }
    let lanes = lanes.available();
    let sweep = Sweep::new(frames, sp);
    if first.noise == 1 {
        shaded_typed::<true, T>(&sweep, lanes, samples, outs)
    } else {
        shaded_typed::<false, T>(&sweep, lanes, samples, outs)
    }
}
