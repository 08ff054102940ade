//! CPU twin of shaders/sensor.wgsl: camera blur, vignetting, colour-filter gains, shot and read noise from the same
//! counter-based RNG, saturation and quantization, written as samples of the frame (the
//! shader's packed words, unpacked: four 8-bit or two 16-bit samples per little-endian word).
//!
//! Without camera blur the shader's `SHADE_IN` variant shades and quantizes in one pass, with
//! no irradiance buffer between them; here [`sensor_shaded`] does the same, for every frame
//! of a band in one sweep over its samples (a chunk of samples stays in cache for all frames).
//!
//! The per-pixel math is written once on scalars, in the shader's order, with the shader's
//! polynomial `ln`, `cos` and `sin` ([`ln_unit`], [`cos_sin_quadrant`]) so that both sides do
//! the same operations; lane loops of [`L`] pixels let LLVM emit SIMD (AVX2 where present).

use glam::Vec4;
use rayon::prelude::*;

use crate::synth::cpu::shade::{self, L};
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
/// from its parameters): pixel `i`'s first hash is `pcg(i ^ key)`.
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

/// Two independent standard normal values for pixel `index` (row-major over the camera) of
/// the frame with noise key `key`: Box–Muller on two chained PCG hashes.
#[inline(always)]
pub fn gaussians(index: u32, key: u32) -> (f32, f32) {
    let h1 = pcg(index ^ key);
    let h2 = pcg(h1);
    let r = (-2.0 * ln_unit(unit(h1))).max(0.0).sqrt();
    let (c, s) = cos_sin_quadrant(h2);
    (r * c, r * s)
}

/// The digital number of irradiance `e` (electrons) at camera pixel `index`, with shot and
/// read noise when `NOISE` (the shader's `quantize`).
#[inline(always)]
pub fn digital_number<const NOISE: bool>(p: &SensorParams, e: f32, index: u32) -> u32 {
    let mut e = e;
    if NOISE {
        let (g1, g2) = gaussians(index, p.key);
        e = e + e.max(0.0).sqrt() * g1 + p.read_noise_e * g2;
    }
    shade::to_index((e * p.dn_per_e + 0.5).floor().min(p.full_dn))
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

/// Quantizes `L` irradiance values of consecutive pixels from camera pixel `index` into `out`
/// (up to `L` of them).
#[inline(always)]
fn quantize_lanes<const NOISE: bool, T: Dn>(
    p: &SensorParams,
    e: &[f32; L],
    index: u32,
    out: &mut [T],
) {
    let mut v = [0u32; L];
    for l in 0..L {
        v[l] = digital_number::<NOISE>(p, e[l], index.wrapping_add(l as u32));
    }
    for (o, v) in out.iter_mut().zip(v) {
        *o = T::from_dn(v);
    }
}

/// Multiplies `L` irradiance values of consecutive pixels from camera pixel `index` by their
/// vignetting factors (the shader's `VIGNETTING` step; lanes past the image end are left).
#[inline(always)]
fn vignette_lanes(p: &SensorParams, e: &mut [f32; L], index: u32) {
    for (l, e) in e.iter_mut().enumerate() {
        let i = index.wrapping_add(l as u32);
        *e *= vignetting_factor(p, i % p.width, i / p.width);
    }
}

/// Multiplies `L` irradiance values of consecutive pixels from camera pixel `index` by their
/// colour-filter gains (the shader's `GAINS` step, after vignetting).
#[inline(always)]
fn gain_lanes(p: &SensorParams, e: &mut [f32; L], index: u32) {
    for (l, e) in e.iter_mut().enumerate() {
        let i = index.wrapping_add(l as u32);
        *e *= filter_gain(p, i % p.width, i / p.width);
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
    for (g, o) in out.chunks_mut(L).enumerate() {
        let mut e = [0.0f32; L];
        for (l, e) in e.iter_mut().enumerate().take(o.len()) {
            *e = blurred(p, irr, (g * L + l) as u32, y);
        }
        if p.vignetting_on() {
            for (l, e) in e.iter_mut().enumerate() {
                *e *= vignetting_factor(p, (g * L + l) as u32, y);
            }
        }
        if p.gains_on() {
            for (l, e) in e.iter_mut().enumerate() {
                *e *= filter_gain(p, (g * L + l) as u32, y);
            }
        }
        quantize_lanes::<NOISE, T>(p, &e, index0.wrapping_add((g * L) as u32), o);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sensor_row_avx2<const NOISE: bool, T: Dn>(p: &SensorParams, irr: &[f32], y: u32, out: &mut [T]) {
    sensor_row::<NOISE, T>(p, irr, y, out)
}

fn sensor_typed<const NOISE: bool, T: Dn>(p: &SensorParams, irr: &[f32], out: &mut [T]) {
    out.par_chunks_mut(p.width as usize)
        .enumerate()
        .for_each(|(r, row)| {
            let y = p.row0 + r as u32;
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2 (checked just above); it only widens the lanes.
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

#[inline(always)]
fn shaded_chunk<const NOISE: bool, T: Dn>(
    frames: &[(SensorParams, &[[f32; 2]])],
    sp: &ShadeParams,
    samples: &[Vec4],
    index0: u32,
    outs: &mut [&mut [T]],
) {
    let k = sp.samples as usize;
    for ((p, profiles), out) in frames.iter().zip(outs.iter_mut()) {
        for (g, (o, s)) in out.chunks_mut(L).zip(samples.chunks(L * k)).enumerate() {
            let mut e = shade::irradiance_lanes(sp, profiles, s);
            if p.vignetting_on() {
                vignette_lanes(p, &mut e, index0.wrapping_add((g * L) as u32));
            }
            if p.gains_on() {
                gain_lanes(p, &mut e, index0.wrapping_add((g * L) as u32));
            }
            quantize_lanes::<NOISE, T>(p, &e, index0.wrapping_add((g * L) as u32), o);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn shaded_chunk_avx2<const NOISE: bool, T: Dn>(
    frames: &[(SensorParams, &[[f32; 2]])],
    sp: &ShadeParams,
    samples: &[Vec4],
    index0: u32,
    outs: &mut [&mut [T]],
) {
    shaded_chunk::<NOISE, T>(frames, sp, samples, index0, outs)
}

fn shaded_typed<const NOISE: bool, T: Dn>(
    frames: &[(SensorParams, &[[f32; 2]])],
    sp: &ShadeParams,
    samples: &[Vec4],
    outs: Vec<&mut [T]>,
) {
    let k = sp.samples as usize;
    let index0 = frames[0].0.row0.wrapping_mul(frames[0].0.width);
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
    tasks.into_par_iter().for_each(|(c, s, mut o)| {
        let index0 = index0.wrapping_add((c * CHUNK) as u32);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above); it only widens the lanes.
            unsafe { shaded_chunk_avx2::<NOISE, T>(frames, sp, s, index0, &mut o) };
            return;
        }
        shaded_chunk::<NOISE, T>(frames, sp, s, index0, &mut o)
    });
}

/// Shading and sensor passes in one, without camera blur (the shader's `SHADE_IN` variant),
/// for several frames of one band: frame `k` has parameters `frames[k].0` (radius 0, rows
/// `row0..row0 + rows`) and pattern profiles `frames[k].1`, and its `rows × width` samples go
/// to `outs[k]`. `samples` are the band's (`sp.samples` per pixel).
pub fn sensor_shaded<T: Dn>(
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
        shade::check_profiles(sp, profiles);
    }
    if first.noise == 1 {
        shaded_typed::<true, T>(frames, sp, samples, outs)
    } else {
        shaded_typed::<false, T>(frames, sp, samples, outs)
    }
}
