//! Times the decode kernel alone on CPU and GPU, GCLS and Gray-only (for profiling):
//! `cargo run --release --example profile_decode`.
use gcls::decode::{decode, DecodeConfig, Timings};
use gcls::pattern::*;

fn time(label: &str, stack: &gcls::stack::Stack, gpu: Option<&gcls::gpu::GpuContext>) {
    let config = DecodeConfig::default();
    decode(stack, &config, gpu, &mut Timings::default()).unwrap();
    let mut best = f64::MAX;
    for _ in 0..5 {
        let mut t = Timings::default();
        decode(stack, &config, gpu, &mut t).unwrap();
        best = best.min(t.kernel_s);
    }
    println!(
        "{label}: {:.1} ms, {:.1} Mpix/s",
        best * 1e3,
        stack.pixels() as f64 / best / 1e6
    );
}

fn main() {
    let (stack, _) = gcls::bench::bench_stack(1024, 750).unwrap();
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
    if let Some(ctx) = &ctx {
        time("gpu gcls", &stack, Some(ctx));
        time("gpu gray", &g, Some(ctx));
    }
}
