//! Total error and accuracy (paper 000, §§4–5).
//!
//! The total error of a segment's length is e_t = e_q + e_d (eq. 25), quantization and
//! displacement being independent, with the pdf f_t = f_q ⊛ f_d (eq. 26). The accuracy is
//! 1 − |e_t|/L with L the image length of the segment (eq. 27; eq. 28 gives L from the
//! setting), and a setting is accepted for a tolerance T when
//! P(accuracy ≥ 1 − T) = P(|e_t| ≤ T·L) reaches the threshold Th. The likelihood is evaluated
//! as ∫ f_d(y)·[F_q(T·L − y) − F_q(−T·L − y)] dy with the closed-form quantization CDF, so a
//! setting costs one tabulated displacement pdf (eq. 24) and one sum over its grid.

use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::displacement::SegmentDisplacement;
use super::params::{Acceptance, CameraModel, GridOptions, PoseSigma, SensorSetting};
use super::quantization::Quantization2d;
use super::stats::{normal_cdf, GridPdf};
use crate::error::Result;

/// Eq. 28 for a segment centred on the optical axis (t_x = t_y = 0): the image length of a
/// segment of model length `lw` at distance `d` making the angle β with the optical axis,
/// L = L_w·f·d·sin β / (d² − ¼·L_w²·cos²β) (mm on the image plane).
pub fn image_length_eq28(lw: f64, beta_rad: f64, d: f64, f: f64) -> f64 {
    let (s, c) = beta_rad.sin_cos();
    lw * f * d * s / (d * d - 0.25 * lw * lw * c * c)
}

/// Eq. 27: the accuracy 1 − |e|/L.
pub fn accuracy(e: f64, image_length: f64) -> f64 {
    1.0 - e.abs() / image_length
}

/// P(|e_q + e_d| ≤ a) for e_d with the tabulated pdf `disp` and e_q of `quant`.
pub fn probability_within(disp: &GridPdf, quant: &Quantization2d, a: f64) -> f64 {
    if disp.is_delta() {
        let y = disp.x0;
        return quant.cdf(a - y) - quant.cdf(-a - y);
    }
    let n = disp.p.len();
    let mut s = 0.0;
    for k in 0..n {
        let y = disp.x(k);
        let w = if k == 0 || k == n - 1 { 0.5 } else { 1.0 };
        s += w * disp.p[k] * (quant.cdf(a - y) - quant.cdf(-a - y));
    }
    (s * disp.dx).clamp(0.0, 1.0)
}

/// The total error pdf (eq. 26), tabulated at `n` points over its support.
pub fn total_pdf(disp: &GridPdf, quant: &Quantization2d, n: usize) -> GridPdf {
    let h = quant.half_range();
    let (lo, hi) = if disp.is_delta() {
        (disp.x0 - h, disp.x0 + h)
    } else {
        (disp.x0 - h, disp.x1() + h)
    };
    GridPdf::from_fn(lo, hi, n, |x| {
        if disp.is_delta() {
            return quant.pdf(x - disp.x0);
        }
        let m = disp.p.len();
        let mut s = 0.0;
        for k in 0..m {
            let w = if k == 0 || k == m - 1 { 0.5 } else { 1.0 };
            s += w * disp.p[k] * quant.pdf(x - disp.x(k));
        }
        s * disp.dx
    })
}

/// The planner's evaluation: P(accuracy ≥ 1 − T) of a setting by the paper's model (eq. 24
/// ⊛ eq. 4, eq. 27), without the report's other figures. [`evaluate`] gives the same value.
pub fn likelihood(
    camera: &CameraModel,
    pose: &PoseSigma,
    setting: &SensorSetting,
    acceptance: &Acceptance,
    grid: &GridOptions,
) -> Result<f64> {
    let [p1, p2] = setting.endpoints();
    let seg = SegmentDisplacement::new(camera, pose, p1, p2);
    let quant = Quantization2d::new(seg.gamma_rad, camera.pixel_mm[0], camera.pixel_mm[1])?;
    let disp = seg.length_pdf(grid);
    Ok(probability_within(
        &disp,
        &quant,
        acceptance.tolerance * seg.image_length_mm,
    ))
}

/// One setting evaluated.
#[derive(Clone, Debug, Serialize)]
pub struct SettingResult {
    /// The setting's name.
    pub name: String,
    /// Image length L (mm on the image plane) and in pixels along u.
    pub image_length_mm: f64,
    /// Eq. 28's L for the centred case (the same as the projection when t_x = t_y = 0).
    pub image_length_eq28_mm: f64,
    /// Image angle γ (degrees).
    pub gamma_deg: f64,
    /// σ of the quantization error (mm on the image plane).
    pub sigma_quantization_mm: f64,
    /// σ of e_d under independence (eq. 24's pdf) and first-order with correlations kept.
    pub sigma_displacement_independent_mm: f64,
    /// σ of e_d, first order with correlations kept (mm).
    pub sigma_displacement_correlated_mm: f64,
    /// Correlation of the end points' u errors (Fig. 7).
    pub endpoint_correlation_u: f64,
    /// P(accuracy ≥ 1 − T), the paper's model (independence, eq. 24 ⊛ eq. 4).
    pub likelihood: f64,
    /// The same with the correlated first-order normal displacement.
    pub likelihood_correlated: f64,
    /// likelihood ≥ Th.
    pub accepted: bool,
}

/// Evaluates a sensor setting: displacement pdf (eqs. 17–24), quantization (eq. 4), the
/// likelihood of the accuracy tolerance (eqs. 26–27).
pub fn evaluate(
    camera: &CameraModel,
    pose: &PoseSigma,
    setting: &SensorSetting,
    acceptance: &Acceptance,
    grid: &GridOptions,
) -> Result<SettingResult> {
    let (r, _, _) = evaluate_parts(camera, pose, setting, acceptance, grid)?;
    Ok(r)
}

/// [`evaluate`], also returning the displacement and quantization laws.
pub fn evaluate_parts(
    camera: &CameraModel,
    pose: &PoseSigma,
    setting: &SensorSetting,
    acceptance: &Acceptance,
    grid: &GridOptions,
) -> Result<(SettingResult, GridPdf, Quantization2d)> {
    let [p1, p2] = setting.endpoints();
    let seg = SegmentDisplacement::new(camera, pose, p1, p2);
    let quant = Quantization2d::new(seg.gamma_rad, camera.pixel_mm[0], camera.pixel_mm[1])?;
    let disp = seg.length_pdf(grid);
    let a = acceptance.tolerance * seg.image_length_mm;
    let likelihood = probability_within(&disp, &quant, a);
    let sc = seg.correlated_sigma();
    let likelihood_correlated = if sc > 0.0 {
        let g = GridPdf::from_fn(
            -grid.half_width_sigmas * sc,
            grid.half_width_sigmas * sc,
            grid.points,
            |x| (-0.5 * (x / sc).powi(2)).exp(),
        );
        probability_within(&g, &quant, a)
    } else {
        quant.cdf(a) - quant.cdf(-a)
    };
    let result = SettingResult {
        name: setting.name.clone(),
        image_length_mm: seg.image_length_mm,
        image_length_eq28_mm: image_length_eq28(
            setting.length_mm,
            setting.beta_deg.to_radians(),
            setting.distance_mm,
            camera.focal_mm,
        ),
        gamma_deg: seg.gamma_rad.to_degrees(),
        sigma_quantization_mm: quant.variance().sqrt(),
        sigma_displacement_independent_mm: disp.variance().sqrt(),
        sigma_displacement_correlated_mm: sc,
        endpoint_correlation_u: seg.endpoint_correlation_u(),
        likelihood,
        likelihood_correlated,
        accepted: likelihood >= acceptance.threshold,
    };
    Ok((result, disp, quant))
}

/// A normal CDF helper for reports: P(|N(0, σ²)| ≤ a).
pub fn normal_within(sigma: f64, a: f64) -> f64 {
    if sigma == 0.0 {
        return 1.0;
    }
    normal_cdf(a / sigma) - normal_cdf(-a / sigma)
}

/// Throughput of [`likelihood`] over `settings` (repeated to at least `min_evaluations`), on
/// all rayon threads and on one, per second of wall-clock time and per second of CPU time
/// (`getrusage`: the process for the parallel run, the calling thread for the single one), so
/// that a figure taken on a shared machine can be read both ways.
#[derive(Clone, Debug, Serialize)]
pub struct Throughput {
    /// Evaluations timed.
    pub evaluations: usize,
    /// Rayon threads of the parallel run.
    pub threads: usize,
    /// Wall-clock time of the parallel run (s).
    pub wall_s: f64,
    /// CPU time of the parallel run (s).
    pub cpu_s: f64,
    /// Settings per wall-clock second, in parallel.
    pub settings_per_s: f64,
    /// Settings per CPU second, in parallel.
    pub settings_per_cpu_s: f64,
    /// Wall-clock time on one thread (s).
    pub single_thread_wall_s: f64,
    /// CPU time on one thread (s).
    pub single_thread_cpu_s: f64,
    /// Settings per wall-clock second on one thread.
    pub single_thread_settings_per_s: f64,
    /// Settings per CPU second on one thread.
    pub single_thread_settings_per_cpu_s: f64,
}

/// CPU seconds (user + system) of the process (`thread = false`) or of the calling thread.
pub fn cpu_seconds(thread: bool) -> f64 {
    // SAFETY: getrusage fills the zeroed struct it is given and has no other effect.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    let who = if thread {
        libc::RUSAGE_THREAD
    } else {
        libc::RUSAGE_SELF
    };
    // SAFETY: `u` is a valid, writable rusage.
    if unsafe { libc::getrusage(who, &mut u) } != 0 {
        return f64::NAN;
    }
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

/// Times the likelihood evaluation (the planner's inner loop).
pub fn throughput(
    camera: &CameraModel,
    pose: &PoseSigma,
    settings: &[SensorSetting],
    acceptance: &Acceptance,
    grid: &GridOptions,
    min_evaluations: usize,
) -> Result<Throughput> {
    let n = min_evaluations.max(settings.len());
    let f = |i: usize| {
        crate::interrupt::check()?;
        likelihood(
            camera,
            pose,
            &settings[i % settings.len()],
            acceptance,
            grid,
        )
    };
    let (t, c) = (Instant::now(), cpu_seconds(false));
    let sum: f64 = (0..n)
        .into_par_iter()
        .map(f)
        .collect::<Result<Vec<f64>>>()?
        .iter()
        .sum();
    let (wall, cpu) = (t.elapsed().as_secs_f64(), cpu_seconds(false) - c);
    let (t, c) = (Instant::now(), cpu_seconds(true));
    let sum1: f64 = (0..n).map(f).collect::<Result<Vec<f64>>>()?.iter().sum();
    let (wall1, cpu1) = (t.elapsed().as_secs_f64(), cpu_seconds(true) - c);
    std::hint::black_box(sum + sum1);
    Ok(Throughput {
        evaluations: n,
        threads: rayon::current_num_threads(),
        wall_s: wall,
        cpu_s: cpu,
        settings_per_s: n as f64 / wall,
        settings_per_cpu_s: n as f64 / cpu,
        single_thread_wall_s: wall1,
        single_thread_cpu_s: cpu1,
        single_thread_settings_per_s: n as f64 / wall1,
        single_thread_settings_per_cpu_s: n as f64 / cpu1,
    })
}

/// The total error of one segment as the planner evaluates it, per facet and view: the
/// quantization of eq. 4 ⊛ the displacement normal with the correlations kept
/// ([`SegmentDisplacement::correlated_sigma`]; the independence assumption of eq. 24
/// overestimates a short segment's spread by orders of magnitude, docs/errormodel.md, and
/// costs a tabulated pdf per setting). All lengths are on the image plane, in the camera
/// model's units.
#[derive(Clone, Debug)]
pub struct SegmentError {
    /// The quantization law of the segment's image.
    pub quant: Quantization2d,
    /// σ of the displacement error (first order, correlated).
    pub sigma_displacement: f64,
    /// The image length L of the segment.
    pub image_length: f64,
}

/// σ of the displacement below this fraction of the quantization's half-range: the
/// second-order expansion P ≈ G(a) + σ²·f_q′(a) replaces the integral (its error is of order
/// (σ/h)⁴, below 1e-4 here).
const TAYLOR_SIGMA_FRACTION: f64 = 0.1;

impl SegmentError {
    /// The law of the segment with camera-frame end points `p1`, `p2` (in front of the camera).
    pub fn new(camera: &CameraModel, pose: &PoseSigma, p1: [f64; 3], p2: [f64; 3]) -> Result<Self> {
        let seg = SegmentDisplacement::new(camera, pose, p1, p2);
        let quant = Quantization2d::new(seg.gamma_rad, camera.pixel_mm[0], camera.pixel_mm[1])?;
        Ok(SegmentError {
            quant,
            sigma_displacement: seg.correlated_sigma(),
            image_length: seg.image_length_mm,
        })
    }

    /// P(|e_q + e_d| ≤ a): E_d[F_q(a − e_d) − F_q(−a − e_d)], by the second-order expansion
    /// in σ_d when σ_d is small against the quantization, else by Simpson's rule over the
    /// quantization's support (64 intervals) with the normal CDF.
    pub fn probability_within(&self, a: f64) -> f64 {
        if a <= 0.0 {
            return 0.0;
        }
        let q = &self.quant;
        let s = self.sigma_displacement;
        let h = q.half_range();
        let g = q.cdf(a) - q.cdf(-a);
        if s == 0.0 {
            return g;
        }
        if s <= TAYLOR_SIGMA_FRACTION * h {
            // H(y) = F_q(a − y) − F_q(−a − y); E[H(e_d)] ≈ H(0) + σ²/2·H″(0), H″(0) = 2·f_q′(a).
            return (g + s * s * q.pdf_derivative(a)).clamp(0.0, 1.0);
        }
        let n = 64;
        let dx = 2.0 * h / n as f64;
        let f = |x: f64| q.pdf(x) * (normal_cdf((a - x) / s) - normal_cdf((-a - x) / s));
        let mut acc = f(-h) + f(h);
        for k in 1..n {
            acc += if k % 2 == 1 { 4.0 } else { 2.0 } * f(-h + k as f64 * dx);
        }
        (acc * dx / 3.0).clamp(0.0, 1.0)
    }

    /// The smallest a with P(|e_q + e_d| ≤ a) ≥ `confidence` (image-plane units): Newton steps
    /// with the slope 2·f_q(a), kept inside a bracket over [0, h + 8σ_d] that shrinks every
    /// step (a bisection where the step leaves it), to 1e-9 of the bracket's width.
    pub fn quantile(&self, confidence: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, self.quant.half_range() + 8.0 * self.sigma_displacement);
        let tol = 1e-9 * hi;
        let mut a = 0.5 * hi;
        for _ in 0..100 {
            let r = self.probability_within(a) - confidence;
            if r >= 0.0 {
                hi = a;
            } else {
                lo = a;
            }
            if hi - lo <= tol {
                return hi;
            }
            let slope = 2.0 * self.quant.pdf(a);
            let next = if slope > 0.0 { a - r / slope } else { f64::NAN };
            if next > lo && next < hi {
                if (next - a).abs() <= tol {
                    return next;
                }
                a = next;
            } else {
                a = 0.5 * (lo + hi);
            }
        }
        hi
    }
}
