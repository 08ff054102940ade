//! Criterion benchmark of the error model's planner loop: the likelihood of 99 % accuracy
//! (eqs. 17–27 of paper 000) for the five experiment-2 settings, one setting at a time on one
//! thread (`single`) and 1000 settings over rayon (`parallel`). Throughput in settings.

#![expect(
    missing_docs,
    reason = "criterion_group! generates an undocumented function"
)]

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rayon::prelude::*;

use gcls::errormodel::params::{Acceptance, CameraModel, GridOptions, PoseSigma};
use gcls::errormodel::{paper_settings, total};

fn bench(c: &mut Criterion) {
    let (cam, pose, acc) = (
        CameraModel::paper(),
        PoseSigma::paper(),
        Acceptance::default(),
    );
    let settings = paper_settings();
    let mut group = c.benchmark_group("errormodel_likelihood");
    for points in [64usize, 128, 256] {
        let grid = GridOptions {
            points,
            ..Default::default()
        };
        group.throughput(Throughput::Elements(settings.len() as u64));
        group.bench_with_input(BenchmarkId::new("single", points), &grid, |b, g| {
            b.iter(|| {
                settings
                    .iter()
                    .map(|s| total::likelihood(&cam, &pose, s, &acc, g).unwrap())
                    .sum::<f64>()
            })
        });
        group.throughput(Throughput::Elements(1000));
        group.bench_with_input(BenchmarkId::new("parallel", points), &grid, |b, g| {
            b.iter(|| {
                (0..1000)
                    .into_par_iter()
                    .map(|i| {
                        let s = &settings[i % settings.len()];
                        total::likelihood(&cam, &pose, s, &acc, g).unwrap()
                    })
                    .sum::<f64>()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
