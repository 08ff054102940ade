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
    /// Per mesh.
    pub meshes: Vec<MeshFigures>,
}

/// The benchmark scene at `width × height` with an icosphere of `subdivisions`.
pub fn bench_scene(width: u32, height: u32, subdivisions: u32) -> Result<Scene> {
    let text = format!(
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
    );
    Scene::parse(&text, Path::new("bench scene"), Path::new("."))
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
    for &sub in &opts.subdivisions {
        let scene = bench_scene(opts.width, opts.height, sub)?;
        frames = scene.patterns.frames().len();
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
        let rate = |t: &RenderTimings| camera_rays as f64 / t.geometry_s / 1e6;
        let peers = if opts.peers {
            let dir = tempfile::tempdir().map_err(|e| Error::io("temp dir", e))?;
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
        });
    }
    Ok(SynthBenchReport {
        camera: [opts.width, opts.height],
        frames,
        adapter: gpu.map_or_else(|| "none".into(), |g| g.describe()),
        cpu: super::cpu_name(),
        cores: rayon::current_num_threads(),
        meshes,
    })
}

impl SynthBenchReport {
    /// A plain-text table with the ratios.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "synthesis benchmark: {}x{} px, {} frames, CPU {} ({} cores), adapter {}",
            self.camera[0], self.camera[1], self.frames, self.cpu, self.cores, self.adapter
        );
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
            if let Some(r) = peer("embree", "mrays_per_s") {
                let _ = writeln!(
                    s,
                    "Embree: {r:.2} Mrays/s; geometry ray rate / Embree: {}",
                    ratios(&|_, g| g / r)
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
            meshes: vec![MeshFigures {
                triangles: 1390,
                bvh_s: 0.0,
                camera_rays: 12_000_000,
                gpu: Some(timings(6.0, 12.0)),
                gpu_mrays_per_s: Some(2.0),
                cpu: Some(timings(2.0, 4.0)),
                cpu_mrays_per_s: Some(6.0),
                peers: Some(serde_json::json!({
                    "mitsuba": {"per_frame_s": 1.6},
                    "embree": {"mrays_per_s": 16.0},
                })),
            }],
        };
        let table = report.table();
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
        assert!(
            table.contains("geometry ray rate / Embree: GPU 0.12x, CPU twins 0.38x"),
            "{table}"
        );
    }
}
