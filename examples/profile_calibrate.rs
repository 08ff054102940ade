//! Times the per-pixel calibration fit (`calibrate` kernel) on the CPU twin and the GPU, on
//! five noise-free planes of a synthetic pinhole rig with world X, Y (exploding vectors):
//! `cargo run --release --example profile_calibrate [WIDTHxHEIGHT]` (default 4096x3000).
//! Prints the best of three wall times and whether the two fits agree.
use std::time::Instant;

use gcls::calibrate::{fit_planes, FitPlane};
use gcls::synthetic::PinholeRig;

fn main() {
    let size = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "4096x3000".into());
    let (w, h) = size.split_once('x').expect("WIDTHxHEIGHT");
    let mut rig = PinholeRig::small();
    rig.camera_width = w.parse().unwrap();
    rig.camera_height = h.parse().unwrap();
    // Keep the small rig's field of view.
    rig.camera_focal_px *= rig.camera_width as f64 / 160.0;
    let heights = [0.0, 12.0, 24.5, 37.0, 51.0];
    let truths: Vec<_> = heights.iter().map(|&z| rig.plane(z)).collect();
    let planes: Vec<FitPlane> = heights
        .iter()
        .zip(&truths)
        .map(|(&z, t)| FitPlane {
            height_mm: z as f32,
            code: &t.u,
            xyz: Some(&t.xyz),
        })
        .collect();
    let ctx = gcls::gpu::GpuContext::open_required().unwrap();
    let time = |gpu: Option<&gcls::gpu::GpuContext>| {
        let mut best = f64::INFINITY;
        let mut out = None;
        for _ in 0..3 {
            let t = Instant::now();
            let fit = fit_planes(rig.camera_width, rig.camera_height, &planes, 0, gpu).unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            out = Some(fit.0);
        }
        (best, out.unwrap())
    };
    let (cpu_s, cpu) = time(None);
    let (gpu_s, gpu) = time(Some(&ctx));
    let n = (rig.camera_width * rig.camera_height) as f64;
    println!("{size}, 5 planes with X, Y");
    println!("cpu: {cpu_s:.3} s, {:.1} Mpix/s", n / cpu_s / 1e6);
    println!(
        "gpu: {gpu_s:.3} s, {:.1} Mpix/s ({})",
        n / gpu_s / 1e6,
        ctx.describe()
    );
    let same = cpu
        .d_px
        .iter()
        .zip(&gpu.d_px)
        .all(|(a, b)| a.to_bits() == b.to_bits());
    println!("d bit-identical on every pixel: {same}");
}
