//! The error model of paper 000 (Yang, Marefat, Ciarallo 1999): how accurate a dimensional
//! measurement will be before it is made, from spatial quantization ([`quantization`], §2)
//! and the sensor's pose error ([`displacement`], §3), combined into the total error and the
//! likelihood of an accuracy tolerance per sensor setting ([`total`], §§4–5), tested with the
//! paper's statistics ([`stats`], §6) against Monte-Carlo runs of the real processes, and
//! against N scans of the stepped part through gcls's own synthesis, decode and measurement
//! ([`montecarlo`]). [`run`] does all of it; [`report`] writes `report.md`, the pictures and
//! the JSON figures. `gcls errormodel` calls [`cli`].

#[cfg(feature = "cli")]
pub mod cli;
pub mod displacement;
pub mod montecarlo;
pub mod params;
pub mod quantization;
#[cfg(feature = "cli")]
pub mod report;
pub mod stats;
pub mod total;

use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::limits::{check_count, check_items_memory};
use displacement::{ExactSample, SegmentDisplacement};
use params::{Acceptance, CameraModel, GridOptions, PoseSigma, SensorSetting};
use quantization::Quantization2d;
use stats::GridPdf;

/// The most samples of one Monte-Carlo (`quantization_samples`, `displacement_samples`): 10⁸,
/// 0.8 GB of samples and tens of seconds per run; the model's checks need 10⁵–10⁶.
pub const MAX_SAMPLES: usize = 100_000_000;
/// The most `throughput_evaluations` (each a likelihood of about 0.1 ms of CPU, run twice).
pub const MAX_THROUGHPUT_EVALUATIONS: usize = 1_000_000;
/// The most sensor settings (`settings`) one config compares.
pub const MAX_SETTINGS: usize = 64;
/// The longest `quantization_min_length_px` (px): longer segments lose the quantization error
/// (under 1 px) in the f64 rounding of their length.
pub const MAX_QUANTIZATION_LENGTH_PX: f64 = 1e6;
/// Memory per quantization sample (bytes): the f64 sample and its share of the collect.
pub const QUANTIZATION_BYTES_PER_SAMPLE: u64 = 16;
/// Memory per displacement sample (bytes): four runs of f64 samples alive at once, the last
/// one's collect.
pub const DISPLACEMENT_BYTES_PER_SAMPLE: u64 = 40;

/// Everything `gcls errormodel` computes, as a TOML config (`--config`); every field has a
/// default.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ErrorModelConfig {
    /// The camera's pixel size and intrinsics.
    pub camera: CameraModel,
    /// The pose errors' standard deviations.
    pub pose: PoseSigma,
    /// The accuracy required and its likelihood.
    pub acceptance: Acceptance,
    /// The grids the pdfs are tabulated on.
    pub grid: GridOptions,
    /// The settings compared (default: five like the paper's experiment 2).
    pub settings: Vec<SensorSetting>,
    /// Samples of each quantization Monte-Carlo (the issue asks for ≥ 10⁶).
    pub quantization_samples: usize,
    /// Segment length of the 2-D quantization Monte-Carlo (px of r_x), at least.
    pub quantization_min_length_px: f64,
    /// Samples of each displacement Monte-Carlo.
    pub displacement_samples: usize,
    /// Evaluations timed for the throughput figure.
    pub throughput_evaluations: usize,
    /// Seed of every Monte-Carlo.
    pub seed: u64,
    /// The Monte-Carlo through synthesis; `None` skips it.
    pub synthesis: Option<montecarlo::SynthesisOptions>,
}

impl Default for ErrorModelConfig {
    fn default() -> Self {
        ErrorModelConfig {
            camera: CameraModel::paper(),
            pose: PoseSigma::paper(),
            acceptance: Acceptance::default(),
            grid: GridOptions::default(),
            settings: paper_settings(),
            quantization_samples: 1_000_000,
            quantization_min_length_px: 400.0,
            displacement_samples: 200_000,
            throughput_evaluations: 50_000,
            seed: 17,
            synthesis: Some(montecarlo::SynthesisOptions::default()),
        }
    }
}

impl ErrorModelConfig {
    /// Reads a TOML config (a regular UTF-8 file of at most [`crate::limits::MAX_CONFIG_BYTES`]);
    /// errors name the file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = crate::limits::read_config_text(path, "the error-model config")?;
        let manifest = |message: String| Error::Manifest {
            path: path.to_path_buf(),
            message,
        };
        let value: toml::Value = toml::from_str(&text)
            .map_err(|e| manifest(crate::limits::cut_long_lines(&e.to_string())))?;
        crate::limits::check_finite_toml(&value, path)?;
        value
            .try_into()
            .map_err(|e: toml::de::Error| manifest(crate::limits::cut_long_lines(&e.to_string())))
    }

    /// [`Self::validate`], an error naming `file` (the config the fields came from) and the
    /// field; `flags` maps a field to the CLI flag that set it, named instead of the file.
    pub fn validate_from(&self, file: Option<&Path>, flags: &[(&str, &str)]) -> Result<()> {
        self.validate().map_err(|e| match e {
            Error::Param { name, message } => {
                match flags.iter().find(|(f, _)| name.starts_with(f)) {
                    Some((_, flag)) => Error::param(flag, format!("{name}: {message}")),
                    None => match file {
                        Some(path) => Error::Manifest {
                            path: path.to_path_buf(),
                            message: format!("{name}: {message}"),
                        },
                        None => Error::Param { name, message },
                    },
                }
            }
            // A bound exceeded: named by the flag that set the field, else by the file.
            Error::Limits {
                field,
                value,
                bound,
            } => match flags.iter().find(|(f, _)| field.starts_with(f)) {
                Some((_, flag)) => Error::Limits {
                    field: flag.to_string(),
                    value: format!("{field}: {value}"),
                    bound,
                },
                None => match file {
                    Some(path) => Error::Limits {
                        field: format!("{}: {field}", path.display()),
                        value,
                        bound,
                    },
                    None => Error::Limits {
                        field,
                        value,
                        bound,
                    },
                },
            },
            other => other,
        })
    }

    /// Checks every field; errors name it.
    pub fn validate(&self) -> Result<()> {
        self.camera.validate()?;
        self.pose.validate()?;
        self.acceptance.validate()?;
        self.grid.validate()?;
        if self.settings.is_empty() {
            return Err(Error::param("settings", "at least one sensor setting"));
        }
        check_count(
            "settings",
            self.settings.len() as u64,
            1,
            MAX_SETTINGS as u64,
        )?;
        for (i, s) in self.settings.iter().enumerate() {
            s.validate(&self.camera, i)?;
        }
        check_count(
            "quantization_samples",
            self.quantization_samples as u64,
            1000,
            MAX_SAMPLES as u64,
        )?;
        check_items_memory(
            "quantization_samples",
            "the quantization Monte-Carlo",
            self.quantization_samples as u64,
            QUANTIZATION_BYTES_PER_SAMPLE,
        )?;
        if !(self.quantization_min_length_px >= 2.0
            && self.quantization_min_length_px <= MAX_QUANTIZATION_LENGTH_PX)
        {
            return Err(Error::param(
                "quantization_min_length_px",
                format!(
                    "must be within 2..={MAX_QUANTIZATION_LENGTH_PX} px, got {}",
                    self.quantization_min_length_px
                ),
            ));
        }
        check_count(
            "displacement_samples",
            self.displacement_samples as u64,
            1000,
            MAX_SAMPLES as u64,
        )?;
        check_items_memory(
            "displacement_samples",
            "the displacement Monte-Carlo",
            self.displacement_samples as u64,
            DISPLACEMENT_BYTES_PER_SAMPLE,
        )?;
        check_count(
            "throughput_evaluations",
            self.throughput_evaluations as u64,
            0,
            MAX_THROUGHPUT_EVALUATIONS as u64,
        )?;
        if let Some(s) = &self.synthesis {
            s.validate()?;
        }
        Ok(())
    }
}

/// Five settings of one 20 mm segment in the manner of the paper's experiment 2 (its
/// geometry is not printed): ss1 and ss2 at the same distance, ss1 with the segment tilted so
/// its image is shorter; ss3 farther, perpendicular to the optical axis; ss4 off the axis
/// horizontally, ss5 horizontally and vertically, at ss3's distance.
pub fn paper_settings() -> Vec<SensorSetting> {
    let s = |name: &str, d: f64, beta: f64, off: [f64; 2], ang: f64| SensorSetting {
        name: name.into(),
        length_mm: 20.0,
        distance_mm: d,
        beta_deg: beta,
        offset_mm: off,
        image_angle_deg: ang,
    };
    vec![
        s("ss1", 250.0, 40.0, [0.0, 0.0], 30.0),
        s("ss2", 250.0, 90.0, [0.0, 0.0], 30.0),
        s("ss3", 400.0, 90.0, [0.0, 0.0], 0.0),
        s("ss4", 400.0, 90.0, [40.0, 0.0], 0.0),
        s("ss5", 400.0, 90.0, [40.0, 40.0], 0.0),
    ]
}

/// One quantization check: model against the Monte-Carlo of the half-covered rule.
#[derive(Clone, Debug, Serialize)]
pub struct QuantizationCheck {
    /// Angle γ of the segment's image (degrees).
    pub gamma_deg: f64,
    /// Monte-Carlo samples.
    pub samples: usize,
    /// Variance of the model (mm²).
    pub model_variance_mm2: f64,
    /// Variance of the Monte-Carlo (mm²).
    pub mc_variance_mm2: f64,
    /// Mean of the Monte-Carlo (mm).
    pub mc_mean_mm: f64,
    /// Peak of the closed-form pdf (at e = 0), in 1/mm.
    pub peak_per_mm: f64,
    /// Peak for r_x = r_y = 1 (dimensionless), the figure of Fig. 4.
    pub unit_peak: f64,
    /// Kolmogorov–Smirnov distance of the Monte-Carlo from the model.
    pub ks_distance: f64,
    /// KS distance that n samples of the model exceed with probability 0.001.
    pub ks_critical_0_001: f64,
    /// Closed form against quadrature of eq. 4 (max abs difference over the support, 1/mm).
    pub eq4_quadrature_max_diff: f64,
}

/// One displacement check.
#[derive(Clone, Debug, Serialize)]
pub struct DisplacementCheck {
    /// The setting's name.
    pub setting: String,
    /// The pose errors drawn (their name).
    pub pose: String,
    /// Monte-Carlo samples.
    pub samples: usize,
    /// e_u of end point 1: Hinkley pdf against the exact Monte-Carlo.
    pub point_ks: f64,
    /// σ of e_u by the model (mm).
    pub point_sigma_model_mm: f64,
    /// σ of e_u by the Monte-Carlo (mm).
    pub point_sigma_mc_mm: f64,
    /// Eq. 24 (independence) against the Monte-Carlo with independent poses per end point.
    pub independent_ks: f64,
    /// σ by eq. 24 (mm).
    pub independent_sigma_model_mm: f64,
    /// σ of the independent-pose Monte-Carlo (mm).
    pub independent_sigma_mc_mm: f64,
    /// First-order correlated normal against the Monte-Carlo with one pose (exact projection).
    pub correlated_ks: f64,
    /// σ of the correlated normal (mm).
    pub correlated_sigma_model_mm: f64,
    /// σ of the one-pose Monte-Carlo (mm).
    pub correlated_sigma_mc_mm: f64,
    /// Mean of the one-pose Monte-Carlo (mm).
    pub correlated_mean_mc_mm: f64,
    /// Eq. 24 (independence) against the one-pose Monte-Carlo: the cost of the assumption.
    pub independent_vs_common_ks: f64,
    /// Mean and σ of the exact length error |p2' − p1'| − |p2 − p1| (one pose).
    pub exact_length_mean_mm: f64,
    /// σ of the exact length error (mm).
    pub exact_length_sigma_mm: f64,
    /// KS distance that n samples of the model exceed with probability 0.001.
    pub ks_critical_0_001: f64,
}

/// A named curve for the report.
#[derive(Clone, Debug, Serialize)]
pub struct Curve {
    /// The curve's name.
    pub name: String,
    /// Its (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// The whole study.
#[derive(Clone, Debug, Serialize)]
pub struct ErrorModelReport {
    /// The config the study ran with.
    pub config: ErrorModelConfig,
    /// 1-D: variance r²/6 against the Monte-Carlo, KS.
    pub quantization_1d: QuantizationCheck,
    /// 2-D: the closed form against the Monte-Carlo per angle.
    pub quantization_2d: Vec<QuantizationCheck>,
    /// Closed-form pdfs by angle for r_x = r_y = 1 (Fig. 4).
    pub quantization_curves: Vec<Curve>,
    /// The displacement checks per setting and pose.
    pub displacement: Vec<DisplacementCheck>,
    /// Displacement pdfs (eq. 24) per setting.
    pub displacement_curves: Vec<Curve>,
    /// Total pdfs (eq. 26) per setting.
    pub total_curves: Vec<Curve>,
    /// Likelihood of accuracy ≥ 1 − T against T per setting (Fig. 11d).
    pub likelihood_curves: Vec<Curve>,
    /// The settings evaluated.
    pub settings: Vec<total::SettingResult>,
    /// The same settings with the paper's figures read as variances.
    pub settings_variance_reading: Vec<total::SettingResult>,
    /// The paper's Table 1 recomputed.
    pub table1: stats::Table1,
    /// Throughput of the likelihood evaluation.
    pub throughput: total::Throughput,
    /// The Monte-Carlo through synthesis, where it ran.
    pub synthesis: Option<montecarlo::SynthesisReport>,
    /// Wall-clock time of the study (s).
    pub total_s: f64,
}

fn curve(name: impl Into<String>, g: &GridPdf) -> Curve {
    Curve {
        name: name.into(),
        points: (0..g.p.len()).map(|k| (g.x(k), g.p[k])).collect(),
    }
}

/// The quantization checks at one angle.
pub fn check_quantization_2d(
    gamma_deg: f64,
    rx: f64,
    ry: f64,
    min_len_px: f64,
    n: usize,
    seed: u64,
) -> Result<QuantizationCheck> {
    let g = gamma_deg.to_radians();
    let q = Quantization2d::new(g, rx, ry)?;
    let mut mc = quantization::simulate_2d(g, rx, ry, min_len_px * rx.max(ry), n, seed);
    let (m, s) = stats::mean_std(&mc);
    let h = q.half_range();
    let diff = (0..=200)
        .map(|k| {
            let e = -h + 2.0 * h * k as f64 / 200.0;
            (q.pdf(e) - q.pdf_eq4(e, 2000)).abs()
        })
        .fold(0.0, f64::max);
    let unit = Quantization2d::new(g, 1.0, 1.0)?;
    Ok(QuantizationCheck {
        gamma_deg,
        samples: n,
        model_variance_mm2: q.variance(),
        mc_variance_mm2: s * s,
        mc_mean_mm: m,
        peak_per_mm: q.pdf(0.0),
        unit_peak: unit.pdf(0.0),
        ks_distance: stats::ks_distance(&mut mc, |x| q.cdf(x)),
        ks_critical_0_001: stats::ks_critical(n, 0.001),
        eq4_quadrature_max_diff: diff,
    })
}

/// The 1-D check: triangular law against the half-covered rule.
pub fn check_quantization_1d(r: f64, n: usize, seed: u64) -> QuantizationCheck {
    let mut mc = quantization::simulate_1d(r, 5.0 * r, n, seed);
    let (m, s) = stats::mean_std(&mc);
    let cdf = |x: f64| {
        if x <= -r {
            0.0
        } else if x >= r {
            1.0
        } else if x < 0.0 {
            (x + r) * (x + r) / (2.0 * r * r)
        } else {
            1.0 - (r - x) * (r - x) / (2.0 * r * r)
        }
    };
    QuantizationCheck {
        gamma_deg: 0.0,
        samples: n,
        model_variance_mm2: quantization::variance_1d(r),
        mc_variance_mm2: s * s,
        mc_mean_mm: m,
        peak_per_mm: 1.0 / r,
        unit_peak: 1.0,
        ks_distance: stats::ks_distance(&mut mc, cdf),
        ks_critical_0_001: stats::ks_critical(n, 0.001),
        eq4_quadrature_max_diff: 0.0,
    }
}

/// The displacement checks of one setting.
pub fn check_displacement(
    camera: &CameraModel,
    pose: &PoseSigma,
    pose_name: &str,
    setting: &SensorSetting,
    grid: &GridOptions,
    n: usize,
    seed: u64,
) -> DisplacementCheck {
    let p = setting.endpoints();
    let seg = SegmentDisplacement::new(camera, pose, p[0], p[1]);
    let fine = GridOptions {
        points: grid.points.max(512),
        ..*grid
    };
    let point = seg.points[0].0.grid(&fine);
    let indep = seg.length_pdf(&fine);
    let sc = seg.correlated_sigma();
    let sim = |what, k: u64| displacement::simulate_exact(&seg, camera, p, what, n, seed + k);
    let mut mc_point = sim(ExactSample::PointU, 0);
    let mut mc_ind = sim(ExactSample::SegmentIndependentPoses, 1);
    let mut mc_com = sim(ExactSample::SegmentCommonPose, 2);
    let mc_len = sim(ExactSample::LengthCommonPose, 3);
    let (_, sp) = stats::mean_std(&mc_point);
    let (_, si) = stats::mean_std(&mc_ind);
    let (mcm, scm) = stats::mean_std(&mc_com);
    let (lm, ls) = stats::mean_std(&mc_len);
    let normal = |x: f64| {
        if sc > 0.0 {
            stats::normal_cdf(x / sc)
        } else if x >= 0.0 {
            1.0
        } else {
            0.0
        }
    };
    DisplacementCheck {
        setting: setting.name.clone(),
        pose: pose_name.into(),
        samples: n,
        point_ks: stats::ks_distance(&mut mc_point, |x| point.cdf(x)),
        point_sigma_model_mm: point.variance().sqrt(),
        point_sigma_mc_mm: sp,
        independent_ks: stats::ks_distance(&mut mc_ind, |x| indep.cdf(x)),
        independent_sigma_model_mm: indep.variance().sqrt(),
        independent_sigma_mc_mm: si,
        correlated_ks: stats::ks_distance(&mut mc_com, normal),
        correlated_sigma_model_mm: sc,
        correlated_sigma_mc_mm: scm,
        correlated_mean_mc_mm: mcm,
        independent_vs_common_ks: stats::ks_distance(&mut mc_com, |x| indep.cdf(x)),
        exact_length_mean_mm: lm,
        exact_length_sigma_mm: ls,
        ks_critical_0_001: stats::ks_critical(n, 0.001),
    }
}

/// Runs the whole study (the synthesis part on `gpu` or the CPU twins).
pub fn run(cfg: &ErrorModelConfig, gpu: Option<&GpuContext>) -> Result<ErrorModelReport> {
    cfg.validate()?;
    let t0 = Instant::now();
    let cam = &cfg.camera;
    let [rx, ry] = cam.pixel_mm;
    let nq = cfg.quantization_samples;
    let quantization_1d = check_quantization_1d(rx, nq, cfg.seed);
    crate::interrupt::check()?;
    let quantization_2d = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0]
        .iter()
        .enumerate()
        .map(|(k, &g)| {
            crate::interrupt::check()?;
            check_quantization_2d(
                g,
                rx,
                ry,
                cfg.quantization_min_length_px,
                nq,
                cfg.seed + 10 + k as u64,
            )
        })
        .collect::<Result<Vec<_>>>()?;
    let quantization_curves = (0..=9)
        .map(|k| {
            let g = (10.0 * k as f64).to_radians();
            let q = Quantization2d::new(g, 1.0, 1.0)?;
            let h = q.half_range();
            Ok(curve(
                format!("{}°", 10 * k),
                &GridPdf::from_fn(-h, h, 201, |e| q.pdf(e)),
            ))
        })
        .collect::<Result<Vec<_>>>()?;

    let mut displacement = Vec::new();
    for (k, s) in cfg.settings.iter().enumerate() {
        crate::interrupt::check()?;
        displacement.push(check_displacement(
            cam,
            &cfg.pose,
            "configured",
            s,
            &cfg.grid,
            cfg.displacement_samples,
            cfg.seed + 100 + 10 * k as u64,
        ));
    }
    // The variance reading of the paper's figures, on the first setting: where the
    // first-order model departs from the exact projection.
    displacement.push(check_displacement(
        cam,
        &PoseSigma::paper_as_variances(),
        "paper figures read as variances",
        &cfg.settings[0],
        &cfg.grid,
        cfg.displacement_samples,
        cfg.seed + 99,
    ));

    let mut settings = Vec::new();
    let mut displacement_curves = Vec::new();
    let mut total_curves = Vec::new();
    let mut likelihood_curves = Vec::new();
    for s in &cfg.settings {
        let (r, disp, quant) =
            total::evaluate_parts(cam, &cfg.pose, s, &cfg.acceptance, &cfg.grid)?;
        displacement_curves.push(curve(&s.name, &disp));
        total_curves.push(curve(&s.name, &total::total_pdf(&disp, &quant, 256)));
        let pts = (1..=40)
            .map(|k| {
                let t = 0.0005 * k as f64;
                (
                    100.0 * (1.0 - t),
                    total::probability_within(&disp, &quant, t * r.image_length_mm),
                )
            })
            .collect();
        likelihood_curves.push(Curve {
            name: s.name.clone(),
            points: pts,
        });
        settings.push(r);
    }
    crate::interrupt::check()?;
    let var_pose = PoseSigma::paper_as_variances();
    let settings_variance_reading = cfg
        .settings
        .iter()
        .map(|s| total::evaluate(cam, &var_pose, s, &cfg.acceptance, &cfg.grid))
        .collect::<Result<Vec<_>>>()?;
    let throughput = total::throughput(
        cam,
        &cfg.pose,
        &cfg.settings,
        &cfg.acceptance,
        &cfg.grid,
        cfg.throughput_evaluations,
    )?;
    crate::interrupt::check()?;
    let synthesis = match &cfg.synthesis {
        Some(o) => Some(montecarlo::run(o, cfg.seed, gpu)?),
        None => None,
    };
    Ok(ErrorModelReport {
        config: cfg.clone(),
        quantization_1d,
        quantization_2d,
        quantization_curves,
        displacement,
        displacement_curves,
        total_curves,
        likelihood_curves,
        settings,
        settings_variance_reading,
        table1: stats::table1(),
        throughput,
        synthesis,
        total_s: t0.elapsed().as_secs_f64(),
    })
}
