//! Times the decode kernel alone on CPU and GPU, GCLS and Gray-only (for profiling):
//! `cargo run --release --example profile_decode [WIDTHxHEIGHT]`. Prints the best wall time
//! and the median process CPU time (all threads, driver included) per decode, which is the
//! steadier figure on a shared machine; then the CPU twin's Gray code read on bytes against
//! f32 lanes, with and without inverse frames.
use gcls::decode::{decode, DecodeConfig, Timings};
use gcls::pattern::*;

/// User + system CPU seconds of this process so far (all threads), from /proc/self/stat.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = after
        .split_whitespace()
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    // Fields 14 and 15 of the file (utime, stime) are 11 and 12 after the ')'.
    (f.get(11).unwrap_or(&0.0) + f.get(12).unwrap_or(&0.0)) / 100.0
}

fn time(label: &str, stack: &gcls::stack::Stack, gpu: Option<&gcls::gpu::GpuContext>) {
    time_with(label, stack, gpu, &DecodeConfig::default())
}

fn time_with(
    label: &str,
    stack: &gcls::stack::Stack,
    gpu: Option<&gcls::gpu::GpuContext>,
    config: &DecodeConfig,
) {
    decode(stack, config, gpu, &mut Timings::default()).unwrap();
    let mut best = f64::MAX;
    let mut cpu = Vec::new();
    for _ in 0..7 {
        let mut t = Timings::default();
        let c0 = cpu_seconds();
        decode(stack, config, gpu, &mut t).unwrap();
        cpu.push(cpu_seconds() - c0);
        best = best.min(t.kernel_s);
    }
    cpu.sort_by(f64::total_cmp);
    println!(
        "{label}: {:.1} ms, {:.1} Mpix/s; CPU time {:.0} ms",
        best * 1e3,
        stack.pixels() as f64 / best / 1e6,
        cpu[cpu.len() / 2] * 1e3
    );
}

/// The CPU kernel alone (`decode_view_with`, outputs allocated once) with the Gray code read
/// on bytes and in f32 lanes, alternated, best of 7 each.
fn time_readers(label: &str, stack: &gcls::stack::Stack, config: &DecodeConfig) {
    use gcls::decode::cpu::{decode_view_with, KernelChoice};
    let params = gcls::decode::params::DecodeParams::new(&stack.manifest, config);
    let mut out = gcls::decode::DecodeOutput::empty(&stack.manifest);
    let mut best = [f64::MAX; 2];
    let mut cpu = [Vec::new(), Vec::new()];
    for _ in 0..8 {
        for (k, f32_gray) in [false, true].into_iter().enumerate() {
            let choice = KernelChoice {
                f32_gray,
                ..KernelChoice::auto()
            };
            let (t, c0) = (std::time::Instant::now(), cpu_seconds());
            decode_view_with(&stack.view(), &params, &mut out, 0, choice);
            best[k] = best[k].min(t.elapsed().as_secs_f64());
            cpu[k].push(cpu_seconds() - c0);
        }
    }
    let px = stack.pixels() as f64;
    for (k, name) in ["Gray on bytes", "Gray in f32 lanes"].iter().enumerate() {
        cpu[k].sort_by(f64::total_cmp);
        println!(
            "cpu kernel, {label}, {name}: {:.1} ms, {:.1} Mpix/s; CPU time {:.0} ms",
            best[k] * 1e3,
            px / best[k] / 1e6,
            cpu[k][cpu[k].len() / 2] * 1e3
        );
    }
}

fn main() {
    let (w, h) = std::env::args()
        .nth(1)
        .and_then(|s| {
            let (w, h) = s.split_once('x')?;
            Some((w.parse().ok()?, h.parse().ok()?))
        })
        .unwrap_or((1024, 750));
    // `GCLS_PROFILE_KERNEL=N`: only the CPU kernel on the GCLS stack, N times (for `perf`);
    // `GCLS_PROFILE_BITS=16`: a 16-bit camera; `GCLS_ONE_REGISTER=1`: the AVX2 lanes one
    // register a step; `GCLS_F32_GRAY=1`: the Gray code in f32 lanes; `GCLS_PROFILE_STACK=DIR`:
    // the stack in DIR.
    if let Some(n) = std::env::var("GCLS_PROFILE_KERNEL")
        .ok()
        .and_then(|s| s.parse::<u32>().ok())
    {
        let bits = std::env::var("GCLS_PROFILE_BITS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(8);
        // `GCLS_PROFILE_STACK=DIR`: a stack read from DIR (as `gcls bench decode` wrote it)
        // instead of one synthesized here.
        let stack = match std::env::var_os("GCLS_PROFILE_STACK") {
            Some(dir) => gcls::stack::Stack::read(std::path::Path::new(&dir)).unwrap(),
            None => {
                gcls::app::bench::bench_stack_depth(w, h, true, bits)
                    .unwrap()
                    .0
            }
        };
        use gcls::decode::cpu::{decode_view_with, KernelChoice};
        let params =
            gcls::decode::params::DecodeParams::new(&stack.manifest, &DecodeConfig::default());
        let mut out = gcls::decode::DecodeOutput::empty(&stack.manifest);
        let one = std::env::var_os("GCLS_ONE_REGISTER").is_some();
        let f32_gray = std::env::var_os("GCLS_F32_GRAY").is_some();
        let choice = KernelChoice {
            one_register: one,
            f32_gray,
            ..KernelChoice::auto()
        };
        let mut times = Vec::new();
        for _ in 0..n {
            let t = std::time::Instant::now();
            decode_view_with(&stack.view(), &params, &mut out, 0, choice);
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let px = stack.pixels() as f64 / 1e6;
        println!(
            "cpu kernel, gcls, {bits}-bit, {}, Gray {}: best {:.1} ms ({:.1} Mpix/s), median \
             {:.1} ms ({:.1} Mpix/s)",
            choice.lanes(),
            if f32_gray || bits > 8 { "f32" } else { "u8" },
            times[0] * 1e3,
            px / times[0],
            times[n as usize / 2] * 1e3,
            px / times[n as usize / 2]
        );
        return;
    }
    let (stack, _) = gcls::app::bench::bench_stack(w, h).unwrap();
    let mut g = stack.clone();
    g.manifest.pattern =
        PatternSet::gray_only(g.manifest.pattern.projector, &[Axis::Columns], 8, true).unwrap();
    g.manifest
        .frames
        .retain(|f| !matches!(f.role, FrameRole::Line { .. }));
    g.frames.truncate(18);
    let ctx = gcls::gpu::GpuContext::open_required().ok();
    time("cpu gcls", &stack, None);
    time("cpu gray", &g, None);
    // Without inverses the Gray edge level is measured on sampled rows before the decode.
    let (plain, _) = gcls::app::bench::bench_stack_with(w, h, false).unwrap();
    time("cpu gcls, no inverses, edge level measured", &plain, None);
    let given = DecodeConfig {
        gray_edge_level: Some(0.5),
        ..DecodeConfig::default()
    };
    time_with(
        "cpu gcls, no inverses, edge level given",
        &plain,
        None,
        &given,
    );
    time_readers("gcls, inverses", &stack, &DecodeConfig::default());
    time_readers("gcls, no inverses, e = 0.5", &plain, &given);
    let at = DecodeConfig {
        gray_edge_level: Some(0.26),
        ..DecodeConfig::default()
    };
    time_readers("gcls, no inverses, e = 0.26", &plain, &at);
    let mut gp = plain.clone();
    gp.manifest.pattern =
        PatternSet::gray_only(gp.manifest.pattern.projector, &[Axis::Columns], 8, false).unwrap();
    let keep: Vec<bool> = gp
        .manifest
        .frames
        .iter()
        .map(|f| !matches!(f.role, FrameRole::Line { .. }))
        .collect();
    gp.manifest
        .frames
        .retain(|f| !matches!(f.role, FrameRole::Line { .. }));
    let mut k = keep.iter();
    gp.frames.retain(|_| *k.next().unwrap());
    gp.manifest
        .validate(std::path::Path::new("gray-no-inverse"))
        .unwrap();
    time_readers("gray, no inverses, e = 0.5", &gp, &given);
    if let Some(ctx) = &ctx {
        time("gpu gcls", &stack, Some(ctx));
        time("gpu gray", &g, Some(ctx));
    }
}
