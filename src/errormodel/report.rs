//! The error model's report: `report.md` with its pictures (`figures/*.png`, drawn with
//! [`crate::app::plot`]), every figure's data as JSON beside it (`figures/*.json`) and the whole
//! report as `errormodel.json`, assembled in an [`OutputDir`] so a failed run leaves nothing.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{Curve, ErrorModelReport};
use crate::app::plot::{line_chart, Series};
use crate::error::{Error, Result};
use crate::io::OutputDir;

#[derive(Serialize)]
struct Figure<'a> {
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    series: Vec<(&'a str, &'a [(f64, f64)])>,
}

fn figure(
    dir: &Path,
    stem: &str,
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[Curve],
) -> Result<()> {
    let series: Vec<Series> = curves
        .iter()
        .map(|c| Series {
            name: c.name.clone(),
            points: c.points.clone(),
        })
        .collect();
    line_chart(
        &dir.join(format!("{stem}.png")),
        title,
        x_label,
        y_label,
        &series,
        false,
        false,
    )?;
    crate::io::write_json(
        &dir.join(format!("{stem}.json")),
        &Figure {
            title,
            x_label,
            y_label,
            series: curves
                .iter()
                .map(|c| (c.name.as_str(), &c.points[..]))
                .collect(),
        },
    )
}

fn scaled(c: &Curve, sx: f64, sy: f64) -> Curve {
    Curve {
        name: c.name.clone(),
        points: c.points.iter().map(|&(x, y)| (x * sx, y * sy)).collect(),
    }
}

/// Writes the report directory `out`; returns its path.
pub fn write(r: &ErrorModelReport, out: &Path) -> Result<PathBuf> {
    write_into(r, OutputDir::create(out)?)
}

/// Writes the report into `dir` (created before the run, so that an output gcls may not
/// replace is refused before any work) and commits it; returns its path.
pub fn write_into(r: &ErrorModelReport, dir: OutputDir) -> Result<PathBuf> {
    let fig = dir.subdir("figures")?;
    figure(
        &fig,
        "quantization_pdfs",
        "Quantization error pdf by angle (eq. 4, r_x = r_y = 1)",
        "e_q (pixels)",
        "density",
        &r.quantization_curves,
    )?;
    // Image-plane mm → µm for readability.
    let um: Vec<Curve> = r
        .displacement_curves
        .iter()
        .map(|c| scaled(c, 1e3, 1e-3))
        .collect();
    figure(
        &fig,
        "displacement_pdfs",
        "Displacement error of the segment per setting (eq. 24)",
        "e_d (µm on the image plane)",
        "density (1/µm)",
        &um,
    )?;
    let tot: Vec<Curve> = r
        .total_curves
        .iter()
        .map(|c| scaled(c, 1e3, 1e-3))
        .collect();
    figure(
        &fig,
        "total_pdfs",
        "Total error per setting (eq. 26)",
        "e_t (µm on the image plane)",
        "density (1/µm)",
        &tot,
    )?;
    figure(
        &fig,
        "likelihood",
        "Likelihood of the accuracy per setting (eq. 27)",
        "accuracy 1 - T (%)",
        "P(accuracy >= 1 - T)",
        &r.likelihood_curves,
    )?;
    if let Some(s) = &r.synthesis {
        if let Some(first) = s.settings.first() {
            let diag = Curve {
                name: "y = x".into(),
                points: vec![(0.0, 0.0), (1.0, 1.0)],
            };
            let mut pp: Vec<Curve> = first
                .quantities
                .iter()
                .map(|q| Curve {
                    name: q.name.clone(),
                    points: q.pp.clone(),
                })
                .collect();
            pp.push(diag);
            figure(
                &fig,
                "pp",
                &format!("P-P: {} scans against the prediction", first.scans),
                "predicted CDF",
                "empirical CDF",
                &pp,
            )?;
            let mut qq: Vec<Curve> = first
                .quantities
                .iter()
                .map(|q| {
                    let s = q.sigma_predicted_mm.max(1e-12);
                    Curve {
                        name: q.name.clone(),
                        points: q.qq.iter().map(|&(a, b)| (a / s, b / s)).collect(),
                    }
                })
                .collect();
            qq.push(Curve {
                name: "y = x".into(),
                points: vec![(-2.5, -2.5), (2.5, 2.5)],
            });
            figure(
                &fig,
                "qq",
                &format!("Q-Q: {} scans against the prediction", first.scans),
                "predicted quantile / predicted sigma",
                "measured error / predicted sigma",
                &qq,
            )?;
        }
    }
    crate::io::write_json(&dir.path("errormodel.json"), r)?;
    let md = markdown(r);
    let path = dir.path("report.md");
    crate::io::write_atomic(&path, |w| {
        use std::io::Write;
        w.write_all(md.as_bytes()).map_err(|e| Error::io(&path, e))
    })?;
    dir.commit()
}

/// The short summary `gcls errormodel` prints.
pub fn summary(r: &ErrorModelReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "error model: {} settings, likelihood of {:.1} % accuracy:",
        r.settings.len(),
        100.0 * (1.0 - r.config.acceptance.tolerance)
    );
    for x in &r.settings {
        let _ = writeln!(
            s,
            "  {}: L = {:.3} mm, P = {:.3} (correlated: {:.3}) {}",
            x.name,
            x.image_length_mm,
            x.likelihood,
            x.likelihood_correlated,
            if x.accepted { "accepted" } else { "rejected" }
        );
    }
    let t = &r.throughput;
    let _ = writeln!(
        s,
        "likelihood evaluation: {:.0} settings/s on {} threads ({:.0} per CPU-s), {:.0}/s on one ({:.0} per CPU-s), {} evaluations",
        t.settings_per_s,
        t.threads,
        t.settings_per_cpu_s,
        t.single_thread_settings_per_s,
        t.single_thread_settings_per_cpu_s,
        t.evaluations
    );
    let _ = writeln!(
        s,
        "Table 1 chi-square: {:.3} recomputed, {:.3} printed (critical {:.2})",
        r.table1.chi_square, r.table1.printed_chi_square, r.table1.critical
    );
    if let Some(m) = &r.synthesis {
        for st in &m.settings {
            for q in &st.quantities {
                let _ = writeln!(
                    s,
                    "  synthesis {} {}: std {:.4} mm, predicted {:.4} mm, KS {:.3} (crit {:.3}), chi2 {:.2}",
                    st.setting.name, q.name, q.std_mm, q.sigma_predicted_mm, q.ks, q.ks_critical_0_05, q.chi_square.chi_square
                );
            }
        }
    }
    let _ = write!(s, "total {:.1} s", r.total_s);
    s
}

fn markdown(r: &ErrorModelReport) -> String {
    let c = &r.config;
    let mut s = String::new();
    let _ = writeln!(s, "# Error model (paper 000): report\n");
    let _ = writeln!(
        s,
        "Camera: f = {} mm, pixels {} x {} mm, {} x {} px. Pose σ: translation {:?} mm, rotation {:?} rad. \
         Tolerance T = {}, threshold Th = {}. Grid {} points over ±{}σ. Seed {}. Total {:.1} s.\n",
        c.camera.focal_mm,
        c.camera.pixel_mm[0],
        c.camera.pixel_mm[1],
        c.camera.size_px[0],
        c.camera.size_px[1],
        c.pose.translation_mm,
        c.pose.rotation_rad,
        c.acceptance.tolerance,
        c.acceptance.threshold,
        c.grid.points,
        c.grid.half_width_sigmas,
        c.seed,
        r.total_s
    );
    let _ = writeln!(s, "## Spatial quantization (§2)\n");
    let _ = writeln!(s, "![quantization pdfs](figures/quantization_pdfs.png)\n");
    let _ = writeln!(
        s,
        "| γ (°) | samples | variance model (mm²) | variance MC (mm²) | MC mean (mm) | peak (r = 1) | KS | KS crit (α = 0.001) | eq. 4 quadrature vs closed form |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for q in std::iter::once(&r.quantization_1d).chain(&r.quantization_2d) {
        let _ = writeln!(
            s,
            "| {} | {} | {:.4e} | {:.4e} | {:+.2e} | {:.4} | {:.5} | {:.5} | {:.1e} |",
            if std::ptr::eq(q, &r.quantization_1d) {
                "1-D".to_string()
            } else {
                format!("{}", q.gamma_deg)
            },
            q.samples,
            q.model_variance_mm2,
            q.mc_variance_mm2,
            q.mc_mean_mm,
            q.unit_peak,
            q.ks_distance,
            q.ks_critical_0_001,
            q.eq4_quadrature_max_diff
        );
    }
    let _ = writeln!(s, "\n## Displacement (§3)\n");
    let _ = writeln!(s, "![displacement pdfs](figures/displacement_pdfs.png)\n");
    let _ = writeln!(
        s,
        "σ in µm on the image plane; KS critical value (α = 0.001) {:.4}.\n",
        r.displacement
            .first()
            .map(|d| d.ks_critical_0_001)
            .unwrap_or(0.0)
    );
    let _ = writeln!(
        s,
        "| setting | pose σ | point e_u: σ model / MC, KS | eq. 24 (independent): σ model / MC, KS | correlated first order: σ model / MC, KS, MC mean | eq. 24 vs one-pose MC: KS | exact length error: mean, σ |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for d in &r.displacement {
        let _ = writeln!(
            s,
            "| {} | {} | {:.4} / {:.4}, {:.4} | {:.4} / {:.4}, {:.4} | {:.4} / {:.4}, {:.4}, {:+.5} | {:.4} | {:+.5}, {:.4} |",
            d.setting,
            d.pose,
            d.point_sigma_model_mm * 1e3,
            d.point_sigma_mc_mm * 1e3,
            d.point_ks,
            d.independent_sigma_model_mm * 1e3,
            d.independent_sigma_mc_mm * 1e3,
            d.independent_ks,
            d.correlated_sigma_model_mm * 1e3,
            d.correlated_sigma_mc_mm * 1e3,
            d.correlated_ks,
            d.correlated_mean_mc_mm * 1e3,
            d.independent_vs_common_ks,
            d.exact_length_mean_mm * 1e3,
            d.exact_length_sigma_mm * 1e3
        );
    }
    let _ = writeln!(s, "\n## Total error and accuracy (§§4–5)\n");
    let _ = writeln!(s, "![total pdfs](figures/total_pdfs.png)\n");
    let _ = writeln!(s, "![likelihood](figures/likelihood.png)\n");
    let _ = writeln!(
        s,
        "| setting | L (mm, image) | eq. 28 L | γ (°) | σ_q (µm) | σ_d eq. 24 (µm) | σ_d correlated (µm) | ρ(e_u1, e_u2) | P(acc ≥ {:.1} %) | correlated | accepted (Th = {}) | P with σ read as variances |",
        100.0 * (1.0 - c.acceptance.tolerance),
        c.acceptance.threshold
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (x, v) in r.settings.iter().zip(&r.settings_variance_reading) {
        let _ = writeln!(
            s,
            "| {} | {:.4} | {:.4} | {:.1} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {} | {:.3} |",
            x.name,
            x.image_length_mm,
            x.image_length_eq28_mm,
            x.gamma_deg,
            x.sigma_quantization_mm * 1e3,
            x.sigma_displacement_independent_mm * 1e3,
            x.sigma_displacement_correlated_mm * 1e3,
            x.endpoint_correlation_u,
            x.likelihood,
            x.likelihood_correlated,
            if x.accepted { "yes" } else { "no" },
            v.likelihood
        );
    }
    let t = &r.throughput;
    let _ = writeln!(
        s,
        "\nLikelihood evaluation: {} evaluations; {} threads: {:.3} s wall, {:.3} CPU-s ({:.0} settings/s, {:.0} per CPU-s); one thread: {:.3} s wall, {:.3} CPU-s ({:.0} settings/s, {:.0} per CPU-s).\n",
        t.evaluations,
        t.threads,
        t.wall_s,
        t.cpu_s,
        t.settings_per_s,
        t.settings_per_cpu_s,
        t.single_thread_wall_s,
        t.single_thread_cpu_s,
        t.single_thread_settings_per_s,
        t.single_thread_settings_per_cpu_s
    );
    let _ = writeln!(s, "## Table 1 of the paper, recomputed (§6)\n");
    let tb = &r.table1;
    let _ = writeln!(s, "| class | 1 | 2 | 3 | 4 | 5 | 6 | 7 | 8 | 9 | Σ |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    let row = |name: &str, v: &[f64], tot: f64, prec: usize| {
        let mut l = format!("| {name} |");
        for x in v {
            l += &format!(" {x:.prec$} |");
        }
        l + &format!(" {tot:.prec$} |")
    };
    let _ = writeln!(s, "{}", row("O_i", &tb.observed, tb.observed_total, 0));
    let _ = writeln!(s, "{}", row("E_i", &tb.expected, tb.expected_total, 2));
    let _ = writeln!(s, "{}", row("(O−E)²/E", &tb.terms, tb.chi_square, 4));
    let _ = writeln!(
        s,
        "\nχ² recomputed {:.4}, printed {:.3}; critical χ²(0.05, {}) computed {:.3}, printed {:.2}; p = {:.3}.\n",
        tb.chi_square, tb.printed_chi_square, tb.dof, tb.critical, tb.printed_critical, tb.p_value
    );
    if let Some(m) = &r.synthesis {
        let o = &m.options;
        let _ = writeln!(s, "## Monte-Carlo through synthesis (stepped part)\n");
        let _ = writeln!(
            s,
            "{} scans per setting at {} x {} px (on {}), pose σ {:?} mm / {:?} rad, phase randomized: {}, calibration planes {:?} mm ({:.1} % valid); {:.1} s.\n",
            o.scans,
            o.width,
            o.height,
            m.device,
            o.pose.translation_mm,
            o.pose.rotation_rad,
            o.randomize_phase,
            o.calibration_heights_mm,
            100.0 * m.calibration_valid_fraction,
            m.total_s
        );
        if !m.settings.is_empty() {
            let _ = writeln!(s, "![P-P](figures/pp.png)\n\n![Q-Q](figures/qq.png)\n");
        }
        let _ = writeln!(
            s,
            "| setting | quantity | nominal (mm) | nominal-scan error (µm) | measured mean, std (µm) | predicted σ (µm): displacement, noise, quantization r | KS (crit 0.05), p | KS two-point | χ² (dof, crit) | within tol: measured / predicted (two-point) |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|");
        for st in &m.settings {
            for q in &st.quantities {
                // A length with a quantization law is not centred on its nominal scan (that
                // scan is one draw of the quantization, not a bias): no nominal-scan error.
                let nominal_error = if q.quantization_r_mm > 0.0 {
                    "–".to_string()
                } else {
                    format!("{:+.3}", q.nominal_scan_error_mm * 1e3)
                };
                let _ = writeln!(
                    s,
                    "| {} | {} | {:.3} | {} | {:+.3}, {:.3} | {:.3}: {:.3}, {:.4}, {:.1} | {:.3} ({:.3}), {:.3} | {} | {:.2} ({}, {:.2}) | {:.2} / {:.2}{} (±{} µm) |",
                    st.setting.name,
                    q.name,
                    q.nominal_mm,
                    nominal_error,
                    q.mean_mm * 1e3,
                    q.std_mm * 1e3,
                    q.sigma_predicted_mm * 1e3,
                    q.sigma_displacement_mm * 1e3,
                    q.sigma_noise_mm * 1e3,
                    q.quantization_r_mm * 1e3,
                    q.ks,
                    q.ks_critical_0_05,
                    q.ks_p_value,
                    q.ks_two_point
                        .map(|v| format!("{v:.3}"))
                        .unwrap_or_else(|| "–".into()),
                    q.chi_square.chi_square,
                    q.chi_square.dof,
                    q.chi_square.critical_0_05,
                    q.measured_within,
                    q.predicted_within,
                    q.predicted_within_two_point
                        .map(|v| format!(" ({v:.2})"))
                        .unwrap_or_default(),
                    q.tolerance_mm * 1e3
                );
            }
        }
        let _ = writeln!(
            s,
            "\nThe step length has no nominal-scan error (–): with no pose error and no shift, the nominal scan's length error is one draw of the quantization law (its pixel phase), not a bias of the measurement, so the scans' errors are taken about 0 and not about it."
        );
        s.push('\n');
    }
    s
}
