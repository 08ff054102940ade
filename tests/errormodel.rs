//! The error model of paper 000 (src/errormodel): analytic values, agreement with Monte-Carlo
//! runs of the real processes at stated tolerances, Table 1's chi-square, the planner's grid,
//! errors that name the field, and a tiny Monte-Carlo through synthesis.
//!
//! KS tolerances: n samples of the true law exceed the distance √(−ln(α/2)/2)/√n with
//! probability α; with α = 0.001 that is 1.95/√n (0.0020 at 10⁶, 0.0044 at 2·10⁵). Each test
//! adds a stated allowance for what the model approximates on purpose.

mod common;

use gcls::errormodel::displacement::{simulate_exact, ExactSample, SegmentDisplacement};
use gcls::errormodel::params::{Acceptance, CameraModel, GridOptions, PoseSigma, SensorSetting};
use gcls::errormodel::quantization::{self, Quantization2d};
use gcls::errormodel::stats::{self, GridPdf};
use gcls::errormodel::total;
use gcls::errormodel::{self as em, ErrorModelConfig};

fn setting(d: f64, beta: f64, off: [f64; 2], ang: f64) -> SensorSetting {
    SensorSetting {
        name: "test".into(),
        length_mm: 20.0,
        distance_mm: d,
        beta_deg: beta,
        offset_mm: off,
        image_angle_deg: ang,
    }
}

#[test]
fn one_d_variance_is_r_squared_over_six() {
    let r = 0.013;
    assert!((quantization::variance_1d(r) - r * r / 6.0).abs() < 1e-18);
    // The half-covered rule, 10⁶ random segments: the sample variance has a relative SE of
    // √((μ4 − σ⁴)/n)/σ² = √(r⁴/15 − r⁴/36)/(r²/6)/√n ≈ 1.18e-3 at 10⁶; 5 SE allowed.
    let n = 1_000_000;
    let e = quantization::simulate_1d(r, 5.0 * r, n, 3);
    let (m, s) = stats::mean_std(&e);
    let v = s * s;
    assert!(
        (v / (r * r / 6.0) - 1.0).abs() < 5.0 * 1.18e-3,
        "1-D variance {v:e} vs r²/6 = {:e}",
        r * r / 6.0
    );
    assert!(m.abs() < 5.0 * s / (n as f64).sqrt(), "mean {m:e}");
    assert!(
        e.iter().all(|x| x.abs() <= r + 1e-12),
        "error outside [−r, r]"
    );
    // And the KS distance against the triangular CDF.
    let c = em::check_quantization_1d(r, n, 4);
    assert!(
        c.ks_distance < c.ks_critical_0_001,
        "1-D KS {}",
        c.ks_distance
    );
}

#[test]
fn two_d_variance_peak_and_eq4() {
    for deg in [0.0f64, 10.0, 30.0, 45.0, 72.0, 90.0] {
        let g = deg.to_radians();
        let q = Quantization2d::new(g, 0.01, 0.013).unwrap();
        // The closed form's variance, integrated numerically (201-point grid: trapezoid error
        // of a piecewise cubic ≈ 1e-5 relative; 1e-3 allowed).
        let h = q.half_range();
        let grid = GridPdf::from_fn(-h, h, 2001, |e| q.pdf(e));
        let v = grid.variance();
        let want = quantization::variance_2d(g, 0.01, 0.013);
        assert!(
            (v / want - 1.0).abs() < 1e-3,
            "γ {deg}: variance {v:e} vs {want:e}"
        );
        assert!((grid.integral() - 1.0).abs() < 1e-9);
        // Eq. 4 by quadrature equals the closed form (Simpson on 2000 intervals of a
        // piecewise-linear integrand with kinks: ≤ 1e-4 relative to the peak).
        let peak = q.pdf(0.0);
        for k in 0..=40 {
            let e = -h + 2.0 * h * k as f64 / 40.0;
            let d = (q.pdf(e) - q.pdf_eq4(e, 2000)).abs();
            assert!(
                d < 1e-4 * peak,
                "γ {deg}, e {e}: closed {} vs eq. 4 {}",
                q.pdf(e),
                q.pdf_eq4(e, 2000)
            );
        }
        // CDF consistent with the pdf.
        assert!((q.cdf(0.3 * h) - grid.cdf(0.3 * h)).abs() < 1e-5);
    }
    // Fig. 4 (r_x = r_y = 1): triangular peak 1 at 0° and 90°, a bell of peak 2√2/3 = 0.9428
    // at 45°. The peak is not monotone in γ: it falls to 0.932 near 30° and rises again to
    // 0.9428 at 45° (the paper's "decreases from 1 to 0.93" reads the lowest curve).
    let p = |deg: f64| {
        Quantization2d::new(deg.to_radians(), 1.0, 1.0)
            .unwrap()
            .pdf(0.0)
    };
    assert!((p(0.0) - 1.0).abs() < 1e-9);
    assert!((p(90.0) - 1.0).abs() < 1e-6);
    let p45 = p(45.0);
    assert!(
        (p45 - 2.0 * 2f64.sqrt() / 3.0).abs() < 1e-9,
        "45° peak {p45}"
    );
    assert!((0.93..=0.945).contains(&p45));
    let p30 = p(30.0);
    assert!((0.93..0.935).contains(&p30), "30° peak {p30}");
    assert!(p(10.0) > p45 && p30 < p45 && (p(15.0) - p45).abs() < 1e-6);
}

#[test]
fn two_d_closed_form_matches_the_half_covered_rule() {
    // 10⁶ random segments of ≥ 400 px; the model is eq. 2's approximation, whose neglected term
    // (sin γ·e_x − cos γ·e_y)²/(2L) has a mean below (r²/6)/(2·400 r) ≈ 2e-4 px: at a density
    // ≤ 1/px, a CDF shift below 2e-4; 1e-3 allowed on top of the α = 0.001 KS bound.
    for deg in [0.0, 45.0, 70.0] {
        let c = em::check_quantization_2d(deg, 0.01, 0.013, 400.0, 1_000_000, 11).unwrap();
        assert!(
            c.ks_distance < c.ks_critical_0_001 + 1e-3,
            "γ {deg}: KS {} (bound {})",
            c.ks_distance,
            c.ks_critical_0_001 + 1e-3
        );
        assert!((c.mc_variance_mm2 / c.model_variance_mm2 - 1.0).abs() < 0.01);
    }
}

#[test]
fn displacement_pdfs_match_the_exact_projection() {
    let cam = CameraModel::paper();
    let pose = PoseSigma::paper();
    let n = 200_000;
    // Off-axis, tilted: every term of eqs. 8–9 is non-zero.
    let s = setting(300.0, 70.0, [30.0, -20.0], 25.0);
    let c = em::check_displacement(&cam, &pose, "paper", &s, &GridOptions::default(), n, 5);
    // Allowance 0.002: the 512-point grid (interpolation error of a smooth pdf over ±8σ ≈ 1e-4)
    // and the linearized rotation (second-order terms ≈ δ²·Z relative to δ·Z: 3e-4).
    let bound = stats::ks_critical(n, 0.001) + 0.002;
    assert!(c.point_ks < bound, "point e_u: KS {} > {bound}", c.point_ks);
    assert!(
        c.independent_ks < bound,
        "eq. 24 vs independent poses: KS {}",
        c.independent_ks
    );
    assert!(
        c.correlated_ks < bound,
        "correlated normal vs one pose: KS {}",
        c.correlated_ks
    );
    assert!((c.point_sigma_model_mm / c.point_sigma_mc_mm - 1.0).abs() < 0.01);
    // The independence assumption overestimates the spread (Fig. 7: positive correlation).
    let p = s.endpoints();
    let seg = SegmentDisplacement::new(&cam, &pose, p[0], p[1]);
    assert!(seg.endpoint_correlation_u() > 0.0);
    assert!(seg.independent_sigma() > seg.correlated_sigma());
    assert!(c.independent_sigma_mc_mm > c.correlated_sigma_mc_mm);
    // The Hinkley pdf integrates to 1.
    let g = seg.points[0].0.grid(&GridOptions {
        points: 2048,
        half_width_sigmas: 12.0,
    });
    let raw: f64 = (0..g.p.len())
        .map(|k| seg.points[0].0.pdf(g.x(k)))
        .sum::<f64>()
        * g.dx;
    assert!((raw - 1.0).abs() < 1e-6, "∫ pdf = {raw}");
}

#[test]
fn first_order_model_departs_for_large_rotations() {
    // With the paper's figures read as variances (σ_rot = 0.0173 rad), the exact projection's
    // segment error grows a mean (second order in δ) that the zero-mean first-order law lacks;
    // at the standard-deviation reading it is negligible. Seen as a mean of the exact
    // one-pose Monte-Carlo in units of its σ.
    let cam = CameraModel::paper();
    let s = setting(250.0, 90.0, [0.0, 0.0], 0.0);
    let p = s.endpoints();
    let rel_mean = |pose: &PoseSigma| {
        let seg = SegmentDisplacement::new(&cam, pose, p[0], p[1]);
        let e = simulate_exact(&seg, &cam, p, ExactSample::LengthCommonPose, 100_000, 9);
        let (m, sd) = stats::mean_std(&e);
        m / sd
    };
    let small = rel_mean(&PoseSigma::paper());
    let large = rel_mean(&PoseSigma::paper_as_variances());
    // SE of a mean in σ units at 10⁵: 0.0032.
    assert!(small.abs() < 0.02, "σ reading: mean/σ {small}");
    assert!(large.abs() > 0.05, "variance reading: mean/σ {large}");
}

#[test]
fn table1_chi_square_recomputed() {
    let t = stats::table1();
    // Σ (O − E)²/E of the printed frequencies: 4.2145; the paper prints 4.226.
    assert!(
        (t.chi_square - 4.214497).abs() < 1e-5,
        "χ² {}",
        t.chi_square
    );
    assert!((t.chi_square - t.printed_chi_square).abs() < 0.02);
    assert_eq!(t.dof, 6);
    assert!(
        (t.critical - 12.5916).abs() < 1e-3,
        "critical {}",
        t.critical
    );
    assert!(t.chi_square < t.critical);
    assert_eq!(t.observed_total, 50.0);
    assert!((t.expected_total - 49.99).abs() < 1e-9);
    // The survival function against tabulated quantiles.
    assert!((stats::chi_square_sf(3.841459, 1) - 0.05).abs() < 1e-6);
    assert!((stats::chi_square_sf(5.991465, 2) - 0.05).abs() < 1e-6);
    assert!((stats::chi_square_sf(11.0705, 5) - 0.05).abs() < 1e-5);
    assert!((stats::chi_square_critical(0.01, 9) - 21.666).abs() < 1e-2);
    // And the KS p-value: λ = 1.358 gives 0.05.
    let n = 10_000;
    let d = 1.358 / ((n as f64).sqrt() + 0.12 + 0.11 / (n as f64).sqrt());
    assert!((stats::ks_p_value(d, n) - 0.05).abs() < 1e-3);
}

#[test]
fn eq28_and_likelihood() {
    let cam = CameraModel::paper();
    let pose = PoseSigma::paper();
    let acc = Acceptance::default();
    // Eq. 28 is the projection of a centred segment.
    for beta in [30.0, 60.0, 90.0, 120.0] {
        let s = setting(250.0, beta, [0.0, 0.0], 0.0);
        let r = total::evaluate(&cam, &pose, &s, &acc, &GridOptions::default()).unwrap();
        assert!(
            (r.image_length_mm / r.image_length_eq28_mm - 1.0).abs() < 1e-12,
            "β {beta}: {} vs {}",
            r.image_length_mm,
            r.image_length_eq28_mm
        );
    }
    // The planner's 128-point grid against 1024 points over ±10σ: likelihoods within 1e-4
    // (the grids' spacings are 0.13σ and 0.02σ of the end-point errors).
    for s in em::paper_settings() {
        let a = total::evaluate(&cam, &pose, &s, &acc, &GridOptions::default()).unwrap();
        let fine = GridOptions {
            points: 1024,
            half_width_sigmas: 10.0,
        };
        let b = total::evaluate(&cam, &pose, &s, &acc, &fine).unwrap();
        assert!(
            (a.likelihood - b.likelihood).abs() < 1e-4,
            "{}: {} vs {}",
            s.name,
            a.likelihood,
            b.likelihood
        );
        assert!((0.0..=1.0).contains(&a.likelihood));
        // The planner's entry point gives the report's value.
        let p = total::likelihood(&cam, &pose, &s, &acc, &GridOptions::default()).unwrap();
        assert_eq!(p, a.likelihood);
    }
    // The likelihood against a Monte-Carlo of the total error under the model's assumptions
    // (independent poses per end point, e_q from the half-covered rule at the segment's
    // angle): binomial SE √(p(1 − p)/n) ≤ 0.0016 at 10⁵; 5 SE plus 0.002 for the geometric
    // approximation allowed.
    let s = setting(300.0, 80.0, [20.0, 0.0], 35.0);
    let r = total::evaluate(&cam, &pose, &s, &acc, &GridOptions::default()).unwrap();
    let p = s.endpoints();
    let seg = SegmentDisplacement::new(&cam, &pose, p[0], p[1]);
    let n = 100_000;
    let ed = simulate_exact(&seg, &cam, p, ExactSample::SegmentIndependentPoses, n, 21);
    let eq = quantization::simulate_2d(seg.gamma_rad, 0.01, 0.013, 4.0, n, 22);
    let a = acc.tolerance * r.image_length_mm;
    let hit = ed
        .iter()
        .zip(&eq)
        .filter(|(d, q)| (*d + *q).abs() <= a)
        .count() as f64
        / n as f64;
    assert!(
        (hit - r.likelihood).abs() < 5.0 * 0.0016 + 0.002,
        "MC {hit} vs model {}",
        r.likelihood
    );
    // Farther from the optical axis: a wider displacement error (Fig. 11b).
    let on = total::evaluate(
        &cam,
        &pose,
        &setting(400.0, 90.0, [0.0, 0.0], 0.0),
        &acc,
        &GridOptions::default(),
    )
    .unwrap();
    let off = total::evaluate(
        &cam,
        &pose,
        &setting(400.0, 90.0, [40.0, 40.0], 0.0),
        &acc,
        &GridOptions::default(),
    )
    .unwrap();
    assert!(off.sigma_displacement_independent_mm > on.sigma_displacement_independent_mm);
}

#[test]
fn bad_parameters_name_the_field() {
    let msg = |cfg: &ErrorModelConfig| cfg.validate().unwrap_err().to_string();
    let mut c = ErrorModelConfig::default();
    c.pose.translation_mm[0] = -0.1;
    assert!(msg(&c).contains("pose.translation_mm[0]"), "{}", msg(&c));
    let mut c = ErrorModelConfig::default();
    c.pose.rotation_rad[2] = f64::NAN;
    assert!(msg(&c).contains("pose.rotation_rad[2]"));
    let mut c = ErrorModelConfig::default();
    c.camera.pixel_mm[1] = 0.0;
    assert!(msg(&c).contains("camera.pixel_mm[1]"), "{}", msg(&c));
    let mut c = ErrorModelConfig::default();
    c.settings[2].offset_mm = [500.0, 0.0];
    let m = msg(&c);
    assert!(
        m.contains("settings[2].offset_mm") && m.contains("outside the view"),
        "{m}"
    );
    let mut c = ErrorModelConfig::default();
    c.acceptance.tolerance = 0.0;
    assert!(msg(&c).contains("acceptance.tolerance"));
    let mut c = ErrorModelConfig::default();
    if let Some(s) = &mut c.synthesis {
        s.calibration_heights_mm = vec![5.0, 10.0, 20.0];
    }
    assert!(msg(&c).contains("synthesis.calibration_heights_mm"));
    assert!(Quantization2d::new(0.3, -1.0, 1.0)
        .unwrap_err()
        .to_string()
        .contains("camera.pixel_mm[0]"));
}

#[test]
fn cli_writes_the_report_and_refuses_bad_input() {
    let dir = common::tempdir();
    let out = dir.path().join("em");
    let bin = env!("CARGO_BIN_EXE_gcls");
    let st = std::process::Command::new(bin)
        .args([
            "--device",
            "cpu",
            "errormodel",
            "--quick",
            "--scans",
            "0",
            "--quantization-samples",
            "20000",
            "-o",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let stdout = String::from_utf8_lossy(&st.stdout);
    assert!(stdout.contains("settings/s"), "{stdout}");
    for f in [
        "report.md",
        "errormodel.json",
        "figures/quantization_pdfs.png",
        "figures/quantization_pdfs.json",
        "figures/displacement_pdfs.png",
        "figures/total_pdfs.png",
        "figures/likelihood.png",
        "figures/likelihood.json",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("4.2145") && md.contains("4.226"),
        "Table 1 in the report"
    );
    let bad = dir.path().join("bad");
    let st = std::process::Command::new(bin)
        .args([
            "--device",
            "cpu",
            "errormodel",
            "--scans",
            "0",
            "--sigma-translation-mm",
            "-1",
            "-o",
        ])
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!st.status.success());
    let err = String::from_utf8_lossy(&st.stderr);
    assert!(err.contains("pose.translation_mm[0]"), "{err}");
    assert!(!bad.exists(), "no output after a bad parameter");
}

#[test]
fn tiny_monte_carlo_through_synthesis() {
    // 3 scans of the stepped part at 200×150 px (1.06 mm per px at Z = 0): calibrate, perturb
    // the sensor by the paper's σ, synthesize, decode, measure. Checks that every scan's
    // quantities are where the prediction puts them: step height and slot depth within 5
    // predicted σ (plus 1 µm for the decoder's phase-locked residue, README) of the nominal
    // scan's value, the step length within the quantization range ±r plus 5 σ_displacement.
    let mut o = gcls::errormodel::montecarlo::SynthesisOptions::quick();
    o.scans = 3;
    let r = gcls::errormodel::montecarlo::run(&o, 5, common::gpu()).unwrap();
    assert!(
        r.calibration_valid_fraction > 0.8,
        "{}",
        r.calibration_valid_fraction
    );
    let st = &r.settings[0];
    assert_eq!(st.quantities.len(), 3);
    let len = &st.quantities[0];
    // Footprint at the step top (z = 20 mm) of a 200 px camera over the paper rig's field:
    // 0.165·1280/200·(490.19 − 20)/490.19 = 1.013 mm.
    assert!(
        (len.quantization_r_mm - 1.013).abs() < 0.02,
        "r {}",
        len.quantization_r_mm
    );
    for e in &len.errors_mm {
        assert!(
            e.abs() <= len.quantization_r_mm + 5.0 * len.sigma_displacement_mm + 0.01,
            "length error {e}"
        );
    }
    for q in &st.quantities[1..] {
        // The tilt coupling: σ of a height difference is about |Δx|·σ_rot for regions Δx
        // apart (a few µm at 0.0003 rad); the region-mean noise is far smaller.
        assert!(
            q.sigma_displacement_mm > 0.0 && q.sigma_displacement_mm < 0.03,
            "{}: {}",
            q.name,
            q.sigma_displacement_mm
        );
        assert!(
            q.nominal_scan_error_mm.abs() < 0.03,
            "{}: nominal-scan error {}",
            q.name,
            q.nominal_scan_error_mm
        );
        for e in &q.errors_mm {
            let c = e - q.nominal_scan_error_mm;
            assert!(
                c.abs() < 5.0 * q.sigma_predicted_mm + 1e-3,
                "{}: error {c} vs σ {}",
                q.name,
                q.sigma_predicted_mm
            );
        }
    }
}

#[test]
fn the_config_reader_refuses_a_directory_and_a_huge_file() {
    use gcls::errormodel::ErrorModelConfig;
    let dir = tempfile::tempdir().unwrap();
    let e = ErrorModelConfig::load(dir.path())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains(&dir.path().display().to_string()) && e.contains("directory"),
        "{e}"
    );
    let huge = dir.path().join("huge.toml");
    std::fs::File::create(&huge)
        .unwrap()
        .set_len(gcls::limits::MAX_CONFIG_BYTES + 1)
        .unwrap();
    let e = ErrorModelConfig::load(&huge).err().unwrap().to_string();
    assert!(e.contains("huge.toml") && e.contains("more than"), "{e}");
    let good = dir.path().join("good.toml");
    std::fs::write(&good, "seed = 3\n").unwrap();
    assert_eq!(ErrorModelConfig::load(&good).unwrap().seed, 3);
}

/// The planner's segment law (`total::SegmentError`): its probability (second-order expansion
/// for a small displacement, Simpson's rule for a large one) against the convolution on a fine
/// grid, and its quantile inverts it.
#[test]
fn the_planners_segment_law_matches_the_convolution() {
    let cam = CameraModel::paper();
    let [p1, p2] = em::paper_settings()[0].endpoints();
    for (pose, name) in [
        (PoseSigma::paper(), "paper σ: expansion"),
        (
            PoseSigma::paper_as_variances(),
            "σ read as variances: expansion",
        ),
        (
            PoseSigma {
                translation_mm: [5.0; 3],
                rotation_rad: [0.05; 3],
            },
            "large σ: quadrature",
        ),
    ] {
        let law = total::SegmentError::new(&cam, &pose, p1, p2).unwrap();
        let (q, s) = (&law.quant, law.sigma_displacement);
        let h = q.half_range();
        // Each case takes the path its name says (the expansion below σ = h/10).
        assert_eq!(
            s > 0.1 * h,
            name.ends_with("quadrature"),
            "{name}: σ {s}, h {h}"
        );
        // The reference: ∫ f_q(x)·[Φ((a − x)/σ) − Φ((−a − x)/σ)] dx on 20,000 intervals.
        let reference = |a: f64| {
            let n = 20_000;
            let dx = 2.0 * h / n as f64;
            (0..=n)
                .map(|k| {
                    let x = -h + k as f64 * dx;
                    let w = if k == 0 || k == n { 0.5 } else { 1.0 };
                    w * q.pdf(x)
                        * (stats::normal_cdf((a - x) / s) - stats::normal_cdf((-a - x) / s))
                })
                .sum::<f64>()
                * dx
        };
        for frac in [0.1, 0.3, 0.5, 0.8, 1.0, 1.3] {
            let a = frac * (h + 3.0 * s);
            let (p, r) = (law.probability_within(a), reference(a));
            // Tolerance 2e-4: the expansion's (σ/h)⁴ term and the rules' discretization.
            assert!((p - r).abs() < 2e-4, "{name}: a = {a}: {p} against {r}");
        }
        for c in [0.5, 0.9, 0.95, 0.99] {
            let a = law.quantile(c);
            let p = law.probability_within(a);
            // Tolerance 1e-6: the quantile's stopping rule (1e-9 of its bracket).
            assert!((p - c).abs() < 1e-6, "{name}: P(quantile({c})) = {p}");
        }
    }
}
