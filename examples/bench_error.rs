//! Error histogram of the bench stack (debug aid): `cargo run --release --example bench_error -- W H`.
fn main() {
    let a: Vec<u32> = std::env::args()
        .skip(1)
        .map(|s| s.parse().unwrap())
        .collect();
    let (stack, truth) = gcls::app::bench::bench_stack(a[0], a[1]).unwrap();
    let out =
        gcls::decode::decode(&stack, &Default::default(), None, &mut Default::default()).unwrap();
    let m = &out.axes[0];
    let mut worst: Vec<(f32, usize)> = (0..truth.len())
        .filter(|&i| out.mask[i] == 0)
        .map(|i| ((m.coord_px[i] - truth[i]).abs(), i))
        .collect();
    worst.sort_by(|x, y| y.0.total_cmp(&x.0));
    let n = worst.len() as f64;
    let rms = (worst.iter().map(|w| (w.0 as f64).powi(2)).sum::<f64>() / n).sqrt();
    println!(
        "valid {} rms {rms:.4} big(>0.5) {}",
        worst.len(),
        worst.iter().filter(|w| w.0 > 0.5).count()
    );
    for &(e, i) in worst.iter().take(8) {
        println!(
            "err {e:.3} at ({}, {}) truth {:.3} got {:.3} stripe {}",
            i % a[0] as usize,
            i / a[0] as usize,
            truth[i],
            m.coord_px[i],
            m.stripe[i]
        );
    }
}
