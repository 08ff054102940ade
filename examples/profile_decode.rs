//! Times the decode kernel alone on CPU and GPU, GCLS and Gray-only (for profiling):
//! `cargo run --release --example profile_decode [WIDTHxHEIGHT]`. Prints the best wall time
//! and the median process CPU time (all threads, driver included) per decode, which is the
//! steadier figure on a shared machine.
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

fn main() {
    let (w, h) = std::env::args()
        .nth(1)
        .and_then(|s| {
            let (w, h) = s.split_once('x')?;
            Some((w.parse().ok()?, h.parse().ok()?))
        })
        .unwrap_or((1024, 750));
    let (stack, _) = gcls::bench::bench_stack(w, h).unwrap();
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
    let (plain, _) = gcls::bench::bench_stack_with(w, h, false).unwrap();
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
    if let Some(ctx) = &ctx {
        time("gpu gcls", &stack, Some(ctx));
        time("gpu gray", &g, Some(ctx));
    }
}
