//! `gcls errormodel`: its arguments, merged over the config file, then the run and the report.

use std::path::PathBuf;

use super::{montecarlo, report, run, ErrorModelConfig};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;

/// `gcls errormodel`'s arguments.
#[derive(Clone, Debug, clap::Args)]
pub struct ErrormodelArgs {
    /// TOML config (fields of `ErrorModelConfig`; all optional).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Output directory (report.md, figures/*.png, errormodel.json).
    #[arg(short, long, default_value = "gcls-errormodel")]
    pub out: PathBuf,
    /// Scans of the stepped part through synthesis (0: skip the synthesis Monte-Carlo).
    #[arg(long, allow_hyphen_values = true)]
    pub scans: Option<usize>,
    /// Camera WIDTHxHEIGHT (px) of the synthesis, over the same field as the paper rig's.
    #[arg(long, value_parser = parse_size, allow_hyphen_values = true)]
    pub camera: Option<(u32, u32)>,
    /// Pose σ: translation (mm) for all three axes.
    #[arg(long, allow_negative_numbers = true)]
    pub sigma_translation_mm: Option<f64>,
    /// Pose σ: rotation (rad) for all three axes.
    #[arg(long, allow_negative_numbers = true)]
    pub sigma_rotation_rad: Option<f64>,
    /// Samples of each quantization Monte-Carlo.
    #[arg(long, allow_hyphen_values = true)]
    pub quantization_samples: Option<usize>,
    /// Seed of every Monte-Carlo.
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<u64>,
    /// Small and fast: 10⁵ quantization samples, 4 scans at 200x150.
    #[arg(long)]
    pub quick: bool,
}

/// The count flags' own bounds, checked before the config is read; errors name the flag (the
/// σ flags are checked with the config, their errors naming the flag and the field they set).
fn check_flags(args: &ErrormodelArgs) -> Result<()> {
    use crate::limits::check_count;
    if let Some(n) = args.quantization_samples {
        check_count(
            "--quantization-samples",
            n as u64,
            1000,
            super::MAX_SAMPLES as u64,
        )?;
    }
    if let Some(n) = args.scans {
        if n != 0 {
            check_count("--scans", n as u64, 2, montecarlo::MAX_SCANS as u64)?;
        }
    }
    Ok(())
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| Error::param("size", format!("expected WIDTHxHEIGHT, got {s:?}")))?;
    let p = |v: &str| {
        v.trim()
            .parse::<u32>()
            .map_err(|e| Error::param("size", format!("{v:?}: {e}")))
    };
    Ok((p(w)?, p(h)?))
}

/// `gcls errormodel`: builds the config from the arguments, runs the study, writes the
/// report directory atomically and prints the summary.
pub fn run_cli(args: &ErrormodelArgs, gpu: Option<&GpuContext>) -> Result<()> {
    check_flags(args)?;
    let mut cfg = match &args.config {
        Some(p) => ErrorModelConfig::load(p)?,
        None => ErrorModelConfig::default(),
    };
    if args.quick {
        cfg.quantization_samples = 100_000;
        cfg.displacement_samples = 50_000;
        cfg.throughput_evaluations = 20_000;
        if let Some(s) = &mut cfg.synthesis {
            *s = montecarlo::SynthesisOptions::quick();
        }
    }
    if let Some(n) = args.scans {
        if n == 0 {
            cfg.synthesis = None;
        } else {
            cfg.synthesis.get_or_insert_with(Default::default).scans = n;
        }
    }
    if let Some((w, h)) = args.camera {
        let s = cfg.synthesis.get_or_insert_with(Default::default);
        s.width = w;
        s.height = h;
    }
    if let Some(t) = args.sigma_translation_mm {
        cfg.pose.translation_mm = [t; 3];
    }
    if let Some(r) = args.sigma_rotation_rad {
        cfg.pose.rotation_rad = [r; 3];
    }
    if let Some(s) = &mut cfg.synthesis {
        s.pose = cfg.pose;
    }
    if let Some(n) = args.quantization_samples {
        cfg.quantization_samples = n;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let mut flags = Vec::new();
    if args.quantization_samples.is_some() {
        flags.push(("quantization_samples", "--quantization-samples"));
    }
    if args.scans.is_some() {
        flags.push(("synthesis.scans", "--scans"));
    }
    if args.camera.is_some() {
        flags.push(("synthesis.width/height", "--camera"));
    }
    if args.sigma_translation_mm.is_some() {
        flags.push(("pose.translation_mm", "--sigma-translation-mm"));
    }
    if args.sigma_rotation_rad.is_some() {
        flags.push(("pose.rotation_rad", "--sigma-rotation-rad"));
    }
    cfg.validate_from(args.config.as_deref(), &flags)?;
    // The output is checked (and its temporary directory made) before any work.
    let dir = crate::io::OutputDir::create(&args.out)?;
    let report = run(&cfg, gpu)?;
    let out = report::write_into(&report, dir)?;
    println!("{}", report::summary(&report));
    println!("wrote {}", out.display());
    Ok(())
}
