//! CPU twin of shaders/subsurface.wgsl: the subsurface spread of a band's irradiance
//! (`[material] subsurface`), `E' = (1 − fraction)·E + fraction·S(E)`, with `S` the normalised
//! separable spread along rows, then columns, each tap weighing `exp(−d²/(2σ²))` by the 3-D
//! distance `d` between the pixels' surface points (the pixel-centre truth of the geometry
//! pass); pixels without a hit weigh nothing and keep their irradiance. The same operations
//! in the same order as the shader, the exponential included (`exp_spread`, a polynomial).
//!
//! The band's surface points are laid out once per band ([`Spread::new`]) as padded rows of
//! x, y, z and hit, so that [`L`] neighbouring pixels of a row take each tap from contiguous
//! memory: both passes run on L lanes along the row ([`Lanes`]: AVX2 where the CPU has it, else
//! the baseline's vectors; both give the same bits), rows in parallel. The frames of a band
//! share the layout.

use glam::Vec4;
use rayon::prelude::*;

use crate::synth::cpu::shade::Lanes;
use crate::synth::params::{SubsurfaceParams, MASK_HIT};

/// Pixels spread together (lanes along a row).
const L: usize = 8;

/// Whether the truth vector `t` (the first of a pixel's three) is a hit.
#[inline(always)]
fn is_hit(t: Vec4) -> bool {
    t.w.to_bits() & MASK_HIT != 0
}

/// e^x for x ≤ 0 (the shader's `exp_spread`): 2^(x log2 e) split into 2^i (exponent bits)
/// and 2^f, f in [0, 1), by the degree-5 polynomial of the decode kernel's `exp_poly`
/// (relative error < 2e-7), with separate multiplies and adds; the exponent is clamped to
/// [-126, 126]. floor(y) comes from rounding by the magic number 1.5·2^23 (exact for
/// |y| < 2^22), whose bits then hold the integer: vector instructions on any x86-64, where
/// `floor` and `as i32` would be scalar calls or saturating conversions.
#[inline(always)]
fn exp_spread(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    let y = (x * std::f32::consts::LOG2_E).clamp(-126.0, 126.0);
    let nearest = (y + MAGIC) - MAGIC;
    let i = nearest - if nearest > y { 1.0 } else { 0.0 };
    let f = y - i;
    let i_bits = ((i + MAGIC).to_bits() as i32 - MAGIC.to_bits() as i32) + 127;
    let mut q = f * 0.001_895_107_3 + 0.008_946_215;
    q = f * q + 0.055_863_284;
    q = f * q + 0.240_140_77;
    q = f * q + 0.693_154_63;
    q = f * q + 0.999_999_9;
    q * f32::from_bits((i_bits as u32) << 23)
}

/// A band's surface points for the spread: rows of `stride` values, pixel x of row y at
/// `y * stride + reach + x`, with `reach` values of padding (no hit) on the left and at least
/// `reach + L` on the right.
pub struct Spread<'a> {
    p: &'a SubsurfaceParams,
    stride: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// All-ones where the pixel is a hit.
    hit: Vec<u32>,
}

impl<'a> Spread<'a> {
    /// Lays out the band's truth vectors (three a pixel, as the geometry pass writes them).
    pub fn new(p: &'a SubsurfaceParams, truth: &[Vec4]) -> Self {
        let (w, rows, r) = (p.width as usize, p.rows as usize, p.reach as usize);
        assert_eq!(truth.len(), 3 * w * rows, "band truth");
        let stride = (w + 2 * r + L).next_multiple_of(L);
        let n = stride * rows;
        let (mut x, mut y, mut z, mut hit) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0u32; n]);
        x.par_chunks_mut(stride)
            .zip(y.par_chunks_mut(stride))
            .zip(z.par_chunks_mut(stride))
            .zip(hit.par_chunks_mut(stride))
            .enumerate()
            .for_each(|(row, (((x, y), z), hit))| {
                for c in 0..w {
                    let t = truth[3 * (row * w + c)];
                    if is_hit(t) {
                        (x[r + c], y[r + c], z[r + c], hit[r + c]) = (t.x, t.y, t.z, u32::MAX);
                    }
                }
            });
        Spread {
            p,
            stride,
            x,
            y,
            z,
            hit,
        }
    }

    /// The spread of the band irradiance `irr` (`p.rows × p.width` values, electrons), in
    /// place.
    pub fn apply(&self, irr: &mut [f32]) {
        self.apply_on(Lanes::auto(), irr)
    }

    /// [`Spread::apply`] on the given lanes (where the CPU has them).
    pub fn apply_on(&self, lanes: Lanes, irr: &mut [f32]) {
        let lanes = lanes.available();
        let p = self.p;
        let (w, r, stride) = (p.width as usize, p.reach as usize, self.stride);
        assert_eq!(irr.len(), w * p.rows as usize, "band irradiance");
        // The irradiance in the padded layout, then the rows pass into `rows` (same layout).
        let mut src = vec![0.0f32; self.x.len()];
        src.par_chunks_mut(stride)
            .zip(irr.par_chunks(w))
            .for_each(|(s, e)| s[r..r + w].copy_from_slice(e));
        let mut rows = vec![0.0f32; self.x.len()];
        rows.par_chunks_mut(stride)
            .enumerate()
            .for_each(|(y, out)| self.pass_row(lanes, &src, false, y, out));
        // Columns pass and the mix.
        let mut cols = vec![0.0f32; self.x.len()];
        cols.par_chunks_mut(stride)
            .enumerate()
            .for_each(|(y, out)| self.pass_row(lanes, &rows, true, y, out));
        irr.par_chunks_mut(w).enumerate().for_each(|(y, e)| {
            let o = y * stride + r;
            for (c, e) in e.iter_mut().enumerate() {
                if self.hit[o + c] != 0 {
                    *e = (1.0 - p.fraction) * *e + p.fraction * cols[o + c];
                }
            }
        });
    }

    /// One pass over row `y`: `out` (that row of the padded layout) gets the normalised spread
    /// of `src` along the row, or along the column when `columns`; pixels without a hit get
    /// `src` (the rows pass) or are left to the mix (the columns pass).
    fn pass_row(&self, lanes: Lanes, src: &[f32], columns: bool, y: usize, out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if lanes == Lanes::Avx2 {
            // SAFETY: `Lanes::Avx2` only where the CPU has AVX2 (`Lanes::available`).
            unsafe { self.pass_row_avx2(src, columns, y, out) };
            return;
        }
        let _ = lanes;
        self.pass_row_lanes(src, columns, y, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn pass_row_avx2(&self, src: &[f32], columns: bool, y: usize, out: &mut [f32]) {
        self.pass_row_lanes(src, columns, y, out)
    }

    /// [`Spread::pass_row`] on `[f32; L]` lanes (the compiler vectorises them for the target
    /// features of its caller); every lane does the shader's operations in the shader's order.
    #[inline(always)]
    fn pass_row_lanes(&self, src: &[f32], columns: bool, y: usize, out: &mut [f32]) {
        let p = self.p;
        let (w, r, stride) = (p.width as usize, p.reach as i64, self.stride);
        let s = p.inv_two_sigma2;
        let row0 = y * stride + r as usize;
        for c0 in (0..w).step_by(L) {
            let i = row0 + c0;
            let lanes = |v: &[f32], at: usize| -> [f32; L] { v[at..at + L].try_into().unwrap() };
            let (cx, cy, cz) = (lanes(&self.x, i), lanes(&self.y, i), lanes(&self.z, i));
            let mut sum = [0.0f32; L];
            let mut weights = [0.0f32; L];
            for k in -r..=r {
                let j = if columns {
                    let yy = y as i64 + k;
                    if yy < 0 || yy >= p.rows as i64 {
                        continue;
                    }
                    (yy as usize * stride + r as usize + c0) as i64
                } else {
                    i as i64 + k
                } as usize;
                let (tx, ty, tz) = (lanes(&self.x, j), lanes(&self.y, j), lanes(&self.z, j));
                let hit: [u32; L] = self.hit[j..j + L].try_into().unwrap();
                let v = lanes(src, j);
                for l in 0..L {
                    let (dx, dy, dz) = (tx[l] - cx[l], ty[l] - cy[l], tz[l] - cz[l]);
                    let e = exp_spread(-(dx * dx + dy * dy + dz * dz) * s);
                    let wt = f32::from_bits(e.to_bits() & hit[l]);
                    sum[l] += wt * v[l];
                    weights[l] += wt;
                }
            }
            let hit: [u32; L] = self.hit[i..i + L].try_into().unwrap();
            let v = lanes(src, i);
            let n = L.min(w - c0);
            for l in 0..n {
                out[r as usize + c0 + l] = if hit[l] != 0 {
                    sum[l] / weights[l]
                } else {
                    v[l]
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spread pixel by pixel, as the shader writes it (the reference of the lanes).
    fn spread_scalar(
        p: &SubsurfaceParams,
        truth: &[Vec4],
        src: &[f32],
        columns: bool,
        x: u32,
        y: u32,
    ) -> f32 {
        let i = (y * p.width + x) as usize;
        let c = truth[3 * i];
        let r = p.reach as i32;
        let (mut sum, mut weights) = (0.0f32, 0.0f32);
        for k in -r..=r {
            let j = if columns {
                let yy = y as i32 + k;
                if yy < 0 || yy >= p.rows as i32 {
                    continue;
                }
                yy as usize * p.width as usize + x as usize
            } else {
                let xx = x as i32 + k;
                if xx < 0 || xx >= p.width as i32 {
                    continue;
                }
                (y * p.width) as usize + xx as usize
            };
            let t = truth[3 * j];
            if is_hit(t) {
                let (dx, dy, dz) = (t.x - c.x, t.y - c.y, t.z - c.z);
                let w = exp_spread(-(dx * dx + dy * dy + dz * dz) * p.inv_two_sigma2);
                sum += w * src[j];
                weights += w;
            }
        }
        sum / weights
    }

    fn subsurface_scalar(p: &SubsurfaceParams, truth: &[Vec4], irr: &mut [f32]) {
        let w = p.width as usize;
        let mut rows = vec![0.0f32; irr.len()];
        for i in 0..irr.len() {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            rows[i] = if is_hit(truth[3 * i]) {
                spread_scalar(p, truth, irr, false, x, y)
            } else {
                irr[i]
            };
        }
        for i in 0..irr.len() {
            let (x, y) = ((i % w) as u32, (i / w) as u32);
            if is_hit(truth[3 * i]) {
                irr[i] = (1.0 - p.fraction) * irr[i]
                    + p.fraction * spread_scalar(p, truth, &rows, true, x, y);
            }
        }
    }

    /// The padded lanes give the pixel-by-pixel spread bit for bit, on the AVX2 and the
    /// portable lanes: widths on and off a multiple of L, reaches wider than the band, holes
    /// (no hit, NaN points) and a step.
    #[test]
    fn the_lanes_give_the_bytes_of_the_pixel_by_pixel_spread() {
        let mut h = 12345u32;
        let mut rnd = move || {
            h = crate::synth::cpu::sensor::pcg(h);
            (h >> 8) as f32 / 16_777_216.0
        };
        for (width, rows, reach) in [(37u32, 9u32, 5u32), (16, 4, 19), (8, 30, 3), (3, 2, 7)] {
            let p = SubsurfaceParams {
                width,
                rows,
                reach,
                grid_width: 0,
                fraction: 0.35,
                inv_two_sigma2: 1.0 / (2.0 * 0.7 * 0.7),
                _pad: [0; 2],
            };
            let n = (width * rows) as usize;
            let mut truth = vec![Vec4::ZERO; 3 * n];
            for i in 0..n {
                let (x, y) = ((i as u32 % width) as f32, (i as u32 / width) as f32);
                let step = if x > width as f32 / 2.0 { 3.0 } else { 0.0 };
                truth[3 * i] = if rnd() < 0.15 {
                    Vec4::new(f32::NAN, f32::NAN, f32::NAN, f32::from_bits(0))
                } else {
                    Vec4::new(
                        0.2 * x,
                        0.2 * y,
                        step + 0.05 * rnd(),
                        f32::from_bits(MASK_HIT),
                    )
                };
            }
            let irr: Vec<f32> = (0..n).map(|_| 1000.0 * rnd()).collect();
            let mut b = irr.clone();
            subsurface_scalar(&p, &truth, &mut b);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_ne!(bits(&b), bits(&irr), "{width}x{rows}: nothing spread");
            let spread = Spread::new(&p, &truth);
            for lanes in [Lanes::Avx2, Lanes::Portable] {
                let mut a = irr.clone();
                spread.apply_on(lanes, &mut a);
                assert_eq!(
                    bits(&a),
                    bits(&b),
                    "{width}x{rows}, reach {reach}, {lanes:?}"
                );
            }
        }
    }

    /// `exp_spread` against `exp` in f64: a relative error under 5e-7 over [-4, 0] (the taps
    /// within 2σ, which carry the weight) and under 5e-6 down to -87 (there the rounding of
    /// x·log2 e to f32, half an ulp of |y| up to 126, dominates), and its clamp far out (a tiny
    /// positive weight, never 0 or NaN).
    #[test]
    fn exp_spread_is_the_exponential() {
        let (mut near, mut far_err) = (0.0f64, 0.0f64);
        for k in 0..=200_000 {
            let x = -87.0 * k as f32 / 200_000.0;
            let (got, want) = (exp_spread(x) as f64, (x as f64).exp());
            let e = (got - want).abs() / want;
            if x >= -4.0 {
                near = near.max(e);
            }
            far_err = far_err.max(e);
        }
        assert!(
            near < 5e-7 && far_err < 5e-6,
            "relative error {near:e} / {far_err:e}"
        );
        let far = exp_spread(-1e9);
        assert!(far > 0.0 && far < 1e-37, "{far}");
    }
}
