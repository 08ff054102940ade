//! `gcls bench [--quick]`: every benchmark in one run, GPU and CPU side by side, with plots:
//! throughput against image size (decode, height, synthesis), synthesis time against frame
//! count and against triangle count, and the peers where they are installed. Writes
//! `bench.json`, `bench.md` and the PNG charts into one directory.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::app::plot::{line_chart, Series};
use crate::bvh::Bvh;
use crate::error::Result;
use crate::gpu::GpuContext;
use crate::synth::render_with_bvh;

/// What to run.
#[derive(Clone, Debug)]
pub struct SuiteOptions {
    /// Small sizes and meshes (about two minutes on 2 cores).
    pub quick: bool,
    /// Run the Python peers (numpy, OpenCV, Mitsuba 3, Embree) at one size.
    pub peers: bool,
    /// Output directory.
    pub out: PathBuf,
}

/// One measured point: a size (or count) and the GPU and CPU figures.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Point {
    /// The x value (Mpix, frames or triangles).
    pub x: f64,
    /// GPU figure (rate in Mpix/s or time in s, as the table says).
    pub gpu: Option<f64>,
    /// CPU figure.
    pub cpu: f64,
}

/// The suite's report.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SuiteReport {
    /// Adapter.
    pub adapter: String,
    /// CPU model.
    pub cpu: String,
    /// Cores.
    pub cores: usize,
    /// The commit gcls was built from ([`crate::provenance::BUILD_COMMIT`]).
    pub commit: String,
    /// Decode kernel throughput (Mpix/s) against camera size (Mpix).
    pub decode_mpix_per_s: Vec<Point>,
    /// Height + point cloud throughput (Mpix/s) against camera size (Mpix).
    pub height_mpix_per_s: Vec<Point>,
    /// Synthesis geometry pass (M camera rays/s) against camera size (Mpix).
    pub synth_geometry_mrays_per_s: Vec<Point>,
    /// Synthesis shading + sensor per frame (Mpix/s) against camera size (Mpix).
    pub synth_frame_mpix_per_s: Vec<Point>,
    /// Synthesis whole sequence (s) against frame count.
    pub synth_seconds_vs_frames: Vec<Point>,
    /// Synthesis geometry pass (s) against triangles.
    pub synth_geometry_seconds_vs_triangles: Vec<Point>,
    /// Sensor planning of the car panel (s, whole plan) against triangles.
    pub plan_seconds_vs_triangles: Vec<Point>,
    /// Peers' figures, when run.
    pub peers: serde_json::Value,
}

fn size_for(mpix: f64) -> (u32, u32) {
    // 4:3-ish like the 4096×3000 bench camera, width a multiple of 16.
    let w = ((mpix * 1e6 * 4096.0 / 3000.0).sqrt() / 16.0).round() as u32 * 16;
    let h = (mpix * 1e6 / w as f64).round() as u32;
    (w, h)
}

fn synth_point(
    width: u32,
    height: u32,
    subdivisions: u32,
    period: Option<u32>,
    gpu: Option<&GpuContext>,
) -> Result<(
    usize,
    usize,
    Option<crate::synth::RenderTimings>,
    crate::synth::RenderTimings,
    u64,
)> {
    let mut scene = super::synth::bench_scene(width, height, subdivisions)?;
    if let Some(p) = period {
        scene.file.patterns.period_px = p;
        scene.file.patterns.line_width_px = (p / 4).max(1);
        scene = crate::scene::Scene::from_file(scene.file.clone(), Path::new("."))?;
    }
    let bvh = Bvh::build(&scene.mesh);
    let g = match gpu {
        Some(ctx) => Some(render_with_bvh(&scene, &bvh, Some(ctx), &mut |_, _| {})?),
        None => None,
    };
    let c = render_with_bvh(&scene, &bvh, None, &mut |_, _| {})?;
    Ok((
        scene.mesh.triangles.len(),
        scene.patterns.frames().len(),
        g.map(|r| r.timings),
        c.timings,
        c.camera_rays,
    ))
}

/// Begins the next benchmark case: a step of the bar, and a line of the log.
fn case(task: &crate::progress::Task, line: String) {
    task.step(&line);
    crate::progress::say(&line);
}

/// Runs the suite.
pub fn run(opts: &SuiteOptions, gpu: Option<&GpuContext>) -> Result<SuiteReport> {
    let sizes: &[f64] = if opts.quick {
        &[0.25, 0.5, 1.0]
    } else {
        &[1.0, 4.0, 12.0, 24.0]
    };
    let mut r = SuiteReport {
        adapter: gpu.map_or_else(|| "none".into(), |g| g.describe()),
        cpu: crate::provenance::cpu_model(),
        cores: rayon::current_num_threads(),
        commit: crate::provenance::BUILD_COMMIT.into(),
        ..Default::default()
    };
    // The suite's directory is assembled under a temporary name and committed at the end.
    let dir = crate::io::OutputDir::create(&opts.out)?;
    let subdivisions: &[u32] = if opts.quick {
        &[2, 4, 6]
    } else {
        &[2, 4, 6, 8]
    };
    const PERIODS: [u32; 5] = [4, 8, 12, 16, 32];
    // Three cases a size, one a period and subdivision, the planner, the peers.
    let cases = 3 * sizes.len() + PERIODS.len() + subdivisions.len() + 1 + usize::from(opts.peers);
    let task = crate::progress::Task::new("bench", "cases", cases as u64);
    super::synth::warm_up(gpu)?;
    for &mp in sizes {
        let (w, h) = size_for(mp);
        let x = (w * h) as f64 / 1e6;
        case(
            &task,
            format!("gcls bench: {w}x{h} ({x:.2} Mpix): decode ..."),
        );
        let d = super::decode(
            &super::DecodeBenchOptions {
                width: w,
                height: h,
                repeat: 1,
                peers: false,
                files: false,
            },
            gpu,
        )?;
        r.decode_mpix_per_s.push(Point {
            x,
            gpu: d.gpu_path.as_ref().map(|g| g.kernel_mpix_per_s),
            cpu: d.cpu_path.kernel_mpix_per_s,
        });
        case(&task, format!("gcls bench: {w}x{h}: height ..."));
        let hb = crate::measure::bench(w, h, 1, gpu)?;
        r.height_mpix_per_s.push(Point {
            x,
            gpu: hb.gpu.as_ref().map(|g| g.mpix_per_s),
            cpu: hb.cpu.mpix_per_s,
        });
        case(&task, format!("gcls bench: {w}x{h}: synthesis ..."));
        let (_, _, g, c, rays) = synth_point(w, h, 3, None, gpu)?;
        r.synth_geometry_mrays_per_s.push(Point {
            x,
            gpu: g.as_ref().map(|t| rays as f64 / t.geometry_s / 1e6),
            cpu: rays as f64 / c.geometry_s / 1e6,
        });
        r.synth_frame_mpix_per_s.push(Point {
            x,
            gpu: g.as_ref().map(|t| x / t.per_frame_s),
            cpu: x / c.per_frame_s,
        });
    }
    let (fw, fh) = size_for(if opts.quick { 0.5 } else { 2.0 });
    for period in PERIODS {
        case(
            &task,
            format!("gcls bench: synthesis, period {period} px ..."),
        );
        let (_, frames, g, c, _) = synth_point(fw, fh, 3, Some(period), gpu)?;
        r.synth_seconds_vs_frames.push(Point {
            x: frames as f64,
            gpu: g.map(|t| t.total_s),
            cpu: c.total_s,
        });
    }
    for &sub in subdivisions {
        case(
            &task,
            format!("gcls bench: synthesis, sphere subdivision {sub} ..."),
        );
        let (tris, _, g, c, _) = synth_point(fw, fh, sub, None, gpu)?;
        r.synth_geometry_seconds_vs_triangles.push(Point {
            x: tris as f64,
            gpu: g.map(|t| t.geometry_s),
            cpu: c.geometry_s,
        });
    }
    case(&task, "gcls bench: the planner ...".into());
    r.plan_seconds_vs_triangles = crate::plan::bench_points(opts.quick, gpu)?
        .into_iter()
        .map(|(x, gpu, cpu)| Point { x, gpu, cpu })
        .collect();
    if opts.peers {
        case(&task, "gcls bench: peers ...".into());
        let (w, h) = size_for(if opts.quick { 1.0 } else { 12.0 });
        let d = super::decode(
            &super::DecodeBenchOptions {
                width: w,
                height: h,
                repeat: 1,
                peers: true,
                files: false,
            },
            gpu,
        )?;
        let s = super::synth::synth(
            &super::synth::SynthBenchOptions {
                width: w,
                height: h,
                subdivisions: [3, if opts.quick { 6 } else { 8 }],
                cpu: false,
                peers: true,
                peers_budget_s: if opts.quick { 120.0 } else { 300.0 },
            },
            gpu,
        )?;
        r.peers = serde_json::json!({
            "camera": [w, h],
            "decode": d.peers,
            "synth": s.meshes.iter().map(|m| serde_json::json!({"triangles": m.triangles, "peers": m.peers})).collect::<Vec<_>>(),
        });
    }
    write(&r, &dir.path(""))?;
    dir.commit()?;
    Ok(r)
}

fn series(points: &[Point], name: &str) -> Vec<Series> {
    let mut out = vec![Series {
        name: format!("{name} CPU"),
        points: points.iter().map(|p| (p.x, p.cpu)).collect(),
    }];
    if points.iter().any(|p| p.gpu.is_some()) {
        out.insert(
            0,
            Series {
                name: format!("{name} GPU"),
                points: points
                    .iter()
                    .filter_map(|p| p.gpu.map(|g| (p.x, g)))
                    .collect(),
            },
        );
    }
    out
}

/// The peers as single points on the throughput chart, at the size they ran at.
fn peer_points(r: &SuiteReport) -> Vec<Series> {
    let Some(cam) = r.peers.get("camera").and_then(|c| c.as_array()) else {
        return Vec::new();
    };
    let mpix = cam.iter().filter_map(|v| v.as_f64()).product::<f64>() / 1e6;
    let get = |path: &[&str]| {
        path.iter()
            .try_fold(&r.peers, |v, k| v.get(*k))
            .and_then(|v| v.as_f64())
    };
    let mut out = Vec::new();
    let mut point = |name: &str, v: Option<f64>| {
        if let Some(v) = v.filter(|v| v.is_finite() && *v > 0.0) {
            out.push(Series {
                name: name.into(),
                points: vec![(mpix, v)],
            });
        }
    };
    point(
        "numpy GCLS decoder",
        get(&["decode", "numpy_gcls", "mpix_per_s"]),
    );
    point(
        "OpenCV GrayCodePattern (per camera px)",
        get(&["decode", "opencv_graycode", "mpix_per_s_per_camera"]),
    );
    let synth = r
        .peers
        .get("synth")
        .and_then(|s| s.get(0))
        .and_then(|m| m.get("peers"));
    if let Some(p) = synth {
        point(
            "Embree (Mrays/s)",
            p.get("embree")
                .and_then(|e| e.get("mrays_per_s"))
                .and_then(|v| v.as_f64()),
        );
        point(
            "Mitsuba 3 per frame",
            p.get("mitsuba")
                .and_then(|m| m.get("per_frame_s"))
                .and_then(|v| v.as_f64())
                .map(|t| mpix / t),
        );
    }
    out
}

fn write(r: &SuiteReport, out: &Path) -> Result<()> {
    crate::io::write_json(&out.join("bench.json"), r)?;
    let mut thr = series(&r.decode_mpix_per_s, "decode");
    thr.extend(series(&r.height_mpix_per_s, "height+points"));
    thr.extend(series(
        &r.synth_geometry_mrays_per_s,
        "synth geometry (Mrays/s)",
    ));
    thr.extend(series(&r.synth_frame_mpix_per_s, "synth per frame"));
    thr.extend(peer_points(r));
    line_chart(
        &out.join("throughput_vs_size.png"),
        &format!("Throughput against image size ({} cores)", r.cores),
        "camera size (Mpix)",
        "Mpix/s (log)",
        &thr,
        false,
        true,
    )?;
    line_chart(
        &out.join("synth_vs_frames.png"),
        "Synthesis: whole sequence against frame count",
        "frames",
        "seconds",
        &series(&r.synth_seconds_vs_frames, "synthesis"),
        false,
        false,
    )?;
    line_chart(
        &out.join("synth_vs_triangles.png"),
        "Synthesis: geometry pass against triangle count",
        "triangles (log)",
        "seconds (log)",
        &series(&r.synth_geometry_seconds_vs_triangles, "geometry pass"),
        true,
        true,
    )?;
    crate::io::write_atomic(&out.join("bench.md"), |w| {
        use std::io::Write;
        w.write_all(r.markdown().as_bytes())
            .map_err(|e| crate::Error::io(out.join("bench.md"), e))
    })
}

/// The table `gcls bench` prints ([`SuiteReport::markdown`]).
impl std::fmt::Display for SuiteReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.markdown())
    }
}

impl SuiteReport {
    /// The report as Markdown, with the charts.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# gcls bench\n\nAdapter: {}. CPU: {} ({} threads). gcls at commit {}.\n",
            self.adapter, self.cpu, self.cores, self.commit
        );
        let table = |s: &mut String, title: &str, unit: &str, x: &str, pts: &[Point]| {
            let _ = writeln!(
                s,
                "## {title}\n\n| {x} | GPU {unit} | CPU {unit} | GPU/CPU |\n|---|---|---|---|"
            );
            for p in pts {
                let g = p.gpu.map_or("–".into(), |g| format!("{g:.3}"));
                let ratio = p.gpu.map_or("–".into(), |g| {
                    // Rates: bigger is better; times: smaller is better.
                    if unit.contains("/s") {
                        format!("{:.2}", g / p.cpu)
                    } else {
                        format!("{:.2}", p.cpu / g)
                    }
                });
                // Counts (frames, triangles) print whole; sizes with two decimals.
                let at = if matches!(x, "frames" | "triangles") {
                    format!("{}", p.x)
                } else {
                    format!("{:.2}", p.x)
                };
                let _ = writeln!(s, "| {at} | {g} | {:.3} | {ratio} |", p.cpu);
            }
            let _ = writeln!(s);
        };
        table(
            &mut s,
            "Decode kernel",
            "Mpix/s",
            "Mpix",
            &self.decode_mpix_per_s,
        );
        table(
            &mut s,
            "Height + point cloud",
            "Mpix/s",
            "Mpix",
            &self.height_mpix_per_s,
        );
        table(
            &mut s,
            "Synthesis geometry pass",
            "Mrays/s",
            "Mpix",
            &self.synth_geometry_mrays_per_s,
        );
        table(
            &mut s,
            "Synthesis, one extra frame",
            "Mpix/s",
            "Mpix",
            &self.synth_frame_mpix_per_s,
        );
        table(
            &mut s,
            "Synthesis, whole sequence against frame count",
            "s",
            "frames",
            &self.synth_seconds_vs_frames,
        );
        table(
            &mut s,
            "Synthesis geometry pass against triangle count",
            "s",
            "triangles",
            &self.synth_geometry_seconds_vs_triangles,
        );
        table(
            &mut s,
            "Sensor planning of the car panel (whole plan)",
            "s",
            "triangles",
            &self.plan_seconds_vs_triangles,
        );
        let _ = writeln!(
            s,
            "GPU/CPU is the GPU's speed over the CPU's (above 1: the GPU is faster).\n"
        );
        let _ = writeln!(
            s,
            "![throughput](throughput_vs_size.png)\n\n![frames](synth_vs_frames.png)\n\n![triangles](synth_vs_triangles.png)\n"
        );
        if !self.peers.is_null() {
            let _ = writeln!(
                s,
                "## Peers\n\n```json\n{}\n```",
                serde_json::to_string_pretty(&self.peers).unwrap_or_default()
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn markdown_prints_counts_whole_and_sizes_with_decimals() {
        let report = SuiteReport {
            decode_mpix_per_s: vec![Point {
                x: 1.0,
                gpu: Some(30.0),
                cpu: 40.0,
            }],
            synth_geometry_seconds_vs_triangles: vec![Point {
                x: 1310830.0,
                gpu: None,
                cpu: 0.5,
            }],
            ..Default::default()
        };
        let md = report.markdown();
        assert!(md.contains("| 1.00 | 30.000 | 40.000 | 0.75 |"), "{md}");
        assert!(md.contains("| 1310830 | – | 0.500 | – |"), "{md}");
    }
}
