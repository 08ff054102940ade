//! Spatial quantization error of a segment's length (paper 000, §2).
//!
//! 1-D (§2.1, eq. 1): a segment of true length L = l·r + u + v over pixels of size r, whose
//! end pixels count when more than half covered; with u, v uniform on [0, r] the length error
//! e_q = L_q − L is triangular on [−r, r] (eq. 3), mean 0, variance r²/6.
//!
//! 2-D (§2.2–2.3): for a segment at angle γ to the image's u axis, the geometric approximation
//! e_q ≈ cos γ·e_qx + sin γ·e_qy (eq. 2), with e_qx ~ triang(r_x), e_qy ~ triang(r_y)
//! independent, has variance (cos²γ·r_x² + sin²γ·r_y²)/6 and the pdf of eq. 4. Since a
//! triangle on [−r, r] is the sum of two uniforms on [−r/2, r/2], e_q is the sum of four
//! independent uniforms, whose pdf and CDF have the closed form (a piecewise polynomial)
//! f(x) = Σ_ε (Πε_i)·(x + Σ ε_i a_i)₊^{n−1} / ((n − 1)!·Π 2a_i) over the 2ⁿ sign vectors ε.
//! [`Quantization2d::pdf_eq4`] evaluates eq. 4 by quadrature instead, as a cross-check.
//!
//! The Monte-Carlo of the real process ([`simulate_1d`], [`simulate_2d`]) lays random
//! segments on a pixel grid and counts pixels by the half-covered rule: a pixel counts when
//! its centre lies on the segment (for a segment along a pixel row, "more than half covered"
//! is exactly that).

use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};

/// The triangular pdf triang(r) of eq. 3 at `e`.
pub fn triangular_pdf(e: f64, r: f64) -> f64 {
    if e.abs() >= r {
        0.0
    } else {
        (r - e.abs()) / (r * r)
    }
}

/// Variance of the 1-D length quantization error for pixel size `r`: r²/6.
pub fn variance_1d(r: f64) -> f64 {
    r * r / 6.0
}

/// Variance of the 2-D length quantization error (§2.2): (cos²γ·r_x² + sin²γ·r_y²)/6.
pub fn variance_2d(gamma_rad: f64, rx: f64, ry: f64) -> f64 {
    let (s, c) = gamma_rad.sin_cos();
    (c * c * rx * rx + s * s * ry * ry) / 6.0
}

/// The 2-D quantization error of a segment at angle γ on pixels r_x × r_y, eqs. 2–4.
#[derive(Clone, Debug, Serialize)]
pub struct Quantization2d {
    /// Angle of the segment's image to the u axis (rad).
    pub gamma_rad: f64,
    /// Pixel size (image-plane units, here mm).
    pub rx: f64,
    /// Pixel size along v (image-plane units, here mm).
    pub ry: f64,
    /// Half-widths of the uniform summands (zero widths dropped).
    half_widths: Vec<f64>,
    /// 1 / ((n − 1)!·Π 2a_i) and 1 / (n!·Π 2a_i).
    pdf_norm: f64,
    cdf_norm: f64,
    /// Σ ε_i a_i and Π ε_i for every sign vector.
    corners: Vec<(f64, f64)>,
}

impl Quantization2d {
    /// The error of a segment at `gamma_rad` on pixels `rx` × `ry` (both positive).
    pub fn new(gamma_rad: f64, rx: f64, ry: f64) -> Result<Self> {
        if !(rx > 0.0 && rx.is_finite()) {
            return Err(Error::param(
                "camera.pixel_mm[0]",
                format!("pixel width r_x must be positive, got {rx}"),
            ));
        }
        if !(ry > 0.0 && ry.is_finite()) {
            return Err(Error::param(
                "camera.pixel_mm[1]",
                format!("pixel height r_y must be positive, got {ry}"),
            ));
        }
        if !gamma_rad.is_finite() {
            return Err(Error::param("gamma", "segment angle must be finite"));
        }
        let (s, c) = gamma_rad.sin_cos();
        let ax = 0.5 * c.abs() * rx;
        let ay = 0.5 * s.abs() * ry;
        // A summand narrower than 1e-4 of the widest is dropped: its variance share is below
        // 1e-8, while keeping it would divide the alternating sum by its tiny width.
        let widest = ax.max(ay);
        let half_widths: Vec<f64> = [ax, ax, ay, ay]
            .into_iter()
            .filter(|&a| a > 1e-4 * widest)
            .collect();
        let n = half_widths.len();
        let prod: f64 = half_widths.iter().map(|a| 2.0 * a).product();
        let fact = |k: usize| (1..=k).product::<usize>() as f64;
        let corners = (0..1usize << n)
            .map(|mask| {
                let mut shift = 0.0;
                let mut sign = 1.0;
                for (i, &a) in half_widths.iter().enumerate() {
                    if mask >> i & 1 == 1 {
                        shift += a;
                    } else {
                        shift -= a;
                        sign = -sign;
                    }
                }
                (shift, sign)
            })
            .collect();
        Ok(Quantization2d {
            gamma_rad,
            rx,
            ry,
            pdf_norm: 1.0 / (fact(n - 1) * prod),
            cdf_norm: 1.0 / (fact(n) * prod),
            half_widths,
            corners,
        })
    }

    /// Half the support: the error lies within ±(|cos γ|·r_x + |sin γ|·r_y).
    pub fn half_range(&self) -> f64 {
        self.half_widths.iter().sum()
    }

    /// Variance (§2.2).
    pub fn variance(&self) -> f64 {
        variance_2d(self.gamma_rad, self.rx, self.ry)
    }

    /// The closed-form pdf of eq. 4 at `e`.
    pub fn pdf(&self, e: f64) -> f64 {
        let n = self.half_widths.len() as i32;
        if e.abs() >= self.half_range() {
            return 0.0;
        }
        let s: f64 = self
            .corners
            .iter()
            .map(|&(shift, sign)| {
                let t = e + shift;
                if t > 0.0 {
                    sign * t.powi(n - 1)
                } else {
                    0.0
                }
            })
            .sum();
        (s * self.pdf_norm).max(0.0)
    }

    /// The derivative of the closed-form pdf at `e` (1/mm²): the planner's second-order
    /// correction for a small displacement ([`super::total::SegmentError`]). With two summands
    /// (γ = 0 or 90°, a triangle) it is a step, and 0 at the kinks.
    pub fn pdf_derivative(&self, e: f64) -> f64 {
        let n = self.half_widths.len() as i32;
        if e.abs() >= self.half_range() || n < 2 {
            return 0.0;
        }
        let s: f64 = self
            .corners
            .iter()
            .map(|&(shift, sign)| {
                let t = e + shift;
                if t > 0.0 {
                    sign * t.powi(n - 2)
                } else {
                    0.0
                }
            })
            .sum();
        s * self.pdf_norm * (n - 1) as f64
    }

    /// The closed-form CDF at `e`.
    pub fn cdf(&self, e: f64) -> f64 {
        let h = self.half_range();
        if e <= -h {
            return 0.0;
        }
        if e >= h {
            return 1.0;
        }
        let n = self.half_widths.len() as i32;
        let s: f64 = self
            .corners
            .iter()
            .map(|&(shift, sign)| {
                let t = e + shift;
                if t > 0.0 {
                    sign * t.powi(n)
                } else {
                    0.0
                }
            })
            .sum();
        (s * self.cdf_norm).clamp(0.0, 1.0)
    }

    /// Eq. 4 by quadrature: f(e) = ∫ f_x((e − sin γ·q)/cos γ) f_y(q) dq / |cos γ| with the
    /// triangular pdfs of eq. 3 (Simpson's rule on `steps` intervals, even); for cos γ = 0 the
    /// scaled triangle of e_qy.
    pub fn pdf_eq4(&self, e: f64, steps: usize) -> f64 {
        let (s, c) = self.gamma_rad.sin_cos();
        if c.abs() < 1e-12 {
            return triangular_pdf(e / s.abs(), self.ry) / s.abs();
        }
        if s.abs() < 1e-12 {
            return triangular_pdf(e / c.abs(), self.rx) / c.abs();
        }
        let steps = steps.max(2) & !1;
        let (lo, hi) = (-self.ry, self.ry);
        let h = (hi - lo) / steps as f64;
        let f = |q: f64| triangular_pdf((e - s * q) / c, self.rx) * triangular_pdf(q, self.ry);
        let mut acc = f(lo) + f(hi);
        for k in 1..steps {
            let w = if k % 2 == 1 { 4.0 } else { 2.0 };
            acc += w * f(lo + k as f64 * h);
        }
        acc * h / 3.0 / c.abs()
    }
}

/// The 1-D half-covered rule: the quantized length of [a, b] on pixels [k·r, (k + 1)·r) is r
/// times the number of pixel centres (k + ½)·r inside it.
pub fn quantized_length_1d(a: f64, b: f64, r: f64) -> f64 {
    let first = (a / r - 0.5).ceil();
    let last = (b / r - 0.5).floor();
    r * (last - first + 1.0).max(0.0)
}

/// Length errors of `n` random segments on a 1-D pixel grid of size `r`: start uniform over
/// one pixel, length uniform over [`min_len`, `min_len` + 10·r], quantized by the
/// half-covered rule. Seeded, parallel, the same for a given seed on any thread count.
pub fn simulate_1d(r: f64, min_len: f64, n: usize, seed: u64) -> Vec<f64> {
    chunked(n, seed, |rng| {
        let a = rng.random::<f64>() * r;
        let len = min_len + rng.random::<f64>() * 10.0 * r;
        quantized_length_1d(a, a + len, r) - len
    })
}

/// Length errors of `n` random segments at angle γ on a 2-D grid of r_x × r_y pixels: start
/// uniform over one pixel, length uniform over [`min_len`, 1.5·`min_len`]; the horizontal and
/// vertical extents are quantized by the half-covered rule (§2.2, L_q = √(L_qx² + L_qy²)) and
/// the error is the exact L_q − L, not the approximation of eq. 2.
pub fn simulate_2d(
    gamma_rad: f64,
    rx: f64,
    ry: f64,
    min_len: f64,
    n: usize,
    seed: u64,
) -> Vec<f64> {
    let (s, c) = gamma_rad.sin_cos();
    chunked(n, seed, |rng| {
        let (x0, y0) = (rng.random::<f64>() * rx, rng.random::<f64>() * ry);
        let len = min_len * (1.0 + 0.5 * rng.random::<f64>());
        let (x1, y1) = (x0 + len * c, y0 + len * s);
        let lx = quantized_length_1d(x0.min(x1), x0.max(x1), rx);
        let ly = quantized_length_1d(y0.min(y1), y0.max(y1), ry);
        (lx * lx + ly * ly).sqrt() - len
    })
}

/// Runs `draw` n times over rayon in chunks of 65536 draws, chunk k seeded `seed + k`.
pub(crate) fn chunked(
    n: usize,
    seed: u64,
    draw: impl Fn(&mut rand::rngs::SmallRng) -> f64 + Sync,
) -> Vec<f64> {
    const CHUNK: usize = 1 << 16;
    (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .flat_map_iter(|k| {
            let mut rng = rand::rngs::SmallRng::seed_from_u64(seed.wrapping_add(k as u64));
            // Stopped by a signal: the rest is skipped; the caller's next check returns.
            let m = if crate::interrupt::check().is_err() {
                0
            } else {
                CHUNK.min(n - k * CHUNK)
            };
            (0..m).map(|_| draw(&mut rng)).collect::<Vec<_>>()
        })
        .collect()
}
