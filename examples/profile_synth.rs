//! Times the synthesis kernels one by one, GPU against the CPU twins, on a scene file:
//! `cargo run --release --example profile_synth -- assets/scenes/gauge.toml`.

use std::time::Instant;

use gcls::bvh::Bvh;
use gcls::gpu::raycast::{raycast_band, GpuMesh, RaycastParams};
use gcls::gpu::sensor::{blur_taps, SensorParams};
use gcls::gpu::shade::ShadeParams;
use gcls::gpu::GpuContext;
use gcls::pattern::FrameRole;
use gcls::render::pattern_profiles;
use gcls::scene::Scene;

fn main() {
    let path = std::env::args()
        .nth(1)
        .unwrap_or("assets/scenes/gauge.toml".into());
    let scene = Scene::load(std::path::Path::new(&path)).unwrap();
    let (w, h) = (scene.rig.camera.width, scene.rig.camera.height);
    let ss = scene.file.supersampling;
    let t = Instant::now();
    let bvh = Bvh::build(&scene.mesh);
    println!(
        "{} triangles, bvh {:.3} s, depth {}",
        scene.mesh.triangles.len(),
        t.elapsed().as_secs_f64(),
        bvh.depth()
    );
    let cast = RaycastParams::new(&scene.rig, ss, 0, h);
    let t = Instant::now();
    let (samples, _) =
        gcls::cpu::raycast::raycast_band(&cast, &bvh, &scene.albedo, scene.textures.as_ref());
    let cpu_cast = t.elapsed().as_secs_f64();
    let pattern = pattern_profiles(
        &scene.patterns,
        FrameRole::Line {
            axis: gcls::pattern::Axis::Columns,
            shift: 0,
        },
        0.5,
    );
    let sp = ShadeParams {
        width: w,
        rows: h,
        samples: ss * ss,
        grid_width: 0,
        proj_width: scene.rig.projector.width,
        proj_height: scene.rig.projector.height,
        white_e: 7500.0,
        ambient_e: 200.0,
        black_level: 0.03,
        _pad: [0; 3],
    };
    let t = Instant::now();
    let irr = gcls::cpu::shade::shade(&sp, &samples, &pattern);
    let cpu_shade = t.elapsed().as_secs_f64();
    let (radius, weights) = blur_taps(scene.file.sensor.blur_px);
    let sens = SensorParams {
        width: w,
        height: h,
        row0: 0,
        rows: h,
        irr_row0: 0,
        irr_rows: h,
        radius,
        bits: 8,
        seed: 1,
        frame: 0,
        noise: 1,
        out_offset: 0,
        words: (w * h).div_ceil(4),
        grid_width: 0,
        full_well_e: 10000.0,
        read_noise_e: 8.0,
        weights,
    };
    let t = Instant::now();
    let _ = gcls::cpu::sensor::sensor(&sens, &irr);
    let cpu_sensor = t.elapsed().as_secs_f64();
    println!("cpu: raycast {cpu_cast:.3} s, shade {cpu_shade:.4} s, sensor {cpu_sensor:.4} s");

    let ctx = GpuContext::open_required().unwrap();
    let mesh = GpuMesh::upload(&ctx, &bvh, &scene.albedo, scene.textures.as_ref()).unwrap();
    let pat = ctx.storage("p", pattern.len() as u64 * 8);
    ctx.queue
        .write_buffer(&pat, 0, bytemuck::cast_slice(&pattern));
    for rep in 0..2 {
        let t = Instant::now();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let geo = raycast_band(&ctx, &mesh, cast, &mut enc).unwrap();
        ctx.queue.submit([enc.finish()]);
        ctx.wait("x").unwrap();
        let g_cast = t.elapsed().as_secs_f64();
        let irr = ctx.pooled_storage("irr", gcls::gpu::sensor::irradiance_bytes(geo.pixels));
        let out = ctx.pooled_storage("out", geo.pixels);
        let t = Instant::now();
        for _ in 0..5 {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            gcls::gpu::shade::shade(&ctx, sp, &geo.samples, &pat, &irr, &mut enc).unwrap();
            ctx.queue.submit([enc.finish()]);
        }
        ctx.wait("x").unwrap();
        let g_shade = t.elapsed().as_secs_f64() / 5.0;
        let t = Instant::now();
        for _ in 0..5 {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            gcls::gpu::sensor::sensor(&ctx, sens, &irr, &out, &mut enc).unwrap();
            ctx.queue.submit([enc.finish()]);
        }
        ctx.wait("x").unwrap();
        let g_sensor = t.elapsed().as_secs_f64() / 5.0;
        println!(
            "gpu rep {rep}: raycast {g_cast:.3} s, shade {g_shade:.4} s, sensor {g_sensor:.4} s"
        );
    }
}
