//! Times the per-frame synthesis kernels one by one, GPU against the CPU twins:
//! `cargo run --release --example profile_synth -- assets/scenes/gauge.toml`, or
//! `-- bench 2048x1500` for the `gcls bench synth` scene (small mesh) at that camera size.
//! Set `GCLS_PROFILE_CPU_ONLY=1` to skip the GPU, `GCLS_PROFILE_REPS=N` for N GPU repetitions
//! (default 2; more to attach a profiler), `GCLS_PROFILE_RAYCAST_ONLY=1` to time the geometry pass
//! alone.

use std::time::Instant;

use gcls::bvh::Bvh;
use gcls::gpu::GpuContext;
use gcls::pattern::FrameRole;
use gcls::scene::Scene;
use gcls::synth::gpu::raycast::{raycast_band, GpuMesh, RaycastParams};
use gcls::synth::gpu::sensor::{blur_taps, Input, SensorParams, ShadeIn};
use gcls::synth::gpu::shade::ShadeParams;
use gcls::synth::pattern_profiles;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene = match args.get(1).map(String::as_str) {
        Some("bench") => {
            let size = args.get(2).map_or("2048x1500", String::as_str);
            let (w, h) = size.split_once('x').expect("WxH");
            gcls::app::bench::synth::bench_scene(w.parse().unwrap(), h.parse().unwrap(), 3).unwrap()
        }
        path => Scene::load(std::path::Path::new(
            path.unwrap_or("assets/scenes/gauge.toml"),
        ))
        .unwrap(),
    };
    let (w, h) = (scene.rig.camera.width, scene.rig.camera.height);
    let ss = scene.file.supersampling;
    let t = Instant::now();
    let bvh = Bvh::build(&scene.mesh);
    println!(
        "{w}x{h}, {} triangles, bvh {:.3} s, depth {}",
        scene.mesh.triangles.len(),
        t.elapsed().as_secs_f64(),
        bvh.depth()
    );
    // The first band of rows that fits lavapipe's 128 MiB bindings (the whole image when it
    // fits); the times below are for that band, without camera blur halo.
    let (image_h, h) = (
        h,
        gcls::synth::plan_bands(w, h, ss, 1, 8, 0, 128 << 20)[0].rows,
    );
    if h < image_h {
        println!("timing the first band: rows 0..{h} of {image_h}");
    }
    let cast = RaycastParams::new(&scene.rig, ss, 0, h);
    let t = Instant::now();
    let (samples, _) = gcls::synth::cpu::raycast::raycast_band(
        &cast,
        &bvh,
        &scene.albedo,
        scene.textures.as_ref(),
    );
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
        gamma: 1.0,
        _pad: [0; 2],
    };
    let t = Instant::now();
    let irr = gcls::synth::cpu::shade::shade(&sp, &samples, &pattern);
    let cpu_shade = t.elapsed().as_secs_f64();
    let (radius, weights) = blur_taps(scene.file.sensor.blur_px);
    let sens = SensorParams {
        width: w,
        height: image_h,
        row0: 0,
        rows: h,
        irr_row0: 0,
        irr_rows: h,
        radius,
        bits: 8,
        key: gcls::synth::cpu::sensor::frame_key(1, 0),
        noise: 1,
        out_offset: 0,
        words: (w * h).div_ceil(4),
        grid_width: 0,
        full_dn: 255.0,
        dn_per_e: 255.0 / 10000.0,
        read_noise_e: 8.0,
        vignetting: [0.0; 4],
        vignetting_centre_px: [0.0; 4],
        gains: [0.0; 4],
        weights,
    };
    let mut frame = vec![0u8; (w * h) as usize];
    let t = Instant::now();
    gcls::synth::cpu::sensor::sensor(&sens, &irr, &mut frame);
    let cpu_sensor = t.elapsed().as_secs_f64();
    println!("cpu: raycast {cpu_cast:.3} s, shade {cpu_shade:.4} s, sensor {cpu_sensor:.4} s");
    if radius == 0 {
        use gcls::synth::cpu::shade::Lanes;
        for lanes in [Lanes::Avx2, Lanes::Portable] {
            // The scene's sequence, each frame its own profiles (as a render's sweep).
            let roles = scene.patterns.frames();
            let profiles: Vec<Vec<[f32; 2]>> = roles
                .iter()
                .map(|&r| pattern_profiles(&scene.patterns, r, 0.5))
                .collect();
            for n in [1usize, roles.len()] {
                let frames: Vec<_> = profiles[..n]
                    .iter()
                    .enumerate()
                    .map(|(q, p)| {
                        let mut sens = sens;
                        sens.key = gcls::synth::cpu::sensor::frame_key(1, q as u32);
                        (sens, p.as_slice())
                    })
                    .collect();
                let mut outs: Vec<Vec<u8>> = (0..n).map(|_| vec![0u8; (w * h) as usize]).collect();
                // The best of three sweeps, the first also touching the frames' pages.
                let (mut best, mut best_cpu) = (f64::MAX, f64::MAX);
                for _ in 0..3 {
                    let (t, c) = (Instant::now(), gcls::app::bench::synth::process_cpu_s());
                    gcls::synth::cpu::sensor::sensor_shaded_on(
                        lanes,
                        &frames,
                        &sp,
                        &samples,
                        outs.iter_mut().map(|o| o.as_mut_slice()).collect(),
                    );
                    best = best.min(t.elapsed().as_secs_f64() / n as f64);
                    best_cpu =
                        best_cpu.min((gcls::app::bench::synth::process_cpu_s() - c) / n as f64);
                }
                println!(
                    "cpu: shade + sensor in one pass, {:?} lanes, {n} frames: {best:.4} s \
                     ({best_cpu:.4} CPU-s) per frame",
                    lanes.available()
                );
            }
        }
    }
    if std::env::var("GCLS_PROFILE_CPU_ONLY").is_ok_and(|v| v == "1") {
        return;
    }

    let ctx = GpuContext::open_required().unwrap();
    let mesh = GpuMesh::upload(&ctx, &bvh, &scene.albedo, scene.textures.as_ref()).unwrap();
    let pat = gcls::synth::gpu::shade::PatternTexture::upload(
        &ctx,
        "p",
        &pattern,
        scene.rig.projector.width,
        scene.rig.projector.height,
    )
    .unwrap();
    let reps: usize = std::env::var("GCLS_PROFILE_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2);
    let raycast_only = std::env::var("GCLS_PROFILE_RAYCAST_ONLY").is_ok_and(|v| v == "1");
    for rep in 0..reps {
        let t = Instant::now();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let geo = raycast_band(&ctx, &mesh, cast, &mut enc).unwrap();
        ctx.queue.submit([enc.finish()]);
        ctx.wait("x").unwrap();
        let g_cast = t.elapsed().as_secs_f64();
        if raycast_only {
            println!("gpu rep {rep}: raycast {g_cast:.3} s");
            continue;
        }
        let irr = gcls::synth::gpu::sensor::Irradiance::new(&ctx, geo.pixels).unwrap();
        let out = ctx.pooled_storage("out", geo.pixels);
        let time = |f: &dyn Fn(&mut wgpu::CommandEncoder)| {
            let t = Instant::now();
            for _ in 0..5 {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                f(&mut enc);
                ctx.queue.submit([enc.finish()]);
            }
            ctx.wait("x").unwrap();
            t.elapsed().as_secs_f64() / 5.0
        };
        let g_shade = time(&|enc| {
            gcls::synth::gpu::shade::shade(&ctx, sp, &geo.samples.view, &pat, irr.buffer(), enc)
                .unwrap()
        });
        let g_sensor = time(&|enc| {
            gcls::synth::gpu::sensor::sensor(&ctx, sens, Input::Irradiance(&irr), &out, enc)
                .unwrap()
        });
        let g_fused = if radius == 0 {
            time(&|enc| {
                let input = Input::Shaded(ShadeIn {
                    params: sp,
                    samples: &geo.samples.view,
                    pattern: &pat,
                });
                gcls::synth::gpu::sensor::sensor(&ctx, sens, input, &out, enc).unwrap()
            })
        } else {
            f64::NAN
        };
        let t = Instant::now();
        let mut bytes = 0;
        ctx.read_back_with("x", &[(&out, geo.pixels)], |_, b| bytes += b.len())
            .unwrap();
        let g_read = t.elapsed().as_secs_f64();
        println!(
            "gpu rep {rep}: raycast {g_cast:.3} s, shade {g_shade:.4} s, sensor {g_sensor:.4} s, \
             shade + sensor in one pass {g_fused:.4} s, readback of a frame {g_read:.4} s ({bytes} B)"
        );
    }
}
