//! Displacement error (paper 000, §3): the image error of a point, and of a segment's length,
//! when the sensor's pose is off by small independent zero-mean normal errors
//! e = (dx, dy, dz, δx, δy, δz) (eq. 10).
//!
//! The perturbed projection is Q' = Trans(dx, dy, dz)·Rot(x, δx)·Rot(y, δy)·Rot(z, δz)·Q
//! (eq. 7). To first order in the rotations, Q' = (I + Δ)·Q with the differential transform Δ
//! of §3.1, so a point C = (X, Y, Z) of the camera frame moves to C' = C + δ × C + d, which is
//! linear in e. Its image u = f·X/Z then moves by
//!
//!   e_u = u' − u = f·(Z·ΔX − X·ΔZ) / (Z·(Z + ΔZ)) = N_u / S,
//!
//! exactly (the products ΔX·ΔZ cancel): a ratio of two correlated normals, N_u with mean 0 and
//! S with mean Z² (eqs. 8, 12–16; the paper's f − C3 is our Z). Its pdf is Hinkley's (1969)
//! exact density of a ratio of correlated normals, of which eqs. 17–18 are the case of a
//! zero-mean numerator ([`RatioNormal::pdf`]); it is not assumed Gaussian.
//!
//! A segment's component errors are e_x = e_u2 − e_u1, e_y = e_v2 − e_v1 (§3.3). Under the
//! paper's independence assumption their pdfs are convolutions (eq. 22), and the length error
//! e_d = cos γ·e_x + sin γ·e_y (eq. 23) has the pdf of eq. 24 (again a convolution, with e_x and
//! e_y taken independent). Without the assumption, [`SegmentDisplacement::correlated_sigma`]
//! gives the first-order normal law of e_d with every correlation kept (one pose error moves
//! both end points). [`simulate_exact`] is the Monte-Carlo of the exact, non-linearized
//! perturbed projection.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;

use super::params::{CameraModel, GridOptions, PoseSigma};
use super::stats::GridPdf;

/// A linear form c·e + k of the six pose errors e = (dx, dy, dz, δx, δy, δz).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LinearForm {
    /// Coefficients of the six pose errors.
    pub c: [f64; 6],
    /// Constant term.
    pub k: f64,
}

impl LinearForm {
    /// Variance for independent errors of σ `sigma`.
    pub fn variance(&self, sigma: &[f64; 6]) -> f64 {
        (0..6)
            .map(|i| self.c[i] * self.c[i] * sigma[i] * sigma[i])
            .sum()
    }

    /// Covariance with `other`.
    pub fn covariance(&self, other: &LinearForm, sigma: &[f64; 6]) -> f64 {
        (0..6)
            .map(|i| self.c[i] * other.c[i] * sigma[i] * sigma[i])
            .sum()
    }

    /// The value at `e`.
    pub fn eval(&self, e: &[f64; 6]) -> f64 {
        self.k + (0..6).map(|i| self.c[i] * e[i]).sum::<f64>()
    }
}

/// The linear forms of the first-order perturbed point C' = C + δ × C + d:
/// ΔX = dx + δy·Z − δz·Y, ΔY = dy + δz·X − δx·Z, ΔZ = dz + δx·Y − δy·X.
fn delta_forms(p: [f64; 3]) -> [[f64; 6]; 3] {
    let [x, y, z] = p;
    [
        [1.0, 0.0, 0.0, 0.0, z, -y],
        [0.0, 1.0, 0.0, -z, 0.0, x],
        [0.0, 0.0, 1.0, y, -x, 0.0],
    ]
}

/// Numerator and denominator forms of a point's image errors (eqs. 8–9, 12):
/// e_u = N_u / S, e_v = N_v / S.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct PointForms {
    /// Numerator of e_u.
    pub nu: LinearForm,
    /// Numerator of e_v.
    pub nv: LinearForm,
    /// Common denominator S.
    pub s: LinearForm,
}

impl PointForms {
    /// The forms of camera-frame point `p` (mm, z > 0) for focal length `f` (mm).
    pub fn new(f: f64, p: [f64; 3]) -> Self {
        let [x, y, z] = p;
        let [dx, dy, dz] = delta_forms(p);
        let mut nu = [0.0; 6];
        let mut nv = [0.0; 6];
        let mut s = [0.0; 6];
        for i in 0..6 {
            nu[i] = f * (z * dx[i] - x * dz[i]);
            nv[i] = f * (z * dy[i] - y * dz[i]);
            s[i] = z * dz[i];
        }
        PointForms {
            nu: LinearForm { c: nu, k: 0.0 },
            nv: LinearForm { c: nv, k: 0.0 },
            s: LinearForm { c: s, k: z * z },
        }
    }

    /// The ratio laws of e_u and e_v.
    pub fn ratios(&self, sigma: &[f64; 6]) -> (RatioNormal, RatioNormal) {
        (
            RatioNormal::of(&self.nu, &self.s, sigma),
            RatioNormal::of(&self.nv, &self.s, sigma),
        )
    }
}

/// W = F/S for jointly normal F ~ N(μ_f, σ_f²), S ~ N(μ_s, σ_s²) with correlation ρ.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RatioNormal {
    /// Mean of F.
    pub mu_f: f64,
    /// Standard deviation of F.
    pub sigma_f: f64,
    /// Mean of S.
    pub mu_s: f64,
    /// Standard deviation of S.
    pub sigma_s: f64,
    /// Correlation of F and S.
    pub rho: f64,
}

impl RatioNormal {
    /// The law of `f / s` for pose errors of σ `sigma`.
    pub fn of(f: &LinearForm, s: &LinearForm, sigma: &[f64; 6]) -> Self {
        let (vf, vs) = (f.variance(sigma), s.variance(sigma));
        let (sf, ss) = (vf.sqrt(), vs.sqrt());
        let rho = if sf > 0.0 && ss > 0.0 {
            (f.covariance(s, sigma) / (sf * ss)).clamp(-1.0, 1.0)
        } else {
            0.0
        };
        RatioNormal {
            mu_f: f.k,
            sigma_f: sf,
            mu_s: s.k,
            sigma_s: ss,
            rho,
        }
    }

    /// First-order (delta-method) standard deviation of F/S about μ_f/μ_s.
    pub fn sigma_linear(&self) -> f64 {
        let r = self.mu_f / self.mu_s;
        let v = self.sigma_f * self.sigma_f - 2.0 * r * self.rho * self.sigma_f * self.sigma_s
            + r * r * self.sigma_s * self.sigma_s;
        v.max(0.0).sqrt() / self.mu_s.abs()
    }

    /// Hinkley's exact density of F/S at `w` (eqs. 17–18 for μ_f = 0; ρ clamped to
    /// |ρ| ≤ 1 − 1e-12). A zero σ_s gives the normal law of F/μ_s.
    pub fn pdf(&self, w: f64) -> f64 {
        self.density()(w)
    }

    /// [`RatioNormal::pdf`] as a closure with the terms that do not depend on w computed once
    /// (the planner tabulates it at every grid point).
    pub fn density(&self) -> impl Fn(f64) -> f64 {
        let (mx, sx, my, sy) = (self.mu_f, self.sigma_f, self.mu_s, self.sigma_s);
        let rho = self.rho.clamp(-1.0 + 1e-12, 1.0 - 1e-12);
        let q = 1.0 - rho * rho;
        let pi = std::f64::consts::PI;
        let (ix2, iy2, ixy) = (1.0 / (sx * sx), 1.0 / (sy * sy), 1.0 / (sx * sy));
        let c = mx * mx * ix2 - 2.0 * rho * mx * my * ixy + my * my * iy2;
        let k1 = 1.0 / ((2.0 * pi).sqrt() * sx * sy);
        let k2 = q.sqrt() / (pi * sx * sy) * (-c / (2.0 * q)).exp();
        let sq = q.sqrt();
        let kind = if sx == 0.0 {
            0
        } else if sy == 0.0 {
            1
        } else {
            2
        };
        move |w: f64| match kind {
            0 => 0.0,
            1 => super::stats::normal_pdf(w, mx / my, sx / my.abs()),
            _ => {
                let a2 = w * w * ix2 - 2.0 * rho * w * ixy + iy2;
                let a = a2.sqrt();
                let b = mx * w * ix2 - rho * (mx + my * w) * ixy + my * iy2;
                let d = ((b * b - c * a2) / (2.0 * q * a2)).exp();
                let erf_part = libm::erf(b / (sq * a) / std::f64::consts::SQRT_2);
                k1 * b * d / (a2 * a) * erf_part + k2 / a2
            }
        }
    }

    /// The pdf tabulated over μ_f/μ_s ± `grid.half_width_sigmas` first-order σ, or a delta
    /// when σ_f = 0.
    pub fn grid(&self, grid: &GridOptions) -> GridPdf {
        let m = self.mu_f / self.mu_s;
        let s = self.sigma_linear();
        if self.sigma_f == 0.0 || s == 0.0 {
            return GridPdf::delta(m);
        }
        let h = grid.half_width_sigmas * s;
        GridPdf::from_fn(m - h, m + h, grid.points, self.density())
    }
}

/// The displacement error of a segment between camera-frame points `p1`, `p2`.
#[derive(Clone, Debug, Serialize)]
pub struct SegmentDisplacement {
    /// The image-error forms of the two end points.
    pub forms: [PointForms; 2],
    /// Laws of e_u1, e_v1, e_u2, e_v2.
    pub points: [(RatioNormal, RatioNormal); 2],
    /// Image angle γ of the segment (p1 → p2) to the u axis (rad).
    pub gamma_rad: f64,
    /// Image length (mm on the image plane).
    pub image_length_mm: f64,
    sigma: [f64; 6],
}

impl SegmentDisplacement {
    /// The segment p1 → p2 seen by `camera` under pose errors `pose`.
    pub fn new(camera: &CameraModel, pose: &PoseSigma, p1: [f64; 3], p2: [f64; 3]) -> Self {
        let f = camera.focal_mm;
        let sigma = pose.as_array();
        let forms = [PointForms::new(f, p1), PointForms::new(f, p2)];
        let points = [forms[0].ratios(&sigma), forms[1].ratios(&sigma)];
        let (u1, v1) = (f * p1[0] / p1[2], f * p1[1] / p1[2]);
        let (u2, v2) = (f * p2[0] / p2[2], f * p2[1] / p2[2]);
        SegmentDisplacement {
            forms,
            points,
            gamma_rad: (v2 - v1).atan2(u2 - u1),
            image_length_mm: (u2 - u1).hypot(v2 - v1),
            sigma,
        }
    }

    /// Eq. 22 under independence: the pdfs of e_x = e_u2 − e_u1 and e_y = e_v2 − e_v1.
    pub fn component_pdfs(&self, grid: &GridOptions) -> (GridPdf, GridPdf) {
        let n = grid.points;
        let u1 = self.points[0].0.grid(grid).scaled(-1.0);
        let v1 = self.points[0].1.grid(grid).scaled(-1.0);
        let u2 = self.points[1].0.grid(grid);
        let v2 = self.points[1].1.grid(grid);
        (u2.convolve(&u1, n), v2.convolve(&v1, n))
    }

    /// Eq. 24 under independence: the pdf of e_d = cos γ·e_x + sin γ·e_y.
    pub fn length_pdf(&self, grid: &GridOptions) -> GridPdf {
        let (ex, ey) = self.component_pdfs(grid);
        let (s, c) = self.gamma_rad.sin_cos();
        ex.scaled(c).convolve(&ey.scaled(s), grid.points)
    }

    /// The first-order gradient of e_d = cos γ·(e_u2 − e_u1) + sin γ·(e_v2 − e_v1) with respect
    /// to the pose errors: one pose error moves both end points, so the correlations the
    /// independence assumption drops are kept.
    pub fn gradient(&self) -> [f64; 6] {
        let (s, c) = self.gamma_rad.sin_cos();
        let mut g = [0.0; 6];
        for (k, sign) in [(0usize, -1.0), (1, 1.0)] {
            let pf = &self.forms[k];
            let z2 = pf.s.k;
            for i in 0..6 {
                g[i] += sign * (c * pf.nu.c[i] + s * pf.nv.c[i]) / z2;
            }
        }
        g
    }

    /// σ of e_d without the independence assumption (first order).
    pub fn correlated_sigma(&self) -> f64 {
        let g = self.gradient();
        (0..6)
            .map(|i| g[i] * g[i] * self.sigma[i] * self.sigma[i])
            .sum::<f64>()
            .sqrt()
    }

    /// σ of e_d under independence (first order): the end points' and components' variances
    /// added.
    pub fn independent_sigma(&self) -> f64 {
        let (s, c) = self.gamma_rad.sin_cos();
        let v: f64 = self
            .points
            .iter()
            .map(|(u, v)| c * c * u.sigma_linear().powi(2) + s * s * v.sigma_linear().powi(2))
            .sum();
        v.sqrt()
    }

    /// Correlation of e_u1 and e_u2 (first order), the quantity of the paper's Fig. 7.
    pub fn endpoint_correlation_u(&self) -> f64 {
        let a = scaled_form(&self.forms[0].nu, 1.0 / self.forms[0].s.k);
        let b = scaled_form(&self.forms[1].nu, 1.0 / self.forms[1].s.k);
        let (va, vb) = (a.variance(&self.sigma), b.variance(&self.sigma));
        if va == 0.0 || vb == 0.0 {
            return 0.0;
        }
        a.covariance(&b, &self.sigma) / (va * vb).sqrt()
    }
}

fn scaled_form(f: &LinearForm, s: f64) -> LinearForm {
    LinearForm {
        c: f.c.map(|v| v * s),
        k: f.k * s,
    }
}

/// The exact perturbed image (u', v') (mm) of camera-frame point `p`:
/// C' = Rot_x(δx)·Rot_y(δy)·Rot_z(δz)·C + d (eq. 7 without linearization).
pub fn perturbed_image(f: f64, p: [f64; 3], e: &[f64; 6]) -> (f64, f64) {
    let [x, y, z] = p;
    let (sz, cz) = e[5].sin_cos();
    let (x1, y1, z1) = (cz * x - sz * y, sz * x + cz * y, z);
    let (sy, cy) = e[4].sin_cos();
    let (x2, y2, z2) = (cy * x1 + sy * z1, y1, -sy * x1 + cy * z1);
    let (sx, cx) = e[3].sin_cos();
    let (x3, y3, z3) = (x2, cx * y2 - sx * z2, sx * y2 + cx * z2);
    let (xp, yp, zp) = (x3 + e[0], y3 + e[1], z3 + e[2]);
    (f * xp / zp, f * yp / zp)
}

/// What [`simulate_exact`] draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum ExactSample {
    /// The image error e_u of end point 1 alone.
    PointU,
    /// e_d = cos γ·e_x + sin γ·e_y with one pose error for both end points (exact projection).
    SegmentCommonPose,
    /// The same with an independent pose error per end point: the process that eq. 22's
    /// independence assumption describes.
    SegmentIndependentPoses,
    /// The exact length error |p2' − p1'| − |p2 − p1| with one pose error.
    LengthCommonPose,
}

/// Monte-Carlo of the exact perturbed projection: `n` draws of the pose errors, seeded.
pub fn simulate_exact(
    seg: &SegmentDisplacement,
    camera: &CameraModel,
    p: [[f64; 3]; 2],
    what: ExactSample,
    n: usize,
    seed: u64,
) -> Vec<f64> {
    let f = camera.focal_mm;
    let sigma = seg.sigma;
    let (s, c) = seg.gamma_rad.sin_cos();
    let img = |q: [f64; 3]| (f * q[0] / q[2], f * q[1] / q[2]);
    let (a, b) = (img(p[0]), img(p[1]));
    let base_len = (b.0 - a.0).hypot(b.1 - a.1);
    super::quantization::chunked(n, seed, |rng| {
        let mut draw = || -> [f64; 6] {
            let mut e = [0.0; 6];
            for i in 0..6 {
                let z: f64 = StandardNormal.sample(rng);
                e[i] = z * sigma[i];
            }
            e
        };
        match what {
            ExactSample::PointU => perturbed_image(f, p[0], &draw()).0 - a.0,
            ExactSample::SegmentCommonPose => {
                let e = draw();
                let (a2, b2) = (perturbed_image(f, p[0], &e), perturbed_image(f, p[1], &e));
                c * ((b2.0 - b.0) - (a2.0 - a.0)) + s * ((b2.1 - b.1) - (a2.1 - a.1))
            }
            ExactSample::SegmentIndependentPoses => {
                let (e1, e2) = (draw(), draw());
                let (a2, b2) = (perturbed_image(f, p[0], &e1), perturbed_image(f, p[1], &e2));
                c * ((b2.0 - b.0) - (a2.0 - a.0)) + s * ((b2.1 - b.1) - (a2.1 - a.1))
            }
            ExactSample::LengthCommonPose => {
                let e = draw();
                let (a2, b2) = (perturbed_image(f, p[0], &e), perturbed_image(f, p[1], &e));
                (b2.0 - a2.0).hypot(b2.1 - a2.1) - base_len
            }
        }
    })
}

/// Keeps the seeded RNG type in one place.
pub(crate) fn rng(seed: u64) -> rand::rngs::SmallRng {
    rand::rngs::SmallRng::seed_from_u64(seed)
}
