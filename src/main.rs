//! The `gcls` command line: a thin layer over the library.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use gcls::decode::{DecodeConfig, DecodeFlags};
use gcls::gpu::{DeviceChoice, GpuContext};
use gcls::io::shown;
use gcls::pattern::{Axis, PatternSet, Projector};
use gcls::scene::{Scene, SceneOverrides};
use gcls::{Error, Result};

#[derive(Parser)]
#[command(
    name = "gcls",
    version = concat!(env!("CARGO_PKG_VERSION"), " (commit ", env!("GCLS_BUILD_COMMIT"), ")"),
    about = "GPU structured-light scanning: GCLS patterns, per-pixel decoding, pixel-to-pixel calibration, height measurement"
)]
struct Cli {
    /// Where to run: auto, gpu or cpu (env: GCLS_DEVICE; default auto).
    ///
    /// auto picks the fastest path: a hardware GPU, else the multi-threaded CPU twins, also
    /// when the only adapter is a software one (lavapipe/llvmpipe, SwiftShader, WARP), which is
    /// slower than the twins at every stage; it prints one line saying why. gpu runs on any
    /// adapter, software ones included, or fails. cpu never opens one. With GCLS_REQUIRE_GPU=1,
    /// auto runs on any adapter, software ones included, and fails without one.
    #[arg(long, global = true, value_enum)]
    device: Option<DeviceChoice>,
    /// Read stack frames that lie outside the stack directory (absolute paths, `..`, symlinks
    /// out), which manifests may not name otherwise.
    #[arg(long, global = true)]
    allow_outside: bool,
    /// Draw no progress bars (they are drawn only when stderr is a terminal anyway).
    #[arg(long, short = 'q', global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct PatternArgs {
    /// Projector resolution, WIDTHxHEIGHT (px).
    #[arg(long, default_value = "1920x1080", value_parser = parse_size)]
    projector: (u32, u32),
    /// Coded axes: columns, rows, or both (comma-separated).
    #[arg(long, default_value = "columns", value_delimiter = ',')]
    axes: Vec<Axis>,
    /// Line period (px); the Gray-code step equals it.
    #[arg(long, default_value_t = 8)]
    period: u32,
    /// Line width (px).
    #[arg(long, default_value_t = 2)]
    line_width: u32,
    /// Leave out the inverse Gray frames.
    #[arg(long)]
    no_inverse: bool,
    /// Plain Gray code without line shift, with this many px per code step.
    #[arg(long)]
    gray_only_unit: Option<u32>,
}

impl PatternArgs {
    fn pattern_set(&self) -> Result<PatternSet> {
        let projector = Projector {
            width: self.projector.0,
            height: self.projector.1,
        };
        PatternSet::from_flags(
            projector,
            &self.axes,
            self.period,
            self.line_width,
            !self.no_inverse,
            self.gray_only_unit,
        )
    }
}

#[derive(Subcommand)]
enum Command {
    /// Print the adapter, backend and the limits that matter.
    Info,
    /// Write the projector images of a pattern set (8-bit PNG) and `patterns.json`.
    Patterns(PatternsArgs),
    /// Write stack.json for a directory of captured frames whose names sort in projection
    /// order (natural order: frame2 before frame10), so that `gcls decode DIR` reads them.
    Stack(StackArgs),
    /// Decode a camera stack (directory with stack.json) into projector-coordinate maps.
    Decode(DecodeArgs),
    /// Synthesize the image stack a rig records of a scene (TOML), with exact ground truth.
    Synth(SynthArgs),
    /// The whole sensor on the bundled assets: synthesize, calibrate, measure, error maps,
    /// and a report with pictures, accuracy and timings (GPU and CPU).
    Demo(DemoArgs),
    /// Pixel-to-pixel calibration from plane scans at known heights (TOML config).
    Calibrate(CalibrateArgs),
    /// Measure a stack with a calibration: height map, point cloud, preview, statistics.
    Measure(MeasureArgs),
    /// Error map: signed distance of every measured point to the nominal mesh.
    Errormap(ErrormapArgs),
    /// Accuracy study on synthesized scans of the paper's rig: planes, a sphere, the gauge.
    Accuracy(AccuracyArgs),
    /// The error model of paper 000: quantization, displacement, total error and the likelihood
    /// of an accuracy per sensor setting, checked by Monte-Carlo (also through synthesis).
    Errormodel(gcls::errormodel::cli::ErrormodelArgs),
    /// Benchmarks, GPU against CPU (and peers) in one run. Without a subcommand: all of them,
    /// with plots, into a directory.
    Bench(BenchArgs),
    /// Plan sensor viewpoints over a CAD part (recursive bounding-box search, paper 002 §IV).
    Plan(PlanArgs),
    /// Inspect a part by synthesis: scan every planned view, merge, one error map vs the CAD.
    Inspect(InspectArgs),
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Synthesis: geometry pass and per-frame cost, GPU and CPU, with Mitsuba 3 and Embree.
    Synth(BenchSynthArgs),
    /// Height + point cloud from a calibration, GPU and CPU side by side (Mpix/s).
    Height(BenchHeightArgs),
    /// Decoding: kernel throughput and end to end, GPU, CPU, numpy and OpenCV.
    Decode(BenchDecodeArgs),
}

#[derive(clap::Args)]
struct PatternsArgs {
    #[command(flatten)]
    pattern: PatternArgs,
    /// Output directory.
    #[arg(short, long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct StackArgs {
    /// The directory of frames (PNG, TIFF, BMP or JPEG; one per projected frame).
    dir: PathBuf,
    /// The projected pattern set: a `gcls patterns` output directory or its patterns.json
    /// (with `--layout gcls`, the default).
    #[arg(long)]
    patterns: Option<PathBuf>,
    /// The tool whose frame order the files follow (docs/layouts.md): gcls (from
    /// --patterns), opencv (GrayCodePattern), slstudio (Gray codec), 3dunderworld.
    #[arg(long, value_enum, default_value = "gcls")]
    layout: gcls::layout::Layout,
    /// The projector (WxH px) of an opencv, slstudio or 3dunderworld layout.
    #[arg(long, value_parser = parse_size)]
    projector: Option<(u32, u32)>,
    /// The axes an opencv, slstudio or 3dunderworld layout codes.
    #[arg(long, value_delimiter = ',', default_value = "columns,rows")]
    axes: Vec<gcls::pattern::Axis>,
    /// Camera bit depth (8, 10, 12 or 16). Default: 8 for 8-bit files, 16 for 16-bit ones.
    #[arg(long)]
    bit_depth: Option<u32>,
    /// Replace an existing stack.json.
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
struct DecodeArgs {
    /// The stack directory or its stack.json.
    stack: PathBuf,
    /// Output directory.
    #[arg(short, long)]
    out: PathBuf,
    /// White − black below this is no signal (LSB). Default: 3 % of full scale.
    #[arg(long)]
    min_contrast: Option<f32>,
    /// White at or above this is saturated (LSB). Default: full scale.
    #[arg(long)]
    saturation: Option<f32>,
    /// |I − I_ref| below this makes a Gray bit ambiguous (LSB). Default: 1 % of full scale.
    #[arg(long)]
    min_bit_margin: Option<f32>,
    /// Camera read noise for the uncertainty (LSB). Default: full_scale / 255.
    #[arg(long)]
    read_noise: Option<f32>,
    /// Shot-noise variance per unit signal (LSB² per LSB).
    #[arg(long, default_value_t = 0.0)]
    shot_gain: f32,
    /// Pure Gray-code axes: edge blur σ_e (projector px, Gaussian σ, defocus and camera
    /// pixel footprint combined) that places a pixel inside its stripe; 0: stripe centres.
    /// Default: 0.5.
    #[arg(long)]
    gray_edge_blur: Option<f32>,
    /// Line-shift axes: mask mixed (flying) pixels at depth edges, reason 7, where the
    /// χ² of harmonics 2 and 3 against the first exceeds this (30: one surface passes
    /// with probability 1 − 3·10⁻⁷). Default 0: off.
    #[arg(long)]
    mixed_max_chi2: Option<f32>,
    /// Stacks without inverse frames: the level at which a Gray bit flips, as a fraction of
    /// the pixel's white − black above black (0.5: a linear projector; 0.5^γ for a power-law
    /// response of exponent γ), or `auto`: measured from the line shifts (summary.json
    /// `gray_edge_level`) and used where it is off 0.5 by more than 0.1. Default: auto.
    #[arg(long, value_parser = parse_edge_level)]
    gray_edge_level: Option<EdgeLevelArg>,
    /// Line-shift axes: settle `inconsistent` pixels (reason 6) whose stripe the valid pixels
    /// of the window this many camera px about them decide (a plane fitted to their
    /// coordinates; summary.json `settled_pixels`); 0: off. Default 3 (7×7).
    #[arg(long)]
    settle_radius: Option<u32>,
    /// Line-shift axes: mask flying pixels at depth edges, reason 7, where along the row or
    /// column the linear extrapolations of the two pixels on each side differ by more than
    /// this (projector px) and the pixel lies more than a quarter of it from both (and by
    /// more than the pixels' σ allow). Default 1; 0: off.
    #[arg(long)]
    edge_jump: Option<f32>,
}

/// `--gray-edge-level`: `auto` or a fraction.
#[derive(Clone, Copy, Debug)]
struct EdgeLevelArg(Option<f32>);

fn parse_edge_level(s: &str) -> Result<EdgeLevelArg> {
    if s == "auto" {
        return Ok(EdgeLevelArg(None));
    }
    s.parse::<f32>()
        .map(|v| EdgeLevelArg(Some(v)))
        .map_err(|_| {
            Error::param(
                "gray-edge-level",
                format!("'{s}' is neither `auto` nor a fraction of the contrast"),
            )
        })
}

#[derive(clap::Args)]
struct SynthArgs {
    /// The scene file.
    scene: PathBuf,
    /// Output stack directory (frames, stack.json, truth/).
    #[arg(short, long)]
    out: PathBuf,
    /// Coded axes, overriding the scene's [patterns] (comma-separated).
    #[arg(long, value_delimiter = ',')]
    axes: Option<Vec<Axis>>,
    /// Line period (projector px), overriding the scene's.
    #[arg(long)]
    period: Option<u32>,
    /// Plain Gray code with this many px per step, overriding the scene's.
    #[arg(long)]
    gray_only_unit: Option<u32>,
    /// Leave out the inverse Gray frames.
    #[arg(long)]
    no_inverse: bool,
    /// Samples per pixel along each axis, overriding the scene's.
    #[arg(long)]
    supersampling: Option<u32>,
    /// Noise seed, overriding the scene's.
    #[arg(long)]
    seed: Option<u64>,
}

#[derive(clap::Args)]
struct DemoArgs {
    /// Output directory.
    #[arg(short, long, default_value = "gcls-demo")]
    out: PathBuf,
    /// Run at 12 MP (the paper-12mp preset) instead of 1280x960.
    #[arg(long)]
    full: bool,
    /// The assets directory (scenes, meshes).
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/assets"))]
    assets: PathBuf,
}

#[derive(clap::Args)]
struct CalibrateArgs {
    /// The calibration config (TOML): axis, [[plane]] stack / height_mm / xyz.
    config: PathBuf,
    /// The calibration file to write (.gcal); a JSON summary goes to <out>.json.
    #[arg(short, long)]
    out: PathBuf,
    /// Calibrate even when the sanity checks fail (a stack listed twice, a plane that is not
    /// planar, heights that contradict the codes, a residual far above the decode noise).
    #[arg(long)]
    force: bool,
}

#[derive(clap::Args)]
struct MeasureArgs {
    /// The stack directory or its stack.json.
    stack: PathBuf,
    /// The calibration file (.gcal) written by `gcls calibrate`.
    #[arg(long)]
    calib: PathBuf,
    /// Output directory.
    #[arg(short, long)]
    out: PathBuf,
}

#[derive(clap::Args)]
struct ErrormapArgs {
    /// A PLY point cloud (world mm), or a `gcls measure` output directory (per-pixel map).
    points: PathBuf,
    /// The nominal mesh: a scene file (.toml, all meshes merged) or a Wavefront OBJ (.obj).
    #[arg(long)]
    mesh: PathBuf,
    /// Output directory.
    #[arg(short, long)]
    out: PathBuf,
    /// Half range of the colour bar and histogram (mm). Default: the 99th percentile of
    /// |error|, rounded up to 1, 2 or 5 x 10^k.
    #[arg(long)]
    range: Option<f64>,
}

#[derive(clap::Args)]
struct AccuracyArgs {
    /// Camera WIDTHxHEIGHT (px), a centred crop of the paper's 1280x960 camera.
    #[arg(long, default_value = "1280x960", value_parser = parse_size, allow_hyphen_values = true)]
    camera: (u32, u32),
    /// Samples per pixel along each axis.
    #[arg(long, default_value_t = 1, allow_hyphen_values = true)]
    supersampling: u32,
    /// The small configuration of tests/accuracy.rs (320x240, 3 calibration planes).
    #[arg(long)]
    quick: bool,
    /// Only the nominal rig (no distorted, rolled case).
    #[arg(long)]
    nominal_only: bool,
    /// Base noise seed.
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Where to write the report JSON (the Markdown table goes beside it as .md).
    #[arg(short, long, default_value = "accuracy.json")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct BenchArgs {
    #[command(subcommand)]
    what: Option<BenchWhat>,
    /// Small sizes (about a few minutes on 2 cores).
    #[arg(long)]
    quick: bool,
    /// Also run the Python peers (numpy, OpenCV, Mitsuba 3, Embree) at one size.
    #[arg(long)]
    peers: bool,
    /// Output directory of the whole suite.
    #[arg(short, long, default_value = "gcls-bench")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct PlanArgs {
    /// The part: a Wavefront OBJ, a scene file (its meshes merged) or `car-panel`.
    part: PathBuf,
    /// The plan to write.
    #[arg(short, long, default_value = "plan.json")]
    out: PathBuf,
    /// A TOML config: [rig], [constraints], [workspace], [search] (see docs/planning.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Camera WIDTHxHEIGHT (px) over the paper rig's field (focal length and resolution
    /// constraint scaled); ignored with --config.
    #[arg(long, value_parser = parse_size, allow_hyphen_values = true)]
    camera: Option<(u32, u32)>,
}

#[derive(clap::Args)]
struct InspectArgs {
    /// The part, as given to `gcls plan`.
    part: PathBuf,
    /// The plan (plan.json).
    #[arg(long)]
    plan: PathBuf,
    /// Output directory.
    #[arg(short, long, default_value = "gcls-inspect")]
    out: PathBuf,
    /// Robot pose error, translation σ per axis (mm).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pose_error_mm: f32,
    /// Robot pose error, rotation σ per axis (degrees).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pose_error_deg: f32,
    /// Register each view by ICP against the CAD.
    #[arg(long)]
    icp: bool,
    /// Noise and pose-error seed.
    #[arg(long, default_value_t = 18)]
    seed: u64,
}

#[derive(clap::Args)]
struct BenchSynthArgs {
    /// Camera WIDTHxHEIGHT (px).
    #[arg(long, default_value = "4096x3000", value_parser = parse_size)]
    camera: (u32, u32),
    /// A small, fast run (1024x750, small meshes).
    #[arg(long)]
    quick: bool,
    /// Skip the CPU twins.
    #[arg(long)]
    no_cpu: bool,
    /// Skip the Python peers.
    #[arg(long)]
    no_peers: bool,
    /// Time budget of the peers (s).
    #[arg(long, default_value_t = 300.0, allow_hyphen_values = true)]
    peers_budget: f64,
    /// Icosphere subdivisions of the small and large mesh (about 2 k and 1.3 M triangles).
    #[arg(long, default_value = "3,8", value_delimiter = ',')]
    subdivisions: Vec<u32>,
    /// Write the small-mesh scene for the peers into this directory and stop.
    #[arg(long)]
    export: Option<PathBuf>,
    /// Where to write bench JSON.
    #[arg(short, long, default_value = "bench-synth.json")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct BenchHeightArgs {
    /// Camera WIDTHxHEIGHT (px).
    #[arg(long, default_value = "4096x3000", value_parser = parse_size)]
    camera: (u32, u32),
    /// Repetitions (best of), 1 to 100.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100), allow_hyphen_values = true)]
    repeat: u32,
    /// Where to write bench JSON.
    #[arg(short, long, default_value = "bench-height.json")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct BenchDecodeArgs {
    /// Camera WIDTHxHEIGHT (px).
    #[arg(long, default_value = "4096x3000", value_parser = parse_size)]
    camera: (u32, u32),
    /// A small, fast run (1024x750) for a quick look.
    #[arg(long)]
    quick: bool,
    /// Skip the Python peers.
    #[arg(long)]
    no_peers: bool,
    /// Kernel repetitions (best of), 1 to 100.
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..=100), allow_hyphen_values = true)]
    repeat: u32,
    /// Where to write bench JSON.
    #[arg(short, long, default_value = "bench-decode.json")]
    out: PathBuf,
}

fn parse_size(s: &str) -> Result<(u32, u32)> {
    let bad = |m: String| Error::param("size", m);
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| bad(format!("'{s}' is not WIDTHxHEIGHT")))?;
    let w = w
        .trim()
        .parse()
        .map_err(|_| bad(format!("bad width in '{s}'")))?;
    let h = h
        .trim()
        .parse()
        .map_err(|_| bad(format!("bad height in '{s}'")))?;
    if w == 0 || h == 0 {
        return Err(bad(format!("'{s}' is empty")));
    }
    Ok((w, h))
}

/// Prints a benchmark's table (its `Display`) and writes `report` as JSON to `out`.
fn print_and_write<T: serde::Serialize + std::fmt::Display>(out: &Path, report: &T) -> Result<()> {
    let mut files = gcls::io::OutputFiles::new();
    files.add(out, gcls::io::FileKind::Json, &json_bytes(out, report)?)?;
    files.commit()?;
    println!("{report}");
    println!("wrote {}", shown(out));
    Ok(())
}

/// `value` as pretty JSON with a final newline; errors name `path`.
fn json_bytes<T: serde::Serialize>(path: &Path, value: &T) -> Result<Vec<u8>> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| Error::io(path, e.into()))?;
    bytes.push(b'\n');
    Ok(bytes)
}

fn open_device(choice: Option<DeviceChoice>) -> Result<Option<GpuContext>> {
    let choice = match choice {
        Some(c) => c,
        None => DeviceChoice::from_env()?,
    };
    GpuContext::open(choice)
}

fn run(cli: Cli) -> Result<()> {
    gcls::interrupt::install();
    gcls::io::guard_inputs();
    gcls::gpu::check_gpu_required_env()?;
    gcls::mem::precheck_peak_rss_file()?;
    gcls::stack::set_allow_outside(cli.allow_outside);
    gcls::app::progress_bar::install(cli.quiet);
    let device = cli.device;
    match cli.command {
        Command::Info => cmd_info(device),
        Command::Patterns(a) => cmd_patterns(a, device),
        Command::Stack(a) => cmd_stack(a),
        Command::Decode(a) => cmd_decode(a, device),
        Command::Synth(a) => cmd_synth(a, device),
        Command::Demo(a) => cmd_demo(a, device),
        Command::Calibrate(a) => cmd_calibrate(a, device),
        Command::Measure(a) => cmd_measure(a, device),
        Command::Errormap(a) => cmd_errormap(a),
        Command::Accuracy(a) => cmd_accuracy(a, device),
        Command::Errormodel(a) => cmd_errormodel(a, device),
        Command::Bench(a) => match a.what {
            None => cmd_bench_suite(a.quick, a.peers, a.out, device),
            Some(BenchWhat::Height(a)) => cmd_bench_height(a, device),
            Some(BenchWhat::Synth(a)) => cmd_bench_synth(a, device),
            Some(BenchWhat::Decode(a)) => cmd_bench_decode(a, device),
        },
        Command::Plan(a) => cmd_plan(a, device),
        Command::Inspect(a) => cmd_inspect(a, device),
    }
}

fn cmd_info(device: Option<DeviceChoice>) -> Result<()> {
    match open_device(device)? {
        Some(ctx) => {
            let l = &ctx.limits;
            println!("adapter: {}", ctx.info.name);
            println!("backend: {:?}", ctx.info.backend);
            println!("type: {:?}", ctx.info.device_type);
            println!("driver: {} {}", ctx.info.driver, ctx.info.driver_info);
            println!("max_buffer_size: {} MiB", l.max_buffer_size >> 20);
            println!(
                "max_storage_buffer_binding_size: {} MiB",
                l.max_storage_buffer_binding_size >> 20
            );
            println!(
                "max_storage_buffers_per_shader_stage: {}",
                l.max_storage_buffers_per_shader_stage
            );
            println!(
                "max_compute_workgroup_storage_size: {} KiB",
                l.max_compute_workgroup_storage_size >> 10
            );
            println!(
                "max_compute_invocations_per_workgroup: {}",
                l.max_compute_invocations_per_workgroup
            );
            println!(
                "max_compute_workgroups_per_dimension: {}",
                l.max_compute_workgroups_per_dimension
            );
        }
        None => println!(
            "adapter: none (CPU path, {} threads)",
            rayon::current_num_threads()
        ),
    }
    Ok(())
}

fn cmd_patterns(a: PatternsArgs, device: Option<DeviceChoice>) -> Result<()> {
    let set = a.pattern.pattern_set()?;
    let gpu = open_device(device)?;
    let n = gcls::pattern::write_projector_frames(&set, &a.out, gpu.as_ref())?;
    println!(
        "wrote {n} frames of {}x{} px and patterns.json to {}",
        set.projector.width,
        set.projector.height,
        shown(&a.out)
    );
    Ok(())
}

fn cmd_stack(a: StackArgs) -> Result<()> {
    let set = a
        .layout
        .pattern_from_flags(a.patterns.as_deref(), a.projector, &a.axes, |p| {
            Ok(gcls::pattern::PatternManifest::load(p)?.pattern)
        })?;
    let roles = a.layout.frames(&set);
    let path = a.dir.join(gcls::stack::MANIFEST_NAME);
    if path.exists() && !a.force {
        return Err(Error::param(
            "--force",
            format!("{} exists; pass --force to replace it", shown(&path)),
        ));
    }
    let manifest = gcls::stack::Manifest::for_directory_in_order(
        &a.dir,
        &set,
        &roles,
        a.layout.name(),
        a.bit_depth,
    )?;
    let mut files = gcls::io::OutputFiles::new();
    files.add(
        &path,
        gcls::io::FileKind::Forced,
        &json_bytes(&path, &manifest)?,
    )?;
    files.commit()?;
    println!(
        "wrote {}: {} frames of {}x{} px, {}-bit ({} first, {} last)",
        shown(&path),
        manifest.frames.len(),
        manifest.camera.width,
        manifest.camera.height,
        manifest.camera.bit_depth,
        manifest.frames[0].file,
        manifest.frames[manifest.frames.len() - 1].file
    );
    Ok(())
}

fn cmd_decode(a: DecodeArgs, device: Option<DeviceChoice>) -> Result<()> {
    let config = DecodeConfig::with_flags(&DecodeFlags {
        min_contrast: a.min_contrast,
        saturation: a.saturation,
        min_bit_margin: a.min_bit_margin,
        read_noise: a.read_noise,
        shot_gain: a.shot_gain,
        gray_edge_blur: a.gray_edge_blur,
        mixed_max_chi2: a.mixed_max_chi2,
        gray_edge_level: a.gray_edge_level.and_then(|e| e.0),
        settle_radius: a.settle_radius,
        edge_jump: a.edge_jump,
    })?;
    let gpu = open_device(device)?;
    let (summary, _) = gcls::decode::run(&a.stack, &a.out, &config, gpu.as_ref())?;
    println!("{summary} -> {}", shown(&a.out));
    Ok(())
}

fn cmd_synth(a: SynthArgs, device: Option<DeviceChoice>) -> Result<()> {
    let overrides = SceneOverrides {
        axes: a.axes,
        period_px: a.period,
        gray_only_unit_px: a.gray_only_unit,
        no_inverse: a.no_inverse,
        supersampling: a.supersampling,
        seed: a.seed,
    };
    let scene = Scene::load_with(&a.scene, &overrides)?;
    gcls::io::precheck_dir(&a.out)?;
    let gpu = open_device(device)?;
    let rendered = gcls::synth::render(&scene, gpu.as_ref(), &mut |_, _| {})?;
    gcls::synth::write(&rendered, &scene, &a.out)?;
    println!("{rendered} -> {}", shown(&a.out));
    Ok(())
}

fn cmd_demo(a: DemoArgs, device: Option<DeviceChoice>) -> Result<()> {
    let gpu = open_device(device)?;
    let opts = gcls::app::demo::DemoOptions {
        out: a.out,
        full: a.full,
        assets: a.assets,
    };
    let report = gcls::app::demo::run(&opts, gpu.as_ref())?;
    println!("{report}");
    Ok(())
}

fn cmd_calibrate(a: CalibrateArgs, device: Option<DeviceChoice>) -> Result<()> {
    let gpu = open_device(device)?;
    let opts = gcls::calibrate::CalibOptions { force: a.force };
    let (summary, _) = gcls::calibrate::run_with(&a.config, &a.out, gpu.as_ref(), &opts)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&summary).unwrap_or_default()
    );
    println!("{summary} -> {}", shown(&a.out));
    Ok(())
}

fn cmd_measure(a: MeasureArgs, device: Option<DeviceChoice>) -> Result<()> {
    let gpu = open_device(device)?;
    let (summary, _) = gcls::measure::run(&a.stack, &a.calib, &a.out, gpu.as_ref())?;
    println!("{summary} -> {}", shown(&a.out));
    Ok(())
}

fn cmd_errormap(a: ErrormapArgs) -> Result<()> {
    let opts = gcls::errormap::ErrorMapOptions { range_mm: a.range };
    let summary = gcls::errormap::run(&a.points, &a.mesh, &a.out, &opts)?;
    println!("{summary} -> {}", shown(&a.out));
    Ok(())
}

fn cmd_accuracy(a: AccuracyArgs, device: Option<DeviceChoice>) -> Result<()> {
    let opts = gcls::app::accuracy::AccuracyOptions::from_flags(
        a.quick,
        a.camera,
        a.supersampling,
        a.nominal_only,
        a.seed,
    );
    let gpu = open_device(device)?;
    let out = a.out;
    let md = out.with_extension("md");
    gcls::io::precheck_file(&out, gcls::io::FileKind::Json)?;
    let md_kind = gcls::io::FileKind::Header(gcls::app::accuracy::TABLE_HEADER);
    gcls::io::precheck_file(&md, md_kind)?;
    let report = gcls::app::accuracy::run_study(&opts, gpu.as_ref())?;
    let table = report.to_string();
    // The report and its table commit together.
    let mut files = gcls::io::OutputFiles::new();
    files.add(&out, gcls::io::FileKind::Json, &json_bytes(&out, &report)?)?;
    files.add(&md, md_kind, table.as_bytes())?;
    files.commit()?;
    println!("{table}");
    println!("wrote {} and {}", shown(&out), shown(&md));
    Ok(())
}

fn cmd_errormodel(
    a: gcls::errormodel::cli::ErrormodelArgs,
    device: Option<DeviceChoice>,
) -> Result<()> {
    let gpu = open_device(device)?;
    gcls::errormodel::cli::run_cli(&a, gpu.as_ref())
}

fn cmd_bench_suite(
    quick: bool,
    peers: bool,
    out: PathBuf,
    device: Option<DeviceChoice>,
) -> Result<()> {
    let gpu = open_device(device)?;
    let opts = gcls::app::bench::suite::SuiteOptions {
        quick,
        peers,
        out: out.clone(),
    };
    let report = gcls::app::bench::suite::run(&opts, gpu.as_ref())?;
    println!("{report}");
    println!("wrote {}", shown(&out));
    Ok(())
}

fn cmd_bench_height(a: BenchHeightArgs, device: Option<DeviceChoice>) -> Result<()> {
    gcls::io::precheck_file(&a.out, gcls::io::FileKind::Json)?;
    let gpu = open_device(device)?;
    let report = gcls::measure::bench(a.camera.0, a.camera.1, a.repeat, gpu.as_ref())?;
    print_and_write(&a.out, &report)
}

fn cmd_bench_synth(a: BenchSynthArgs, device: Option<DeviceChoice>) -> Result<()> {
    use gcls::app::bench::synth::SynthBenchOptions;
    if let Some(dir) = a.export {
        let camera = SynthBenchOptions::camera_for(a.camera, a.quick);
        let sub = a.subdivisions.first().copied().unwrap_or(3);
        let scene = gcls::app::bench::synth::bench_scene(camera.0, camera.1, sub)?;
        gcls::app::bench::synth::export(&scene, &dir)?;
        println!(
            "wrote the bench scene ({} triangles) to {}",
            scene.mesh.triangles.len(),
            shown(&dir)
        );
        return Ok(());
    }
    gcls::io::precheck_file(&a.out, gcls::io::FileKind::Json)?;
    let gpu = open_device(device)?;
    let opts = SynthBenchOptions::from_flags(
        a.camera,
        a.quick,
        a.subdivisions,
        !a.no_cpu,
        !a.no_peers,
        a.peers_budget,
    )?;
    let report = gcls::app::bench::synth::synth(&opts, gpu.as_ref())?;
    print_and_write(&a.out, &report)
}

fn cmd_bench_decode(a: BenchDecodeArgs, device: Option<DeviceChoice>) -> Result<()> {
    gcls::io::precheck_file(&a.out, gcls::io::FileKind::Json)?;
    let gpu = open_device(device)?;
    let opts =
        gcls::app::bench::DecodeBenchOptions::from_flags(a.camera, a.quick, a.repeat, !a.no_peers);
    let report = gcls::app::bench::decode(&opts, gpu.as_ref())?;
    print_and_write(&a.out, &report)
}

fn cmd_plan(a: PlanArgs, device: Option<DeviceChoice>) -> Result<()> {
    let gpu = open_device(device)?;
    let config = gcls::plan::PlanConfig::from_flags(a.config.as_deref(), a.camera)?;
    let plan = gcls::plan::run(&a.part, &a.out, &config, gpu.as_ref())?;
    println!("{plan}");
    println!("wrote {}", shown(&a.out));
    Ok(())
}

fn cmd_inspect(a: InspectArgs, device: Option<DeviceChoice>) -> Result<()> {
    let gpu = open_device(device)?;
    let opts =
        gcls::inspect::InspectOptions::from_flags(a.pose_error_mm, a.pose_error_deg, a.icp, a.seed);
    let report = gcls::inspect::run(&a.part, &a.plan, &a.out, &opts, gpu.as_ref())?;
    println!("{report} -> {}", shown(&a.out));
    Ok(())
}

fn main() -> ExitCode {
    gcls::gpu::quiet_window_system_probe();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if e.use_stderr() => {
            // A refused flag value is echoed cut, not whole (a 10-MB argument).
            eprintln!(
                "{}",
                gcls::limits::cut_long_lines(e.render().to_string().trim_end())
            );
            return ExitCode::from(2);
        }
        Err(e) => e.exit(),
    };
    let mut result = run(cli);
    let peak = match gcls::interrupt::stopped() {
        true => Ok(()),
        false => gcls::mem::report_peak_rss(),
    };
    if let Err(e) = peak {
        if result.is_ok() {
            result = Err(e);
        } else {
            eprintln!("gcls: error: {}", gcls::io::escape_controls(&e.to_string()));
        }
    }
    match result {
        Ok(()) => ExitCode::SUCCESS,
        // An error after a signal stopped the run comes from its cleanup (files removed under
        // a reader): the interrupt is what happened.
        Err(e) if matches!(e, Error::Interrupted) || gcls::interrupt::stopped() => {
            // The signal watcher removes the partial outputs and exits with 128 + the signal.
            gcls::interrupt::wait_for_watcher();
            eprintln!("gcls: interrupted; no output was written");
            ExitCode::from(gcls::interrupt::interrupted_status())
        }
        Err(e) => {
            eprintln!("gcls: error: {}", gcls::io::escape_controls(&e.to_string()));
            ExitCode::FAILURE
        }
    }
}
