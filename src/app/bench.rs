//! `gcls bench decode`: decoding throughput and end-to-end time, GPU against the CPU twin on
//! the same stack in one run, with the Python peers (a vectorised numpy GCLS decoder and
//! OpenCV's GrayCodePattern, `bench/peers.py`) when python3 is present.

pub mod cpu_time;
pub mod files;
pub mod suite;
pub mod synth;

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::decode::{DecodeConfig, Timings};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::pattern::{Axis, PatternSet, Projector};
use crate::stack::{CameraInfo, Stack};
use crate::synthetic::AnalyticScene;

/// What to run.
#[derive(Clone, Debug)]
pub struct DecodeBenchOptions {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Kernel repetitions; the best is kept.
    pub repeat: u32,
    /// Run the Python peers.
    pub peers: bool,
    /// Also measure the stack's files as PNG and JPEG ([`files`]).
    pub files: bool,
}

impl DecodeBenchOptions {
    /// The run `gcls bench decode` flags name: `camera` (W × H px), 1024 × 750 with `quick`.
    pub fn from_flags(camera: (u32, u32), quick: bool, repeat: u32, peers: bool) -> Self {
        let camera = if quick { (1024, 750) } else { camera };
        DecodeBenchOptions {
            width: camera.0,
            height: camera.1,
            repeat,
            peers,
            files: true,
        }
    }
}

/// One path's figures.
#[derive(Clone, Debug, Default, Serialize)]
pub struct PathFigures {
    /// Kernel time (s).
    pub kernel_s: f64,
    /// Kernel throughput (Mpix/s).
    pub kernel_mpix_per_s: f64,
    /// Upload of the frames to the device (s; 0 on the CPU).
    pub upload_s: f64,
    /// Read-back of the maps from the device (s; 0 on the CPU).
    pub readback_s: f64,
    /// `decode()` from a stack in memory to the maps (s).
    pub end_to_end_s: f64,
    /// The phases of that end-to-end run.
    pub end_to_end_timings: Timings,
}

/// The benchmark's report (written as JSON).
#[derive(Clone, Debug, Serialize)]
pub struct DecodeBenchReport {
    /// Camera size (px): width, height.
    pub camera: [u32; 2],
    /// Frames in the stack.
    pub frames: usize,
    /// Size of the stack's samples (MB).
    pub stack_mb: f64,
    /// The GPU adapter's name, or what stood in for it.
    pub adapter: String,
    /// The CPU model.
    pub cpu: String,
    /// CPU cores used.
    pub cores: usize,
    /// The commit gcls was built from ([`crate::provenance::BUILD_COMMIT`]).
    pub commit: String,
    /// Reading the stack's files once, frames in parallel (s).
    pub read_files_once_s: f64,
    /// The CPU twin's figures.
    pub cpu_path: PathFigures,
    /// The GPU kernel's figures, where an adapter ran.
    pub gpu_path: Option<PathFigures>,
    /// GPU over CPU kernel throughput.
    pub gpu_over_cpu_kernel: Option<f64>,
    /// RMS decode error against the true projector coordinates (px).
    pub rms_error_px: f64,
    /// The peers' figures (numpy, OpenCV), as bench/peers.py reports them.
    pub peers: Option<serde_json::Value>,
    /// The stack's files as PNG and as JPEG: reading against decoding end to end, peak memory
    /// against the bound ([`files`]).
    pub file_stacks: Vec<files::FileStackFigures>,
    /// The CPU kernel alone on 1 and on all threads, per lane type, against the memory floor.
    pub cpu_kernel: Option<CpuKernelFigures>,
}

/// One timing of the CPU kernel alone (into output maps allocated and touched beforehand).
#[derive(Clone, Debug, Serialize)]
pub struct KernelRun {
    /// "avx2+fma x2" (two registers a step), "avx2+fma" (one) or "portable".
    pub lanes: String,
    /// Whether the Gray code is read on bytes (8-bit samples) or in f32 lanes.
    pub gray_on_bytes: bool,
    /// Threads of the run.
    pub threads: usize,
    /// Best time of the run (s).
    pub seconds: f64,
    /// Throughput (Mpix/s).
    pub mpix_per_s: f64,
    /// Throughput per thread (Mpix/s).
    pub mpix_per_s_per_core: f64,
    /// The memory floor (bytes read / measured read bandwidth) over this time.
    pub fraction_of_memory_floor: f64,
}

/// The CPU kernel's figures: runs on 1 and on all threads, and the memory floor.
#[derive(Clone, Debug, Serialize)]
pub struct CpuKernelFigures {
    /// Bytes of samples each decode reads (every frame once).
    pub bytes_read: f64,
    /// A streaming read over the stack's frames on all threads (GB/s), measured in this run.
    pub read_bandwidth_gb_per_s: f64,
    /// `bytes_read / read_bandwidth`: the time no decode can beat (s).
    pub memory_floor_s: f64,
    /// The runs, on one thread and on all.
    pub runs: Vec<KernelRun>,
    /// Speed on all threads over speed on one (AVX2 lanes, Gray on bytes).
    pub scaling: f64,
}

/// Sums `bufs` as u64 words on the current rayon pool: a streaming read of every byte; returns
/// the seconds of the best of `repeat`.
pub(crate) fn streaming_read_s(bufs: &[&[u8]], repeat: u32) -> f64 {
    use rayon::prelude::*;
    let mut best = f64::MAX;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let sum: u64 = bufs
            .par_iter()
            .flat_map(|f| f.par_chunks(1 << 20))
            .map(|c| {
                let (head, words, tail) = bytemuck::pod_align_to::<u8, u64>(c);
                let mut acc = [0u64; 4];
                for w in words.chunks_exact(4) {
                    for k in 0..4 {
                        acc[k] = acc[k].wrapping_add(w[k]);
                    }
                }
                let rest = words.chunks_exact(4).remainder();
                acc.iter()
                    .chain(rest)
                    .fold(0u64, |a, &b| a.wrapping_add(b))
                    .wrapping_add(head.iter().chain(tail).map(|&b| b as u64).sum::<u64>())
            })
            .reduce(|| 0, u64::wrapping_add);
        std::hint::black_box(sum);
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

/// Fills `buf` with a byte on the current rayon pool: a streaming write of every byte into
/// pages touched beforehand (an untimed pass); returns the seconds of the best of `repeat`.
pub(crate) fn streaming_write_s(buf: &mut [u8], repeat: u32) -> f64 {
    use rayon::prelude::*;
    let mut best = f64::MAX;
    for k in 0..=repeat.max(1) {
        let t = Instant::now();
        buf.par_chunks_mut(1 << 20).for_each(|c| c.fill(k as u8));
        std::hint::black_box(&mut *buf);
        if k > 0 {
            best = best.min(t.elapsed().as_secs_f64());
        }
    }
    best
}

/// Times the CPU kernel alone (`decode::cpu::decode_view_with`, outputs allocated and touched
/// once beforehand) on a 1-thread and an all-thread rayon pool, on the AVX2 and the portable
/// lanes, with the Gray code read on bytes and in f32 lanes, and a streaming read of the same
/// bytes for the memory floor.
pub fn cpu_kernel_figures(
    stack: &Stack,
    config: &DecodeConfig,
    repeat: u32,
) -> Result<CpuKernelFigures> {
    use crate::decode::cpu::{decode_view_with, KernelChoice};
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    let pool = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::param("threads", format!("a rayon pool of {n} threads: {e}")))
    };
    let all = pool(threads)?;
    let bytes_read = stack
        .frames
        .iter()
        .map(|f| f.as_bytes().len())
        .sum::<usize>() as f64;
    let frames: Vec<&[u8]> = stack.frames.iter().map(|f| f.as_bytes()).collect();
    let read_s = all.install(|| streaming_read_s(&frames, repeat.max(3)));
    let floor = read_s;
    let params = crate::decode::params::DecodeParams::new(&stack.manifest, config);
    let mut out = crate::decode::DecodeOutput::empty(&stack.manifest);
    let view = stack.view();
    let mpix = stack.pixels() as f64 / 1e6;
    let mut runs = Vec::new();
    let fastest = KernelChoice::auto();
    let mut cases = vec![(1, fastest), (threads, fastest)];
    if fastest.lanes() != "portable" {
        for c in [
            KernelChoice {
                one_register: true,
                ..fastest
            },
            KernelChoice {
                portable: true,
                ..fastest
            },
        ] {
            cases.push((threads, c));
        }
    }
    cases.push((
        threads,
        KernelChoice {
            f32_gray: true,
            ..fastest
        },
    ));
    for (n, choice) in cases {
        let p = pool(n)?;
        let mut best = f64::MAX;
        // One untimed run touches the output pages.
        for k in 0..=repeat.max(1) {
            let t = Instant::now();
            p.install(|| decode_view_with(&view, &params, &mut out, 0, choice));
            if k > 0 {
                best = best.min(t.elapsed().as_secs_f64());
            }
        }
        let gray_on_bytes = !choice.f32_gray && stack.manifest.camera.bit_depth == 8;
        runs.push(KernelRun {
            lanes: choice.lanes().into(),
            gray_on_bytes,
            threads: n,
            seconds: best,
            mpix_per_s: mpix / best,
            mpix_per_s_per_core: mpix / best / n as f64,
            fraction_of_memory_floor: floor / best,
        });
    }
    let scaling = runs[1].mpix_per_s / runs[0].mpix_per_s;
    Ok(CpuKernelFigures {
        bytes_read,
        read_bandwidth_gb_per_s: bytes_read / read_s / 1e9,
        memory_floor_s: floor,
        runs,
        scaling,
    })
}

impl CpuKernelFigures {
    /// The rows `gcls bench decode` prints for the CPU kernel alone.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "CPU kernel alone (outputs allocated beforehand); memory floor: {:.0} MB at {:.1} GB/s \
             (streaming read, all threads) = {:.3} s",
            self.bytes_read / 1e6,
            self.read_bandwidth_gb_per_s,
            self.memory_floor_s
        );
        let _ = writeln!(
            s,
            "{:<34} {:>10} {:>10} {:>10} {:>8}",
            "", "seconds", "Mpix/s", "per core", "floor"
        );
        for r in &self.runs {
            let name = format!(
                "{}, Gray {}, {} thread{}",
                r.lanes,
                if r.gray_on_bytes { "u8" } else { "f32" },
                r.threads,
                if r.threads == 1 { "" } else { "s" }
            );
            let _ = writeln!(
                s,
                "{name:<34} {:>10.3} {:>10.1} {:>10.1} {:>7.1}%",
                r.seconds,
                r.mpix_per_s,
                r.mpix_per_s_per_core,
                100.0 * r.fraction_of_memory_floor
            );
        }
        let _ = writeln!(
            s,
            "CPU kernel scaling, 1 -> {} threads: {:.2}x",
            self.runs[1].threads, self.scaling
        );
        s
    }
}

/// The benchmark stack: the default GCLS column sequence of a 1920×1080 projector with inverse
/// frames (26 frames), seen by a `width × height` 8-bit camera.
pub fn bench_stack(width: u32, height: u32) -> Result<(Stack, Vec<f32>)> {
    bench_stack_with(width, height, true)
}

/// [`bench_stack`] with or without inverse frames.
pub fn bench_stack_with(width: u32, height: u32, inverse: bool) -> Result<(Stack, Vec<f32>)> {
    bench_stack_depth(width, height, inverse, 8)
}

/// [`bench_stack_with`] at a camera bit depth (8 to 16).
pub fn bench_stack_depth(
    width: u32,
    height: u32,
    inverse: bool,
    bit_depth: u32,
) -> Result<(Stack, Vec<f32>)> {
    let set = PatternSet::gcls(
        Projector {
            width: 1920,
            height: 1080,
        },
        &[Axis::Columns],
        8,
        2,
        inverse,
    )?;
    let scene = AnalyticScene {
        camera: CameraInfo {
            width,
            height,
            bit_depth,
        },
        u: [20.0, 1850.0 / width as f64, 30.0 / height as f64, 0.0],
        v: [0.0, 0.0, 1.0, 0.0],
        black: 0.15,
        white: 0.75,
        blur_px: 0.6,
        noise_lsb: 1.0,
        seed: 1,
        shadows: vec![],
    };
    let (stack, tu, _) = crate::synthetic::generate(&set, &scene);
    Ok((stack, tu))
}

fn best<T>(repeat: u32, mut f: impl FnMut() -> Result<(f64, T)>) -> Result<(f64, T)> {
    let mut best: Option<(f64, T)> = None;
    for _ in 0..repeat.max(1) {
        let (t, v) = f()?;
        if best.as_ref().is_none_or(|(b, _)| t < *b) {
            best = Some((t, v));
        }
    }
    Ok(best.unwrap())
}

/// Runs the decode benchmark.
pub fn decode(opts: &DecodeBenchOptions, gpu: Option<&GpuContext>) -> Result<DecodeBenchReport> {
    let (w, h) = (opts.width, opts.height);
    let mpix = (w as f64 * h as f64) / 1e6;
    eprintln!("gcls bench: synthesizing a {w}x{h} stack ...");
    let (stack, truth) = bench_stack(w, h)?;
    let config = DecodeConfig::default();

    eprintln!("gcls bench: CPU kernel ...");
    let (cpu_k, cpu_out) = best(opts.repeat, || {
        let mut t = Timings::default();
        let out = crate::decode::decode(&stack, &config, None, &mut t)?;
        Ok((t.kernel_s, out))
    })?;
    let rms = crate::decode::accuracy(&cpu_out, Axis::Columns, &truth).rms_error_px;
    drop(cpu_out);
    eprintln!("gcls bench: CPU kernel alone, 1 and all threads, memory floor ...");
    let cpu_kernel = Some(cpu_kernel_figures(&stack, &config, opts.repeat)?);

    let mut gpu_fig = None;
    if let Some(ctx) = gpu {
        eprintln!("gcls bench: GPU kernel on {} ...", ctx.info.name);
        let mut warm = Timings::default();
        crate::decode::decode(&stack, &config, Some(ctx), &mut warm)?;
        let (_, t) = best(opts.repeat, || {
            let mut t = Timings::default();
            crate::decode::decode(&stack, &config, Some(ctx), &mut t)?;
            Ok((t.kernel_s, t))
        })?;
        gpu_fig = Some(PathFigures {
            kernel_s: t.kernel_s,
            kernel_mpix_per_s: mpix / t.kernel_s,
            upload_s: t.upload_s,
            readback_s: t.readback_s,
            ..Default::default()
        });
    }

    let scratch = crate::io::Scratch::new()?;
    let stack_dir = scratch.path().join("stack");
    eprintln!(
        "gcls bench: writing the stack to {} ...",
        stack_dir.display()
    );
    stack.write(&stack_dir)?;
    let jpeg_dir = scratch.path().join("stack-jpeg");
    if opts.files {
        files::write_jpeg_stack(&stack, &jpeg_dir, files::BENCH_JPEG_QUALITY)?;
    }
    let frames = stack.frames.len();
    let stack_mb = stack
        .frames
        .iter()
        .map(|f| f.as_bytes().len())
        .sum::<usize>() as f64
        / 1e6;
    drop(stack);

    eprintln!("gcls bench: end to end ...");
    let (read_once, _) = best(1, || {
        let t = Instant::now();
        let s = Stack::read(&stack_dir)?;
        Ok((t.elapsed().as_secs_f64(), s.frames.len()))
    })?;
    let e2e = |g: Option<&GpuContext>, name: &str| -> Result<(f64, Timings)> {
        let t = Instant::now();
        let (s, _) = crate::decode::run(&stack_dir, &scratch.path().join(name), &config, g)?;
        Ok((t.elapsed().as_secs_f64(), s.timings_s))
    };
    let (cpu_e2e, cpu_t) = e2e(None, "out-cpu")?;
    let cpu_fig = PathFigures {
        kernel_s: cpu_k,
        kernel_mpix_per_s: mpix / cpu_k,
        end_to_end_s: cpu_e2e,
        end_to_end_timings: cpu_t,
        ..Default::default()
    };
    if let (Some(ctx), Some(fig)) = (gpu, gpu_fig.as_mut()) {
        let (t, tt) = e2e(Some(ctx), "out-gpu")?;
        fig.end_to_end_s = t;
        fig.end_to_end_timings = tt;
    }

    let mut file_stacks = Vec::new();
    if opts.files {
        eprintln!("gcls bench: PNG and JPEG files, read against end to end ...");
        file_stacks.push(files::measure(
            "PNG",
            &stack_dir,
            scratch.path(),
            opts.repeat,
        )?);
        file_stacks.push(files::measure(
            &format!("JPEG q{}", files::BENCH_JPEG_QUALITY),
            &jpeg_dir,
            scratch.path(),
            opts.repeat,
        )?);
    }

    let peers = if opts.peers {
        run_peers(
            &stack_dir,
            &scratch.path().join("out-cpu").join("columns_coord.npy"),
            scratch.path(),
        )
    } else {
        None
    };
    Ok(DecodeBenchReport {
        camera: [w, h],
        frames,
        stack_mb,
        adapter: gpu.map(|g| g.describe()).unwrap_or_else(|| "none".into()),
        cpu: crate::provenance::cpu_model(),
        cores: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        commit: crate::provenance::BUILD_COMMIT.into(),
        read_files_once_s: read_once,
        gpu_over_cpu_kernel: gpu_fig.as_ref().map(|g| cpu_k / g.kernel_s),
        cpu_path: cpu_fig,
        gpu_path: gpu_fig,
        rms_error_px: rms,
        peers,
        file_stacks,
        cpu_kernel,
    })
}

fn run_peers(stack_dir: &Path, coord: &Path, scratch: &Path) -> Option<serde_json::Value> {
    let json = scratch.join("peers.json");
    eprintln!("gcls bench: Python peers (numpy, OpenCV) ...");
    run_python(
        "peers.py",
        &[
            "--stack".as_ref(),
            stack_dir.as_os_str(),
            "--json".as_ref(),
            json.as_os_str(),
            "--gcls-coord".as_ref(),
            coord.as_os_str(),
        ],
        &json,
    )
}

/// Runs `bench/<script>` with `args` under python3 and reads the JSON it writes to `json`;
/// `None` (with a message) when python3, the script or its result is missing.
fn run_python(script: &str, args: &[&std::ffi::OsStr], json: &Path) -> Option<serde_json::Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("bench")
        .join(script);
    if !script.exists() {
        eprintln!("gcls bench: {} not found; skipping peers", script.display());
        return None;
    }
    match crate::interrupt::run_child(
        std::process::Command::new("python3")
            .arg(&script)
            .args(args),
    ) {
        Ok(s) if s.success() => std::fs::read_to_string(json)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok()),
        Ok(s) => {
            eprintln!("gcls bench: {} exited with {s}", script.display());
            None
        }
        Err(e) => {
            eprintln!("gcls bench: cannot run python3: {e}");
            None
        }
    }
}

/// The table `gcls bench decode` prints ([`DecodeBenchReport::table`]).
impl std::fmt::Display for DecodeBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.table())
    }
}

impl DecodeBenchReport {
    /// A plain-text table of the figures and ratios.
    pub fn table(&self) -> String {
        let mpix = self.camera[0] as f64 * self.camera[1] as f64 / 1e6;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "decode benchmark: {}x{} px, {} frames ({:.0} MB), CPU {} ({} cores), adapter {}, gcls at commit {}",
            self.camera[0],
            self.camera[1],
            self.frames,
            self.stack_mb,
            self.cpu,
            self.cores,
            self.adapter,
            self.commit
        );
        let _ = writeln!(s, "{:<34} {:>10} {:>10}", "", "seconds", "Mpix/s");
        let row = |s: &mut String, name: &str, t: f64| {
            let _ = writeln!(s, "{name:<34} {t:>10.3} {:>10.1}", mpix / t);
        };
        row(&mut s, "CPU kernel (rayon)", self.cpu_path.kernel_s);
        if let Some(g) = &self.gpu_path {
            row(&mut s, "GPU kernel", g.kernel_s);
            let _ = writeln!(s, "{:<34} {:>10.3}", "GPU upload", g.upload_s);
            let _ = writeln!(s, "{:<34} {:>10.3}", "GPU readback", g.readback_s);
        }
        row(&mut s, "read the files once", self.read_files_once_s);
        row(&mut s, "end to end, CPU", self.cpu_path.end_to_end_s);
        if let Some(g) = &self.gpu_path {
            row(&mut s, "end to end, GPU", g.end_to_end_s);
        }
        let peer = |key: &str, field: &str| {
            self.peers
                .as_ref()
                .and_then(|p| p.get(key))
                .and_then(|p| p.get(field))
                .and_then(|v| v.as_f64())
        };
        let best_gcls = self
            .gpu_path
            .as_ref()
            .map(|g| g.kernel_mpix_per_s)
            .unwrap_or(0.0)
            .max(self.cpu_path.kernel_mpix_per_s);
        if let Some(np) = peer("numpy_gcls", "mpix_per_s") {
            let _ = writeln!(
                s,
                "{:<34} {:>10} {:>10.1}   gcls/numpy {:.1}x",
                "numpy GCLS decoder",
                "",
                np,
                best_gcls / np
            );
        }
        if let Some(cv) = peer("opencv_graycode", "mpix_per_s_per_camera") {
            let _ = writeln!(
                s,
                "{:<34} {:>10} {:>10.2}   gcls/OpenCV {:.0}x",
                "OpenCV GrayCodePattern (per cam px)",
                "",
                cv,
                best_gcls / cv
            );
        }
        if let Some(r) = self.gpu_over_cpu_kernel {
            let _ = writeln!(s, "GPU/CPU kernel speed: {r:.2}x");
        }
        let _ = writeln!(
            s,
            "RMS error against truth (CPU path): {:.4} px",
            self.rms_error_px
        );
        s += &files::table(&self.file_stacks);
        if let Some(k) = &self.cpu_kernel {
            s.push_str(&k.table());
        }
        s
    }
}
