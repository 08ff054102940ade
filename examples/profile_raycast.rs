//! Times the CPU twin of the geometry pass (`gcls::synth::cpu::raycast::raycast_band`) on the
//! `gcls bench synth` scene, wall and process CPU time, and counts its rays:
//! `cargo run --release --example profile_raycast -- 1024x750 [subdivisions] [repeats]`.
//! `RAYON_NUM_THREADS=1` gives the one-thread rate. Small sizes run under valgrind
//! (`valgrind --tool=callgrind`) for instruction counts.

use std::time::Instant;

use gcls::bvh::Bvh;
use gcls::synth::params::RaycastParams;

/// User + system CPU seconds of this process so far.
fn cpu_seconds() -> f64 {
    let mut u = std::mem::MaybeUninit::<libc::rusage>::uninit();
    // SAFETY: getrusage fills the struct it is given.
    let r = unsafe { libc::getrusage(libc::RUSAGE_SELF, u.as_mut_ptr()) };
    assert_eq!(r, 0, "getrusage failed");
    // SAFETY: initialised by the successful call above.
    let u = unsafe { u.assume_init() };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let size = args.get(1).map_or("1024x750", String::as_str);
    let (w, h) = size.split_once('x').expect("WxH");
    let (w, h): (u32, u32) = (w.parse().expect("width"), h.parse().expect("height"));
    let sub: u32 = args.get(2).map_or(3, |s| s.parse().expect("subdivisions"));
    let reps: usize = args.get(3).map_or(3, |s| s.parse().expect("repeats"));
    let scene = gcls::app::bench::synth::bench_scene(w, h, sub).unwrap();
    let bvh = Bvh::build(&scene.mesh);
    let cast = RaycastParams::new(&scene.rig, scene.file.supersampling, 0, h);
    let (_, _, counts) = gcls::synth::cpu::raycast::raycast_band_counted(
        &cast,
        &bvh,
        &scene.albedo,
        scene.textures.as_ref(),
    );
    println!(
        "{w}x{h}, {} triangles, {} threads: {} camera + {} shadow rays",
        scene.mesh.triangles.len(),
        rayon::current_num_threads(),
        counts.camera,
        counts.shadow
    );
    let rays = (counts.camera + counts.shadow) as f64;
    for rep in 0..reps {
        let (t, c) = (Instant::now(), cpu_seconds());
        let out = gcls::synth::cpu::raycast::raycast_band(
            &cast,
            &bvh,
            &scene.albedo,
            scene.textures.as_ref(),
        );
        let (wall, cpu) = (t.elapsed().as_secs_f64(), cpu_seconds() - c);
        std::hint::black_box(out);
        println!(
            "rep {rep}: wall {wall:.3} s ({:.2} M rays/s), CPU {cpu:.3} s ({:.2} M rays per CPU-s)",
            rays / wall / 1e6,
            rays / cpu / 1e6
        );
    }
}
