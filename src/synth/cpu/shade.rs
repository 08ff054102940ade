//! CPU twin of shaders/shade.wgsl: per pixel, the mean over its samples of the blurred pattern
//! (the product of its two 1-D profiles, each interpolated linearly) after the projector's
//! response ([`projector_response`]) times the direct weight, plus ambient light (electrons);
//! chunks of pixels in parallel, [`L`] pixels at a time.
//!
//! The per-pixel math is written once, on scalars ([`pattern_at`], [`accumulate`],
//! [`irradiance`]), in the shader's order; [`irradiance_lanes`] runs it over `L` pixels in
//! branch-free lane loops that LLVM turns into SIMD (AVX2 where the CPU has it). The sensor
//! twin calls it too when it shades and quantizes in one pass (camera blur radius 0, the
//! shader's `SHADE_IN` variant of shaders/sensor.wgsl).

use glam::Vec4;
use rayon::prelude::*;

use crate::synth::params::ShadeParams;

/// Pixels computed together (lanes): 16, two AVX2 registers of f32, so that each step of a
/// pixel's chain of dependent operations (the noise's hashes, `ln`, square roots and angle
/// polynomials) has an independent register beside it while it waits; the same bits at any
/// width, since every lane does its own pixel's operations.
pub const L: usize = 16;

/// The lanes the shading and sensor twins run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lanes {
    /// The compilation target's baseline vectors.
    Portable,
    /// AVX2 (x86-64).
    Avx2,
}

impl Lanes {
    /// The best this CPU has; `GCLS_CPU_PORTABLE` set, or `GCLS_SIMD=portable`, forces the
    /// portable lanes (as for the decode kernel and the ray caster), to test and time them on
    /// an AVX2 machine. Read once.
    pub fn auto() -> Lanes {
        static LANES: std::sync::OnceLock<Lanes> = std::sync::OnceLock::new();
        *LANES.get_or_init(|| {
            let portable = std::env::var_os("GCLS_CPU_PORTABLE").is_some()
                || std::env::var("GCLS_SIMD").is_ok_and(|v| v == "portable");
            if portable {
                Lanes::Portable
            } else {
                Lanes::Avx2.available()
            }
        })
    }

    /// `self`, or [`Lanes::Portable`] where the CPU lacks AVX2.
    pub fn available(self) -> Lanes {
        #[cfg(target_arch = "x86_64")]
        if self == Lanes::Avx2 && std::arch::is_x86_feature_detected!("avx2") {
            return Lanes::Avx2;
        }
        Lanes::Portable
    }
}

/// `a·(1 − t) + b·t`, the shader's `mix`.
#[inline(always)]
pub fn mix(a: f32, b: f32, t: f32) -> f32 {
    a * (1.0 - t) + b * t
}

/// `v` as an integer, for integral `v` in `[0, 2²³)` (the shader's `u32(v)` there); NaN reads
/// as 0 (the shader's value for NaN is the driver's). Adding 2²³ leaves the integer in the
/// mantissa bits, which keeps the conversion in SIMD lanes (a saturating `as` does not).
#[inline(always)]
pub fn to_index(v: f32) -> u32 {
    (v.max(0.0) + 8388608.0).to_bits() - 0x4b00_0000
}

/// Profile samples per projector pixel ([`crate::synth::params::PROFILE_SUBSAMPLES`]), as f32.
const K: f32 = crate::synth::params::PROFILE_SUBSAMPLES as f32;

/// Column pairs of the profiles: `proj_width·K + 1`.
fn column_pairs(p: &ShadeParams) -> usize {
    (p.proj_width * crate::synth::params::PROFILE_SUBSAMPLES) as usize + 1
}

/// The number of column pairs and of row pairs of the profiles ([`pattern_at`]).
#[inline]
pub fn profile_pairs(p: &ShadeParams) -> (usize, usize) {
    let rows = (p.proj_height * crate::synth::params::PROFILE_SUBSAMPLES) as usize + 1;
    (column_pairs(p), rows)
}

/// The column pairs and the row pairs of `profiles` ([`pattern_at`]).
#[inline]
pub fn split_profiles<'a>(
    p: &ShadeParams,
    profiles: &'a [[f32; 2]],
) -> (&'a [[f32; 2]], &'a [[f32; 2]]) {
    profiles.split_at(column_pairs(p))
}

/// The blurred pattern at projector coordinates `(u, v)` (px), 0 outside the frame, from its
/// profiles (`render::pattern_profiles`: `proj_width·K + 1` column pairs, then
/// `proj_height·K + 1` row pairs; [`check_profiles`] holds).
#[inline(always)]
pub fn pattern_at(p: &ShadeParams, profiles: &[[f32; 2]], u: f32, v: f32) -> f32 {
    let (cols, rows) = profiles.split_at(column_pairs(p));
    let l = lookup(p, u, v);
    let a = cols[(l.ix as usize).min(cols.len() - 1)];
    let b = rows[(l.iy as usize).min(rows.len() - 1)];
    l.value(a, b)
}

/// Where [`pattern_at`] reads the profiles, and how it interpolates them.
#[derive(Clone, Copy, Default)]
pub struct Lookup {
    /// Whether `(u, v)` lies inside the projector frame (else the pattern is 0).
    pub inside: bool,
    /// Interpolation weight of the second column sample, in [0, 1) for a finite `u`.
    pub tx: f32,
    /// Interpolation weight of the second row sample, in [0, 1) for a finite `v`.
    pub ty: f32,
    /// Column pair index, in `0..=proj_width·K`.
    pub ix: u32,
    /// Row pair index, in `0..=proj_height·K`.
    pub iy: u32,
}

/// The shader's `pattern_at` up to the two profile loads.
#[inline(always)]
pub fn lookup(p: &ShadeParams, u: f32, v: f32) -> Lookup {
    let (w, h) = (p.proj_width as f32, p.proj_height as f32);
    let inside = u >= 0.0 && v >= 0.0 && u < w && v < h;
    // Sample m sits at (m + 0.5) / K px; u·K is exact (K is a power of two).
    let (px, py) = (u * K - 0.5, v * K - 0.5);
    let (fx, fy) = (px.floor(), py.floor());
    Lookup {
        inside,
        tx: px - fx,
        ty: py - fy,
        // Pair index floor(p) + 1 in 0..=size·K, as the shader's u32(clamp(..)).
        ix: to_index((fx + 1.0).min(w * K)),
        iy: to_index((fy + 1.0).min(h * K)),
    }
}

impl Lookup {
    /// The pattern from the column pair `a` and the row pair `b`: the shader's `pattern_at`
    /// after its loads.
    #[inline(always)]
    pub fn value(&self, a: [f32; 2], b: [f32; 2]) -> f32 {
        let value = mix(a[0], a[1], self.tx) * mix(b[0], b[1], self.ty);
        if self.inside {
            value
        } else {
            0.0
        }
    }
}

/// Panics unless `profiles` holds the pairs [`pattern_at`] indexes.
pub fn check_profiles(p: &ShadeParams, profiles: &[[f32; 2]]) {
    assert_eq!(
        profiles.len(),
        ((p.proj_width + p.proj_height) * crate::synth::params::PROFILE_SUBSAMPLES + 2) as usize,
        "pattern profiles"
    );
}

/// The projector's response to the blurred pattern level `level` (the shader's `GAMMA`
/// step): `level^gamma`, 0 for 0; `level` itself at gamma 1.
#[inline(always)]
pub fn projector_response(p: &ShadeParams, level: f32) -> f32 {
    if p.gamma == 1.0 {
        level
    } else if level > 0.0 {
        level.powf(p.gamma)
    } else {
        0.0
    }
}

/// Adds sample `s`, whose pattern value (after [`projector_response`]) is `pattern`, to a
/// pixel's `(direct, ambient)` sums, as the shader's loop body.
#[inline(always)]
pub fn accumulate(p: &ShadeParams, pattern: f32, s: Vec4, sums: &mut (f32, f32)) {
    let light = p.black_level + (1.0 - p.black_level) * pattern;
    sums.0 += if s.z > 0.0 { s.z * light } else { 0.0 };
    sums.1 += s.w;
}

/// A pixel's irradiance (electrons) from its `(direct, ambient)` sums.
#[inline(always)]
pub fn irradiance(p: &ShadeParams, sums: (f32, f32)) -> f32 {
    (sums.0 * p.white_e + sums.1 * p.ambient_e) / p.samples as f32
}

/// The irradiance of the `L` pixels whose samples (`p.samples` each) start `samples`; pixels
/// past its end read as misses (all zero).
#[inline(always)]
pub fn irradiance_lanes(p: &ShadeParams, profiles: &[[f32; 2]], samples: &[Vec4]) -> [f32; L] {
    let k = p.samples as usize;
    let (cols, rows) = profiles.split_at(column_pairs(p));
    let (w, h) = (p.proj_width as f32, p.proj_height as f32);
    let mut sums = [(0.0f32, 0.0f32); L];
    for j in 0..k {
        // Sample j of every lane, transposed into lane arrays, then shaded in lane loops
        // (the steps of `lookup`, the profile loads, `Lookup::value` and `accumulate`).
        let (mut u, mut v, mut direct, mut ambient) = ([0.0f32; L], [0.0; L], [0.0; L], [0.0; L]);
        if let (1, Ok(group)) = (k, <&[Vec4; L]>::try_from(samples)) {
            // One sample per pixel, a whole group: straight loads.
            for l in 0..L {
                let s = group[l];
                (u[l], v[l], direct[l], ambient[l]) = (s.x, s.y, s.z, s.w);
            }
        } else {
            for l in 0..L {
                if let Some(s) = samples.get(l * k + j) {
                    (u[l], v[l], direct[l], ambient[l]) = (s.x, s.y, s.z, s.w);
                }
            }
        }
        let (mut tx, mut ty, mut ix, mut iy) = ([0.0f32; L], [0.0f32; L], [0u32; L], [0u32; L]);
        for l in 0..L {
            let (px, py) = (u[l] * K - 0.5, v[l] * K - 0.5);
            let (fx, fy) = (px.floor(), py.floor());
            (tx[l], ty[l]) = (px - fx, py - fy);
            ix[l] = to_index((fx + 1.0).min(w * K));
            iy[l] = to_index((fy + 1.0).min(h * K));
        }
        let (mut a, mut b) = ([[0.0f32; 2]; L], [[0.0f32; 2]; L]);
        for l in 0..L {
            a[l] = cols[(ix[l] as usize).min(cols.len() - 1)];
            b[l] = rows[(iy[l] as usize).min(rows.len() - 1)];
        }
        let mut pattern = [0.0f32; L];
        for l in 0..L {
            let inside = u[l] >= 0.0 && v[l] >= 0.0 && u[l] < w && v[l] < h;
            let value = mix(a[l][0], a[l][1], tx[l]) * mix(b[l][0], b[l][1], ty[l]);
            pattern[l] = if inside { value } else { 0.0 };
        }
        if p.gamma != 1.0 {
            for x in pattern.iter_mut() {
                *x = projector_response(p, *x);
            }
        }
        for l in 0..L {
            let s = Vec4::new(u[l], v[l], direct[l], ambient[l]);
            accumulate(p, pattern[l], s, &mut sums[l]);
        }
    }
    let mut out = [0.0f32; L];
    for l in 0..L {
        out[l] = irradiance(p, sums[l]);
    }
    out
}

/// Pixels per parallel task.
const CHUNK: usize = 4096;

#[inline(always)]
fn shade_chunk(p: &ShadeParams, profiles: &[[f32; 2]], samples: &[Vec4], out: &mut [f32]) {
    let k = p.samples as usize;
    for (o, s) in out.chunks_mut(L).zip(samples.chunks(L * k)) {
        let e = irradiance_lanes(p, profiles, s);
        o.copy_from_slice(&e[..o.len()]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn shade_chunk_avx2(p: &ShadeParams, profiles: &[[f32; 2]], samples: &[Vec4], out: &mut [f32]) {
    shade_chunk(p, profiles, samples, out)
}

/// Irradiance (electrons) of every pixel of the band whose samples are `samples`.
pub fn shade(p: &ShadeParams, samples: &[Vec4], profiles: &[[f32; 2]]) -> Vec<f32> {
    check_profiles(p, profiles);
    let k = p.samples as usize;
    let mut out = vec![0.0f32; samples.len() / k];
    let lanes = Lanes::auto();
    out.par_chunks_mut(CHUNK)
        .zip(samples.par_chunks(CHUNK * k))
        .for_each(|(out, samples)| {
            #[cfg(target_arch = "x86_64")]
            if lanes == Lanes::Avx2 {
                // SAFETY: `Lanes::Avx2` only where the CPU has AVX2. AVX2 only widens the lanes
                // (no FMA contraction), so the results are those of `shade_chunk`.
                unsafe { shade_chunk_avx2(p, profiles, samples, out) };
                return;
            }
            shade_chunk(p, profiles, samples, out)
        });
    out
}

/// Adds the once-reflected pattern light of the bounce samples (`n` a pixel, `(u px, v px,
/// weight, 0)`, [`crate::synth::cpu::interreflect`]) to the irradiance `irr` of the band
/// (the shader's `BOUNCES` step): `white_e · Σ w·(b + (1 − b)·P(u, v)^γ)` over the samples with
/// a positive weight. Pixels in parallel.
pub fn add_bounces(
    p: &ShadeParams,
    bounces: &[Vec4],
    n: usize,
    profiles: &[[f32; 2]],
    irr: &mut [f32],
) {
    check_profiles(p, profiles);
    assert_eq!(bounces.len(), irr.len() * n, "bounce samples");
    irr.par_iter_mut()
        .zip(bounces.par_chunks(n))
        .for_each(|(e, b)| {
            let mut sum = 0.0f32;
            for s in b {
                let level = projector_response(p, pattern_at(p, profiles, s.x, s.y));
                let light = p.black_level + (1.0 - p.black_level) * level;
                sum += if s.z > 0.0 { s.z * light } else { 0.0 };
            }
            *e += sum * p.white_e;
        });
}
