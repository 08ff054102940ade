//! `gcls bench synth`: scan synthesis, GPU against the CPU twins on the same scene in one run,
//! with Mitsuba 3 (projector emitter, re-traces every frame) and Embree ray casting as peers
//! (`bench/peers_synth.py`) on the exported scene.
//!
//! The case: the paper's rig with a 4096×3000 camera, the 30-frame GCLS column sequence of a
//! 1920×1080 projector (period 12 px: 8 Gray bits with inverses, 12 line shifts, white and
//! black), one sample per pixel, and two meshes: ~2 k triangles (the gauge block, a sphere and
//! the floor) and ~1.3 M (a finely tessellated sphere, the gauge block and the floor).

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::bvh::Bvh;
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::scene::Scene;
use crate::synth::{render_with_bvh, RenderTimings};

/// What to run.
#[derive(Clone, Debug)]
pub struct SynthBenchOptions {
    /// Camera width (px).
    pub width: u32,
    /// Camera height (px).
    pub height: u32,
    /// Icosphere subdivisions of the small and the large mesh.
    pub subdivisions: [u32; 2],
    /// Run the CPU twins too.
    pub cpu: bool,
    /// Run the Python peers.
    pub peers: bool,
    /// Time budget of the peers script (s).
    pub peers_budget_s: f64,
}

impl SynthBenchOptions {
    /// The camera `gcls bench synth` runs at: `camera` (W × H px), 1024 × 750 with `quick`.
    pub fn camera_for(camera: (u32, u32), quick: bool) -> (u32, u32) {
        if quick {
            (1024, 750)
        } else {
            camera
        }
    }

    /// The run `gcls bench synth` flags name: [`SynthBenchOptions::camera_for`], and
    /// `subdivisions` (small and large mesh; 3 and 6 with `quick`), refused naming
    /// `--subdivisions` unless two.
    pub fn from_flags(
        camera: (u32, u32),
        quick: bool,
        subdivisions: Vec<u32>,
        cpu: bool,
        peers: bool,
        peers_budget_s: f64,
    ) -> Result<Self> {
        let camera = SynthBenchOptions::camera_for(camera, quick);
        let subdivisions = if quick { vec![3, 6] } else { subdivisions };
        for &s in &subdivisions {
            // The scene's icosphere bound: 20·4⁹ = 5.2 M triangles.
            crate::limits::check_count("--subdivisions", s as u64, 0, 9)?;
        }
        crate::limits::check_f64("--peers-budget", peers_budget_s, 0.0, 86_400.0)?;
        Ok(SynthBenchOptions {
            width: camera.0,
            height: camera.1,
            subdivisions: subdivisions.try_into().map_err(|_| {
                Error::param("--subdivisions", "give two values, small and large mesh")
            })?,
            cpu,
            peers,
            peers_budget_s,
        })
    }
}

/// One mesh's figures.
#[derive(Clone, Debug, Serialize)]
pub struct MeshFigures {
    /// Triangles.
    pub triangles: usize,
    /// BVH build (s).
    pub bvh_s: f64,
    /// Rays of the geometry pass (camera rays; each hit also casts a shadow ray).
    pub camera_rays: u64,
    /// GPU timings.
    pub gpu: Option<RenderTimings>,
    /// GPU camera rays per second (millions), geometry pass.
    pub gpu_mrays_per_s: Option<f64>,
    /// CPU twin timings.
    pub cpu: Option<RenderTimings>,
    /// CPU camera rays per second (millions), geometry pass.
    pub cpu_mrays_per_s: Option<f64>,
    /// The peers' JSON (Mitsuba, Embree), when run.
    pub peers: Option<serde_json::Value>,
    /// Shadow rays of the CPU twins' geometry pass (one per camera ray that hits a surface in
    /// front of the projector and facing it), when the CPU twins ran.
    pub shadow_rays: Option<u64>,
    /// The CPU twins' geometry pass alone, on 1 thread and on all of them, each the best of
    /// three runs.
    pub cpu_scaling: Vec<ThreadRate>,
}

/// The CPU twins' geometry pass on a number of threads: camera plus shadow rays.
#[derive(Clone, Debug, Serialize)]
pub struct ThreadRate {
    /// Worker threads (a rayon pool of this size).
    pub threads: usize,
    /// Wall time (s).
    pub wall_s: f64,
    /// Process CPU time, user + system (s).
    pub cpu_s: f64,
    /// Camera plus shadow rays per wall second (millions).
    pub mrays_per_s: f64,
    /// `mrays_per_s` per thread (millions).
    pub mrays_per_s_per_thread: f64,
}

use super::cpu_time::children_cpu_s;
pub use super::cpu_time::process_cpu_s;

/// Times the CPU twins' geometry pass over the whole camera on `threads` threads; returns the
/// rate and the rays it cast.
fn cpu_geometry_on(
    scene: &Scene,
    bvh: &Bvh,
    threads: usize,
) -> Result<(ThreadRate, crate::synth::cpu::raycast::RayCounts)> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::Param {
            name: "RAYON_NUM_THREADS".into(),
            message: format!("cannot start a pool of {threads} threads: {e}"),
        })?;
    let cast = crate::synth::params::RaycastParams::new(
        &scene.rig,
        scene.file.supersampling,
        0,
        scene.rig.camera.height,
    );
    let (t, c) = (Instant::now(), process_cpu_s());
    let counts = pool.install(|| {
        let (samples, truth, counts) = crate::synth::cpu::raycast::raycast_band_counted(
            &cast,
            bvh,
            &scene.albedo,
            scene.textures.as_ref(),
        );
        drop((samples, truth));
        counts
    });
    let (wall_s, cpu_s) = (t.elapsed().as_secs_f64(), process_cpu_s() - c);
    let mrays_per_s = counts.total() as f64 / wall_s / 1e6;
    Ok((
        ThreadRate {
            threads,
            wall_s,
            cpu_s,
            mrays_per_s,
            mrays_per_s_per_thread: mrays_per_s / threads as f64,
        },
        counts,
    ))
}

/// The memory floor of an extra frame: reading its samples once and writing its digital numbers
/// once, at the streaming rates of this machine measured in the same run on all threads.
#[derive(Clone, Debug, Serialize)]
pub struct FrameFloor {
    /// Bytes of samples a frame reads (16 B a sample).
    pub bytes_read: f64,
    /// Bytes of digital numbers a frame writes (1 B a pixel at 8 bits, else 2).
    pub bytes_written: f64,
    /// Streaming read bandwidth (GB/s).
    pub read_gb_per_s: f64,
    /// Streaming write bandwidth, into pages touched beforehand (GB/s).
    pub write_gb_per_s: f64,
    /// `bytes_read / read_gb_per_s + bytes_written / write_gb_per_s` (s).
    pub floor_s: f64,
}

/// Measures [`FrameFloor`] for frames of `pixels` pixels, `samples` samples a pixel and
/// `sample_bytes` bytes a digital number, with the streaming read and write of
/// `gcls bench decode`'s memory floor over a buffer the size of a frame's samples.
pub fn frame_floor(pixels: usize, samples: usize, sample_bytes: usize) -> FrameFloor {
    let (read, written) = (pixels * samples * 16, pixels * sample_bytes);
    // Written first (pages touched), so that the read streams from memory rather than from
    // the shared zero page.
    let mut buf = vec![0u8; read];
    let write_s = super::streaming_write_s(&mut buf, 3);
    let read_s = super::streaming_read_s(&[&buf], 3);
    let (read_gb_per_s, write_gb_per_s) = (read as f64 / read_s / 1e9, read as f64 / write_s / 1e9);
    FrameFloor {
        bytes_read: read as f64,
        bytes_written: written as f64,
        read_gb_per_s,
        write_gb_per_s,
        floor_s: read as f64 / read_gb_per_s / 1e9 + written as f64 / write_gb_per_s / 1e9,
    }
}

/// The report.
#[derive(Clone, Debug, Serialize)]
pub struct SynthBenchReport {
    /// Camera (px).
    pub camera: [u32; 2],
    /// Frames per sequence.
    pub frames: usize,
    /// Adapter.
    pub adapter: String,
    /// CPU model.
    pub cpu: String,
    /// Cores.
    pub cores: usize,
    /// The commit gcls was built from ([`crate::provenance::BUILD_COMMIT`]).
    pub commit: String,
    /// The memory floor of an extra frame.
    pub frame_floor: Option<FrameFloor>,
    /// Per mesh.
    pub meshes: Vec<MeshFigures>,
    /// `gcls --device cpu synth` end to end on the small mesh's scene, when the CPU twins ran.
    pub end_to_end: Option<SynthEndToEnd>,
}

/// The benchmark scene at `width × height` with an icosphere of `subdivisions`.
pub fn bench_scene(width: u32, height: u32, subdivisions: u32) -> Result<Scene> {
    let text = bench_scene_text(width, height, subdivisions);
    Scene::parse(&text, Path::new("bench scene"), Path::new("."))
}

/// The scene file of [`bench_scene`].
pub fn bench_scene_text(width: u32, height: u32, subdivisions: u32) -> String {
    format!(
        r#"
seed = 1
supersampling = 1
[rig]
preset = "paper-12mp"
[rig.camera]
width = {width}
height = {height}
focal_px = [{f}, {f}]
[patterns]
period_px = 12
line_width_px = 3
[[mesh]]
part = "plane"
size_mm = [900.0, 700.0]
albedo = 0.5
[[mesh]]
part = "gauge"
translate_mm = [40.0, -30.0, 0.0]
[[mesh]]
part = "sphere"
radius_mm = 40.0
subdivisions = {subdivisions}
translate_mm = [-60.0, 20.0, 0.0]
"#,
        // Keep the 12 MP field (676 × 495 mm) at any size: scale the focal length.
        f = crate::rig::PAPER_STANDOFF_MM / crate::rig::PAPER_MM_PER_PX * width as f32 / 4096.0
    )
}

/// `gcls --device cpu synth` end to end on the benchmark scene: the scene file in, the stack
/// and its truth written, against the render inside the same run.
#[derive(Clone, Debug, Serialize)]
pub struct SynthEndToEnd {
    /// Icosphere subdivisions of the scene.
    pub subdivisions: u32,
    /// Wall time of the whole command, process start to exit (s).
    pub end_to_end_s: f64,
    /// The render inside it (its `truth/truth.json` `timings.total_s`: BVH, geometry, frames).
    pub render_s: f64,
    /// The rest: loading the scene and writing the frames and the truth (s).
    pub rest_s: f64,
    /// `end_to_end_s / render_s`.
    pub end_to_end_over_render: f64,
    /// User + system CPU time of the command (s), where it ran as a child process.
    pub cpu_s: Option<f64>,
    /// `cpu_s` over the cores: the least wall time that work can take here (s).
    pub cpu_bound_s: Option<f64>,
    /// Peak resident set (MB), where it ran as a child process.
    pub peak_rss_mb: Option<f64>,
    /// The frames and truth of `crate::scene::synth_peak_bytes` (MB; meshes, BVH and bands on
    /// top).
    pub bound_mb: f64,
    /// Size of everything written (MB).
    pub written_mb: f64,
}

fn dir_mb(dir: &Path) -> f64 {
    let mut total = 0u64;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            match e.metadata() {
                Ok(m) if m.is_dir() => stack.push(e.path()),
                Ok(m) => total += m.len(),
                Err(_) => {}
            }
        }
    }
    total as f64 / 1e6
}

/// Runs `gcls --device cpu synth` on the benchmark scene at `width × height` (a child process
/// where the benchmark runs from the `gcls` binary, else in this process), writing under a
/// temporary directory.
pub fn synth_end_to_end(width: u32, height: u32, subdivisions: u32) -> Result<SynthEndToEnd> {
    let dir = crate::io::Scratch::new()?;
    let scene_path = dir.path().join("scene.toml");
    std::fs::write(&scene_path, bench_scene_text(width, height, subdivisions))
        .map_err(|e| Error::io(&scene_path, e))?;
    let out = dir.path().join("out");
    let scene = Scene::load_with(&scene_path, &Default::default())?;
    let bound = crate::scene::synth_peak_bytes(
        width as u64 * height as u64,
        scene.patterns.frames().len() as u64,
        scene.file.sensor.bit_depth,
    )?;
    let (wall, cpu_s, rss) = match super::files::gcls_binary() {
        Some(exe) => {
            let c0 = children_cpu_s();
            let (wall, rss) = super::files::run_child(
                &exe,
                &[
                    "--device".as_ref(),
                    "cpu".as_ref(),
                    "synth".as_ref(),
                    scene_path.as_os_str(),
                    "-o".as_ref(),
                    out.as_os_str(),
                ],
                dir.path(),
                true,
            )?;
            (wall, Some(children_cpu_s() - c0), rss)
        }
        None => {
            let t = Instant::now();
            let r = crate::synth::render(&scene, None, &mut |_, _| {})?;
            crate::synth::write(&r, &scene, &out)?;
            (t.elapsed().as_secs_f64(), None, None)
        }
    };
    let truth = out.join("truth").join("truth.json");
    let render_s = std::fs::read_to_string(&truth)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("timings")?.get("total_s")?.as_f64())
        .ok_or_else(|| Error::param("bench", format!("no timings in {}", truth.display())))?;
    let cores = rayon::current_num_threads() as f64;
    Ok(SynthEndToEnd {
        subdivisions,
        end_to_end_s: wall,
        render_s,
        rest_s: wall - render_s,
        end_to_end_over_render: wall / render_s,
        cpu_s,
        cpu_bound_s: cpu_s.map(|c| c / cores),
        peak_rss_mb: rss,
        bound_mb: bound as f64 / 1e6,
        written_mb: dir_mb(&out),
    })
}

/// Writes `scene` for the peers: `mesh.obj` (world, mm), `rig.json` and the projector frames.
pub fn export(scene: &Scene, dir: &Path) -> Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir.join("patterns")).map_err(|e| Error::io(dir, e))?;
    let obj = dir.join("mesh.obj");
    crate::io::write_atomic(&obj, |w| {
        for p in &scene.mesh.positions {
            writeln!(w, "v {} {} {}", p.x, p.y, p.z).map_err(|e| Error::io(&obj, e))?;
        }
        for t in &scene.mesh.triangles {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)
                .map_err(|e| Error::io(&obj, e))?;
        }
        Ok(())
    })?;
    let device = |p: &crate::rig::Pinhole| {
        serde_json::json!({
            "width": p.width, "height": p.height,
            "fx": p.focal_px.x, "fy": p.focal_px.y, "cx": p.principal_px.x, "cy": p.principal_px.y,
            "x": p.frame.x.to_array(), "y": p.frame.y.to_array(), "z": p.frame.z.to_array(),
            "origin": p.frame.origin.to_array(),
        })
    };
    let roles = scene.patterns.frames();
    let mut names = Vec::new();
    for (k, &role) in roles.iter().enumerate() {
        let name = format!("patterns/{k:02}.png");
        let img = crate::pattern::cpu::render(&scene.patterns, role, 255, 0);
        crate::io::write_png_gray8(
            &dir.join(&name),
            scene.patterns.projector.width,
            scene.patterns.projector.height,
            &img,
        )?;
        names.push(name);
    }
    crate::io::write_json(
        &dir.join("rig.json"),
        &serde_json::json!({
            "camera": device(&scene.rig.camera),
            "projector": device(&scene.rig.projector),
            "frames": roles.len(),
            "patterns": names,
            "spp": scene.file.supersampling * scene.file.supersampling,
        }),
    )
}

fn run_peers(dir: &Path, budget_s: f64) -> Option<serde_json::Value> {
    let out = dir.join("peers.json");
    eprintln!("gcls bench: Mitsuba 3 and Embree peers (budget {budget_s:.0} s) ...");
    let budget = format!("{budget_s}");
    super::run_python(
        "peers_synth.py",
        &[
            "--scene-dir".as_ref(),
            dir.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--budget-s".as_ref(),
            budget.as_ref(),
        ],
        &out,
    )
}

/// Renders a tiny scene once, so that the timed runs do not include the driver's shader
/// compilation (lavapipe compiles a pipeline at its first dispatch).
pub fn warm_up(gpu: Option<&GpuContext>) -> Result<()> {
    if let Some(ctx) = gpu {
        let scene = bench_scene(64, 48, 1)?;
        render_with_bvh(&scene, &Bvh::build(&scene.mesh), Some(ctx), &mut |_, _| {})?;
    }
    Ok(())
}

/// Runs the synthesis benchmark.
pub fn synth(opts: &SynthBenchOptions, gpu: Option<&GpuContext>) -> Result<SynthBenchReport> {
    warm_up(gpu)?;
    let mut meshes = Vec::new();
    let mut frames = 0;
    let mut floor = None;
    for &sub in &opts.subdivisions {
        let scene = bench_scene(opts.width, opts.height, sub)?;
        frames = scene.patterns.frames().len();
        if floor.is_none() {
            eprintln!("gcls bench: memory floor of an extra frame ...");
            let ss = scene.file.supersampling as usize;
            floor = Some(frame_floor(
                (opts.width * opts.height) as usize,
                ss * ss,
                if scene.file.sensor.bit_depth == 8 {
                    1
                } else {
                    2
                },
            ));
        }
        let t = Instant::now();
        let bvh = Bvh::build(&scene.mesh);
        let bvh_s = t.elapsed().as_secs_f64();
        eprintln!(
            "gcls bench: {} triangles, BVH {bvh_s:.2} s, {}x{} px, {frames} frames",
            scene.mesh.triangles.len(),
            opts.width,
            opts.height
        );
        let mut camera_rays = 0;
        let mut run = |ctx: Option<&GpuContext>, name: &str| -> Result<RenderTimings> {
            eprintln!("gcls bench: rendering on {name} ...");
            let r = render_with_bvh(&scene, &bvh, ctx, &mut |_, _| {})?;
            camera_rays = r.camera_rays;
            Ok(r.timings)
        };
        let gpu_t = match gpu {
            Some(ctx) => Some(run(Some(ctx), "the GPU")?),
            None => None,
        };
        let cpu_t = if opts.cpu {
            Some(run(None, "the CPU twins")?)
        } else {
            None
        };
        // The geometry pass alone on 1 thread and on all, counting the shadow rays too.
        let mut shadow_rays = None;
        let mut cpu_scaling = Vec::new();
        if opts.cpu {
            let all = rayon::current_num_threads();
            let mut threads = vec![1];
            if all > 1 {
                threads.push(all);
            }
            for n in threads {
                eprintln!("gcls bench: the CPU geometry pass alone on {n} thread(s) ...");
                // The best of three runs: a pool's first run costs more CPU time than the
                // next ones, most on one thread (docs/raycast.md, "Thread scaling").
                let (mut rate, counts) = cpu_geometry_on(&scene, &bvh, n)?;
                for _ in 0..2 {
                    let (again, _) = cpu_geometry_on(&scene, &bvh, n)?;
                    if again.wall_s < rate.wall_s {
                        rate = again;
                    }
                }
                shadow_rays = Some(counts.shadow);
                cpu_scaling.push(rate);
            }
        }
        let rate = |t: &RenderTimings| camera_rays as f64 / t.geometry_s / 1e6;
        let peers = if opts.peers {
            let dir = crate::io::Scratch::new()?;
            export(&scene, dir.path())?;
            run_peers(dir.path(), opts.peers_budget_s)
        } else {
            None
        };
        meshes.push(MeshFigures {
            triangles: scene.mesh.triangles.len(),
            bvh_s,
            camera_rays,
            gpu_mrays_per_s: gpu_t.as_ref().map(rate),
            gpu: gpu_t,
            cpu_mrays_per_s: cpu_t.as_ref().map(rate),
            cpu: cpu_t,
            peers,
            shadow_rays,
            cpu_scaling,
        });
    }
    let end_to_end = if opts.cpu {
        eprintln!("gcls bench: gcls --device cpu synth end to end (files written) ...");
        Some(synth_end_to_end(
            opts.width,
            opts.height,
            opts.subdivisions[0],
        )?)
    } else {
        None
    };
    Ok(SynthBenchReport {
        camera: [opts.width, opts.height],
        frames,
        adapter: gpu.map_or_else(|| "none".into(), |g| g.describe()),
        cpu: crate::provenance::cpu_model(),
        cores: rayon::current_num_threads(),
        commit: crate::provenance::BUILD_COMMIT.into(),
        frame_floor: floor,
        meshes,
        end_to_end,
    })
}

/// The table `gcls bench synth` prints ([`SynthBenchReport::table`]).
impl std::fmt::Display for SynthBenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.table())
    }
}

impl SynthBenchReport {
    /// A plain-text table with the ratios.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "synthesis benchmark: {}x{} px, {} frames, CPU {} ({} cores), adapter {}, gcls at commit {}",
            self.camera[0],
            self.camera[1],
            self.frames,
            self.cpu,
            self.cores,
            self.adapter,
            self.commit
        );
        if let Some(f) = &self.frame_floor {
            let _ = writeln!(
                s,
                "memory floor of an extra frame: {:.0} MB read at {:.1} GB/s + {:.0} MB written at \
                 {:.1} GB/s (streaming, all threads) = {:.4} s",
                f.bytes_read / 1e6,
                f.read_gb_per_s,
                f.bytes_written / 1e6,
                f.write_gb_per_s,
                f.floor_s
            );
        }
        for m in &self.meshes {
            let _ = writeln!(
                s,
                "\n{} triangles (BVH build {:.2} s), {:.1} M camera rays",
                m.triangles,
                m.bvh_s,
                m.camera_rays as f64 / 1e6
            );
            let _ = writeln!(
                s,
                "{:<22} {:>10} {:>10} {:>12} {:>10} {:>10}",
                "", "geometry s", "Mrays/s", "per frame s", "frames s", "total s"
            );
            let row = |s: &mut String, name: &str, t: &RenderTimings, rate: f64| {
                let _ = writeln!(
                    s,
                    "{name:<22} {:>10.3} {rate:>10.2} {:>12.4} {:>10.3} {:>10.3}",
                    t.geometry_s, t.per_frame_s, t.frames_s, t.total_s
                );
            };
            if let (Some(t), Some(r)) = (&m.gpu, m.gpu_mrays_per_s) {
                row(&mut s, "gcls GPU", t, r);
                let _ = writeln!(
                    s,
                    "  extra frame / geometry pass: {:.3}",
                    t.per_frame_s / t.geometry_s
                );
            }
            if let (Some(t), Some(r)) = (&m.cpu, m.cpu_mrays_per_s) {
                row(&mut s, "gcls CPU twins", t, r);
            }
            if let Some(f) = &self.frame_floor {
                let ratios: Vec<String> = [("GPU", &m.gpu), ("CPU twins", &m.cpu)]
                    .iter()
                    .filter_map(|(name, t)| {
                        t.as_ref()
                            .map(|t| format!("{name} {:.2}x", t.per_frame_s / f.floor_s))
                    })
                    .collect();
                let _ = writeln!(s, "  extra frame / memory floor: {}", ratios.join(", "));
            }
            if let (Some(g), Some(c)) = (&m.gpu, &m.cpu) {
                let _ = writeln!(
                    s,
                    "  GPU/CPU speed: geometry {:.2}x, per frame {:.2}x, total {:.2}x",
                    c.geometry_s / g.geometry_s,
                    c.per_frame_s / g.per_frame_s,
                    c.total_s / g.total_s
                );
            }
            let peer = |a: &str, b: &str| {
                m.peers
                    .as_ref()
                    .and_then(|p| p.get(a))
                    .and_then(|p| p.get(b))
                    .and_then(|v| v.as_f64())
            };
            // Each path against the peers measured alongside it: the targets are per path.
            let paths = [
                ("GPU", m.gpu.as_ref().map(|t| t.total_s), m.gpu_mrays_per_s),
                (
                    "CPU twins",
                    m.cpu.as_ref().map(|t| t.total_s),
                    m.cpu_mrays_per_s,
                ),
            ];
            let ratios = |f: &dyn Fn(f64, f64) -> f64| -> String {
                paths
                    .iter()
                    .filter_map(|&(name, total, rate)| {
                        Some(format!("{name} {:.2}x", f(total?, rate?)))
                    })
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            if let Some(pf) = peer("mitsuba", "per_frame_s") {
                let seq = pf * self.frames as f64;
                // Mitsuba re-traces every camera ray each frame.
                let mitsuba_rate = m.camera_rays as f64 / pf / 1e6;
                let _ = writeln!(
                    s,
                    "Mitsuba 3 projector: {pf:.3} s per frame, {seq:.2} s per sequence, {mitsuba_rate:.2} M camera rays/s"
                );
                let _ = writeln!(
                    s,
                    "  sequence speed-up over Mitsuba: {}",
                    ratios(&|t, _| seq / t)
                );
                let _ = writeln!(
                    s,
                    "  geometry ray rate / Mitsuba's: {}",
                    ratios(&|_, r| r / mitsuba_rate)
                );
            }
            // Camera plus shadow rays on both sides: gcls's geometry pass (camera rays, and a
            // shadow ray from each hit facing the projector) against Embree's primary rays and
            // a shadow ray from each hit.
            let embree = m.peers.as_ref().and_then(|p| p.get("embree"));
            let embree_on = |threads: usize| {
                embree
                    .and_then(|e| e.get("by_threads"))
                    .and_then(|b| b.get(threads.to_string()))
                    .and_then(|b| b.get("mrays_per_s"))
                    .and_then(|v| v.as_f64())
            };
            let embree_cpu = |threads: usize| {
                embree
                    .and_then(|e| e.get("by_threads"))
                    .and_then(|b| b.get(threads.to_string()))
                    .and_then(|b| b.get("mrays_per_cpu_s"))
                    .and_then(|v| v.as_f64())
            };
            if let Some(shadow) = m.shadow_rays {
                let rays = m.camera_rays + shadow;
                let _ = writeln!(
                    s,
                    "camera + shadow rays: gcls {:.1} M + {:.1} M{}",
                    m.camera_rays as f64 / 1e6,
                    shadow as f64 / 1e6,
                    match (
                        peer("embree", "primary_rays"),
                        peer("embree", "shadow_rays")
                    ) {
                        (Some(p), Some(q)) =>
                            format!(", Embree {:.1} M + {:.1} M", p / 1e6, q / 1e6),
                        _ => String::new(),
                    }
                );
                let mut rates = Vec::new();
                if let Some(t) = &m.gpu {
                    rates.push(("gcls GPU, geometry pass", rays as f64 / t.geometry_s / 1e6));
                }
                if let Some(t) = &m.cpu {
                    rates.push((
                        "gcls CPU twins, geometry pass",
                        rays as f64 / t.geometry_s / 1e6,
                    ));
                }
                for (name, r) in rates {
                    let _ = writeln!(s, "  {name}: {r:.2} M rays/s");
                }
                for t in &m.cpu_scaling {
                    let embree_t = embree_on(t.threads);
                    let _ = writeln!(
                        s,
                        "  CPU geometry pass alone, {} thread(s): {:.2} M rays/s, {:.2} per thread, {:.3} s wall, {:.3} CPU-s ({:.2} M rays per CPU-s){}",
                        t.threads,
                        t.mrays_per_s,
                        t.mrays_per_s_per_thread,
                        t.wall_s,
                        t.cpu_s,
                        t.mrays_per_s * t.wall_s / t.cpu_s,
                        embree_t.map_or(String::new(), |e| format!(
                            "; Embree on {} {}: {e:.2} M rays/s, {:.2} per core{}; gcls / Embree {:.2}x",
                            t.threads,
                            if t.threads == 1 { "thread" } else { "processes" },
                            e / t.threads as f64,
                            embree_cpu(t.threads).map_or(String::new(), |c| format!(
                                " ({c:.2} M rays per CPU-s; gcls / Embree per CPU-s {:.2}x)",
                                t.mrays_per_s * t.wall_s / t.cpu_s / c
                            )),
                            t.mrays_per_s / e
                        ))
                    );
                }
                if let [one, all, ..] = m.cpu_scaling.as_slice() {
                    let _ = writeln!(
                        s,
                        "  scaling 1 -> {} threads: gcls {:.2}x{}",
                        all.threads,
                        all.mrays_per_s / one.mrays_per_s,
                        match (embree_on(1), embree_on(all.threads)) {
                            (Some(a), Some(b)) => format!(", Embree {:.2}x", b / a),
                            _ => String::new(),
                        }
                    );
                }
            }
            if let Some(r) = peer("embree", "mrays_per_s") {
                let _ = writeln!(
                    s,
                    "Embree (best of 1 and {} workers): {r:.2} M primary + shadow rays/s; \
                     geometry camera + shadow ray rate / Embree's: {}",
                    self.cores,
                    match m.shadow_rays {
                        Some(shadow) => {
                            let rays = (m.camera_rays + shadow) as f64;
                            let mut v = Vec::new();
                            if let Some(t) = &m.gpu {
                                v.push(format!("GPU {:.2}x", rays / t.geometry_s / 1e6 / r));
                            }
                            if let Some(t) = &m.cpu {
                                v.push(format!("CPU twins {:.2}x", rays / t.geometry_s / 1e6 / r));
                            }
                            v.join(", ")
                        }
                        None => "(shadow rays not counted: the CPU twins did not run)".into(),
                    }
                );
            }
        }
        if let Some(e) = &self.end_to_end {
            let _ = writeln!(
                s,
                "\ngcls --device cpu synth end to end ({} subdivisions, {:.0} MB written): \
                 {:.3} s = render {:.3} s + scene and writing {:.3} s; end to end / render {:.2}",
                e.subdivisions,
                e.written_mb,
                e.end_to_end_s,
                e.render_s,
                e.rest_s,
                e.end_to_end_over_render
            );
            if let (Some(c), Some(b)) = (e.cpu_s, e.cpu_bound_s) {
                let _ = writeln!(
                    s,
                    "  CPU time {c:.2} s over {} cores = {b:.3} s; end to end / that bound {:.2}",
                    self.cores,
                    e.end_to_end_s / b
                );
            }
            if let Some(p) = e.peak_rss_mb {
                let _ = writeln!(
                    s,
                    "  peak resident {p:.0} MB; frames and truth {:.0} MB",
                    e.bound_mb
                );
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_gives_each_path_its_ratios_to_the_peers() {
        let timings = |geometry_s: f64, total_s: f64| RenderTimings {
            geometry_s,
            total_s,
            ..Default::default()
        };
        let report = SynthBenchReport {
            camera: [4096, 3000],
            frames: 30,
            adapter: "test adapter".into(),
            cpu: "test cpu".into(),
            cores: 2,
            commit: "test".into(),
            frame_floor: Some(FrameFloor {
                bytes_read: 196.6e6,
                bytes_written: 12.3e6,
                read_gb_per_s: 16.0,
                write_gb_per_s: 12.3,
                floor_s: 0.5,
            }),
            meshes: vec![MeshFigures {
                triangles: 1390,
                bvh_s: 0.0,
                camera_rays: 12_000_000,
                gpu: Some(RenderTimings {
                    per_frame_s: 1.0,
                    ..timings(6.0, 12.0)
                }),
                gpu_mrays_per_s: Some(2.0),
                cpu: Some(RenderTimings {
                    per_frame_s: 0.1,
                    ..timings(2.0, 4.0)
                }),
                cpu_mrays_per_s: Some(6.0),
                peers: Some(serde_json::json!({
                    "mitsuba": {"per_frame_s": 1.6},
                    "embree": {"mrays_per_s": 16.0, "primary_rays": 12_000_000.0,
                               "shadow_rays": 11_000_000.0,
                               "by_threads": {"1": {"mrays_per_s": 9.0, "mrays_per_cpu_s": 8.0},
                                              "2": {"mrays_per_s": 16.0}}},
                })),
                shadow_rays: Some(10_000_000),
                cpu_scaling: vec![
                    ThreadRate {
                        threads: 1,
                        wall_s: 2.2,
                        cpu_s: 2.2,
                        mrays_per_s: 10.0,
                        mrays_per_s_per_thread: 10.0,
                    },
                    ThreadRate {
                        threads: 2,
                        wall_s: 1.15,
                        cpu_s: 2.3,
                        mrays_per_s: 19.0,
                        mrays_per_s_per_thread: 9.5,
                    },
                ],
            }],
            end_to_end: Some(SynthEndToEnd {
                subdivisions: 3,
                end_to_end_s: 3.0,
                render_s: 2.0,
                rest_s: 1.0,
                end_to_end_over_render: 1.5,
                cpu_s: Some(5.0),
                cpu_bound_s: Some(2.5),
                peak_rss_mb: Some(900.0),
                bound_mb: 819.0,
                written_mb: 670.0,
            }),
        };
        let table = report.table();
        assert!(
            table.contains(
                "3.000 s = render 2.000 s + scene and writing 1.000 s; end to end / render 1.50"
            ) && table
                .contains("CPU time 5.00 s over 2 cores = 2.500 s; end to end / that bound 1.20"),
            "{table}"
        );
        // Per frame 1 s and 0.1 s over a 0.5 s floor.
        assert!(
            table.contains("= 0.5000 s")
                && table.contains("extra frame / memory floor: GPU 2.00x, CPU twins 0.20x"),
            "{table}"
        );
        // 30 frames × 1.6 s = 48 s; 12 M rays / 1.6 s = 7.5 M rays/s.
        assert!(
            table.contains("48.00 s per sequence, 7.50 M camera rays/s"),
            "{table}"
        );
        assert!(
            table.contains("sequence speed-up over Mitsuba: GPU 4.00x, CPU twins 12.00x"),
            "{table}"
        );
        assert!(
            table.contains("geometry ray rate / Mitsuba's: GPU 0.27x, CPU twins 0.80x"),
            "{table}"
        );
        // Camera + shadow rays on both sides: 22 M rays in 6 s / 2 s = 3.67 / 11 M rays/s
        // against Embree's 16.
        assert!(
            table.contains("camera + shadow ray rate / Embree's: GPU 0.23x, CPU twins 0.69x"),
            "{table}"
        );
        assert!(
            table.contains(
                "Embree on 1 thread: 9.00 M rays/s, 9.00 per core (8.00 M rays per CPU-s; \
                 gcls / Embree per CPU-s 1.25x); gcls / Embree 1.11x"
            ),
            "{table}"
        );
        assert!(
            table.contains("scaling 1 -> 2 threads: gcls 1.90x, Embree 1.78x"),
            "{table}"
        );
    }
}
