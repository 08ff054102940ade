//! Criterion benchmark of the decode kernel: CPU twin against the GPU (whatever adapter is
//! present), on the default GCLS column stack of a 1920×1080 projector (26 frames).
//! `GCLS_BENCH_SIZE=4096x3000` sets the camera (default 1024x750).

#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented function"
)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

use gcls::decode::{decode, DecodeConfig, Timings};
use gcls::gpu::{DeviceChoice, GpuContext};

fn bench(c: &mut Criterion) {
    let size = std::env::var("GCLS_BENCH_SIZE").unwrap_or_else(|_| "1024x750".into());
    let (w, h) = size
        .split_once('x')
        .map(|(w, h)| (w.parse().unwrap(), h.parse().unwrap()))
        .expect("WIDTHxHEIGHT");
    let (stack, _) = gcls::app::bench::bench_stack(w, h).expect("bench stack");
    let config = DecodeConfig::default();
    let mut group = c.benchmark_group("decode");
    group.sample_size(10);
    group.throughput(Throughput::Elements(w as u64 * h as u64));
    group.bench_with_input(BenchmarkId::new("cpu", &size), &stack, |b, s| {
        b.iter(|| decode(s, &config, None, &mut Timings::default()).unwrap())
    });
    if let Ok(Some(ctx)) = GpuContext::open(DeviceChoice::Auto) {
        group.bench_with_input(BenchmarkId::new("gpu", &size), &stack, |b, s| {
            b.iter(|| decode(s, &config, Some(&ctx), &mut Timings::default()).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
