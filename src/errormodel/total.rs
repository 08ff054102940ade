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

/// One setting evaluated.
#[derive(Clone, Debug, Serialize)]
pub struct SettingResult {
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

/// Throughput of [`evaluate`] over `settings` (repeated to at least `min_evaluations`), on
/// all rayon threads and on one.
#[derive(Clone, Debug, Serialize)]
pub struct Throughput {
    pub evaluations: usize,
    pub threads: usize,
    pub wall_s: f64,
    pub settings_per_s: f64,
    pub single_thread_settings_per_s: f64,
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
    let run = |par: bool| -> Result<f64> {
        let t = Instant::now();
        let f = |i: usize| {
            evaluate(
                camera,
                pose,
                &settings[i % settings.len()],
                acceptance,
                grid,
            )
        };
        let sum: f64 = if par {
            (0..n)
                .into_par_iter()
                .map(|i| f(i).map(|r| r.likelihood))
                .collect::<Result<Vec<f64>>>()?
                .iter()
                .sum()
        } else {
            (0..n)
                .map(|i| f(i).map(|r| r.likelihood))
                .collect::<Result<Vec<f64>>>()?
                .iter()
                .sum()
        };
        std::hint::black_box(sum);
        Ok(t.elapsed().as_secs_f64())
    };
    let wall = run(true)?;
    let single = run(false)?;
    Ok(Throughput {
        evaluations: n,
        threads: rayon::current_num_threads(),
        wall_s: wall,
        settings_per_s: n as f64 / wall,
        single_thread_settings_per_s: n as f64 / single,
    })
}
