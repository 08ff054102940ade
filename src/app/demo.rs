//! `gcls demo`: the whole area sensor on the bundled assets, with the paper's sensor preset.
//! It runs the accuracy study of the nominal rig ([`crate::app::accuracy`]: scans of a reference
//! plane at 0/30/60/90 mm, calibration, flat planes at 20/50/80 mm, a sphere, the slotted gauge
//! block), synthesizes the Stanford bunny, measures the gauge and the bunny with the study's
//! calibration, computes their error maps against the CAD meshes, and writes one Markdown
//! report with pictures (a camera frame, the decoded coordinate map, the mask, height maps,
//! error maps and histograms), the accuracy table and timings per stage, GPU and CPU.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::preview::Canvas;
use crate::scene::Scene;
use crate::synth::Rendered;

/// What to run.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Output directory.
    pub out: PathBuf,
    /// The 12 MP camera (`paper-12mp`) instead of 1280×960.
    pub full: bool,
    /// The assets directory (scenes, meshes).
    pub assets: PathBuf,
}

struct Stage {
    name: String,
    device: String,
    seconds: f64,
}

fn device_name(gpu: Option<&GpuContext>) -> String {
    gpu.map_or_else(
        || format!("CPU ({} threads)", rayon::current_num_threads()),
        |g| g.info.name.clone(),
    )
}

/// A bundled scene file with the rig switched to the 12 MP preset when `full`.
pub fn asset_scene(path: &Path, full: bool) -> Result<Scene> {
    let mut scene = Scene::load(path)?;
    if full {
        let mut file = scene.file.clone();
        file.rig = crate::rig::Preset::Paper12mp.rig();
        scene = Scene::from_file(file, path.parent().unwrap_or(Path::new(".")))?;
    }
    Ok(scene)
}

fn render_and_write(
    scene: &Scene,
    out: &Path,
    gpu: Option<&GpuContext>,
    stages: &mut Vec<Stage>,
    what: &str,
) -> Result<Rendered> {
    let t = Instant::now();
    let r = crate::synth::render(scene, gpu, &mut |_, _| {})?;
    stages.push(Stage {
        name: format!("synthesize {what} ({} frames)", r.stack.frames.len()),
        device: device_name(gpu),
        seconds: t.elapsed().as_secs_f64(),
    });
    crate::interrupt::check()?;
    crate::synth::write(&r, scene, out)?;
    Ok(r)
}

/// A grayscale picture of one camera frame with a DN scale bar.
fn frame_picture(values: &[u16], width: u32, height: u32, full_scale: f32) -> Canvas {
    let scale = width.div_ceil(1024).max(1);
    let (pw, ph) = (width / scale, height / scale);
    let cw = pw.max(480);
    let mut c = Canvas::new(cw, ph + 48, [32, 32, 32]);
    for y in 0..ph {
        for x in 0..pw {
            let v = values[((y * scale) * width + x * scale) as usize] as f32 / full_scale;
            let g = (v.clamp(0.0, 1.0) * 255.0) as u8;
            c.put(x, y, [g, g, g]);
        }
    }
    let bar = cw - 160;
    for x in 0..bar {
        let g = (x * 255 / (bar - 1)) as u8;
        c.rect(80 + x, ph + 8, 1, 14, [g, g, g]);
    }
    let white = [255, 255, 255];
    c.text(4, ph + 11, "0", white);
    c.text(84 + bar, ph + 11, &format!("{full_scale:.0}"), white);
    c.text(80, ph + 28, "camera frame (DN)", white);
    c
}

fn save(canvas: &Canvas, path: &Path) -> Result<()> {
    crate::io::write_png_rgb8(path, canvas.width, canvas.height, &canvas.rgb)
}

fn errormap_into(
    measure_dir: &Path,
    mesh: &Path,
    out: &Path,
    stages: &mut Vec<Stage>,
    name: &str,
) -> Result<crate::errormap::ErrorMapSummary> {
    let t = Instant::now();
    let e = crate::errormap::run(
        measure_dir,
        mesh,
        out,
        &crate::errormap::ErrorMapOptions::default(),
    )?;
    stages.push(Stage {
        name: format!(
            "error map of the {name} ({} points, BVH closest point)",
            e.stats.count
        ),
        device: device_name(None),
        seconds: t.elapsed().as_secs_f64(),
    });
    Ok(e)
}

/// Runs the demo; returns the report's Markdown.
pub fn run(opts: &DemoOptions, gpu: Option<&GpuContext>) -> Result<String> {
    let t_all = Instant::now();
    let dir = crate::io::OutputDir::create(&opts.out)?;
    let figures = dir.subdir("figures")?;
    let scans = dir.subdir("scans")?;
    dir.subdir("measure")?;
    dir.subdir("errormap")?;
    let mut stages = Vec::new();
    let mut md = String::new();

    // 1. The accuracy study of the nominal rig: calibration planes at 0/30/60/90 mm, flat planes
    //    at 20/50/80 mm, a sphere and the gauge block; it keeps the calibration and the gauge.
    let mut study = crate::app::accuracy::AccuracyOptions::paper();
    study.cases.truncate(1);
    study.verbose = true;
    study.save_dir = Some(scans.clone());
    if opts.full {
        (study.width, study.height) = (4096, 3000);
    }
    crate::progress::say("gcls demo: calibration and accuracy scans ...");
    let t = Instant::now();
    let report = crate::app::accuracy::run_study(&study, gpu)?;
    stages.push(Stage {
        name: format!(
            "accuracy study: synthesize, decode and measure {} scans, calibrate",
            study.calibration_heights_mm.len() + study.plane_heights_mm.len() + 2
        ),
        device: device_name(gpu),
        seconds: t.elapsed().as_secs_f64(),
    });
    let cal_path = scans.join("calibration_0.gcal");

    // 2. The gauge (kept by the study) and the bunny: measure, then the error maps.
    let bunny = asset_scene(&opts.assets.join("scenes/bunny.toml"), opts.full)?;
    let bunny_mesh = opts.assets.join("scenes/bunny.toml");
    crate::progress::say("gcls demo: the bunny ...");
    render_and_write(&bunny, &scans.join("bunny"), gpu, &mut stages, "bunny")?;
    let mut measured = Vec::new();
    for (name, stack_dir, mesh) in [
        (
            "gauge",
            scans.join("gauge_0"),
            scans.join("gauge_0/scene.toml"),
        ),
        ("bunny", scans.join("bunny"), bunny_mesh.clone()),
    ] {
        let t = Instant::now();
        let measure_dir = dir.path(&format!("measure/{name}"));
        let (summary, _) = crate::measure::run(&stack_dir, &cal_path, &measure_dir, gpu)?;
        stages.push(Stage {
            name: format!("measure the {name} (decode + height + point cloud)"),
            device: device_name(gpu),
            seconds: t.elapsed().as_secs_f64(),
        });
        let e = errormap_into(
            &measure_dir,
            &mesh,
            &dir.path(&format!("errormap/{name}")),
            &mut stages,
            name,
        )?;
        measured.push((name, stack_dir, summary, e));
    }

    // 3. Pictures: a camera frame of the gauge, its decoded map and mask, heights, errors.
    let gauge_stack = crate::stack::Stack::read(&measured[0].1)?;
    let cam = gauge_stack.manifest.camera;
    let frame_index = gauge_stack
        .manifest
        .frames
        .iter()
        .position(|f| {
            matches!(f.role, crate::pattern::FrameRole::Gray { bit, inverse: false, .. } if bit == 3)
        })
        .unwrap_or(0);
    let values: Vec<u16> = match &gauge_stack.frames[frame_index] {
        crate::stack::Samples::U8(v) => v.iter().map(|&x| x as u16).collect(),
        crate::stack::Samples::U16(v) => v.clone(),
    };
    save(
        &frame_picture(&values, cam.width, cam.height, cam.full_scale()),
        &figures.join("gauge_frame.png"),
    )?;
    let t = Instant::now();
    let decoded = crate::decode::decode(
        &gauge_stack,
        &crate::decode::DecodeConfig::default(),
        gpu,
        &mut crate::decode::Timings::default(),
    )?;
    stages.push(Stage {
        name: "decode the gauge (in memory)".into(),
        device: device_name(gpu),
        seconds: t.elapsed().as_secs_f64(),
    });
    let (pw, ph, rgb) = crate::preview::decode_preview(&decoded);
    crate::io::write_png_rgb8(&figures.join("gauge_decoded.png"), pw, ph, &rgb)?;
    let valid: Vec<f32> = decoded
        .mask
        .iter()
        .map(|&m| if m == 0 { 0.5 } else { f32::NAN })
        .collect();
    save(
        &crate::preview::false_colour(
            &valid,
            &decoded.mask,
            cam.width,
            cam.height,
            0.0,
            1.0,
            "decode mask: valid pixels in green, the others by reason",
        ),
        &figures.join("gauge_mask.png"),
    )?;
    let copy = |from: PathBuf, to: &str| -> Result<()> {
        std::fs::copy(&from, figures.join(to))
            .map(|_| ())
            .map_err(|e| Error::io(&from, e))
    };
    for (name, _, _, _) in &measured {
        copy(
            dir.path(&format!("measure/{name}/preview.png")),
            &format!("{name}_height.png"),
        )?;
        copy(
            dir.path(&format!("errormap/{name}/errormap.png")),
            &format!("{name}_errormap.png"),
        )?;
        copy(
            dir.path(&format!("errormap/{name}/histogram.png")),
            &format!("{name}_histogram.png"),
        )?;
    }

    // 4. The same gauge work on the CPU twins, for the timing table.
    if gpu.is_some() {
        crate::progress::say("gcls demo: timing the gauge on the CPU twins ...");
        let scene = Scene::load(&measured[0].1.join("scene.toml"))?;
        let t = Instant::now();
        let r = crate::synth::render(&scene, None, &mut |_, _| {})?;
        stages.push(Stage {
            name: format!("synthesize the gauge ({} frames)", r.stack.frames.len()),
            device: device_name(None),
            seconds: t.elapsed().as_secs_f64(),
        });
        let t = Instant::now();
        crate::decode::decode(
            &r.stack,
            &crate::decode::DecodeConfig::default(),
            None,
            &mut crate::decode::Timings::default(),
        )?;
        stages.push(Stage {
            name: "decode the gauge (in memory)".into(),
            device: device_name(None),
            seconds: t.elapsed().as_secs_f64(),
        });
        let t = Instant::now();
        crate::synth::render(&scene, gpu, &mut |_, _| {})?;
        stages.push(Stage {
            name: format!("synthesize the gauge ({} frames)", r.stack.frames.len()),
            device: device_name(gpu),
            seconds: t.elapsed().as_secs_f64(),
        });
    }

    // 5. The report.
    let _ = writeln!(md, "# gcls demo\n");
    let _ = writeln!(
        md,
        "The paper's area sensor (S = 490.19 mm, d = 160.91 mm, 0.165 mm per camera px), camera {}×{} px, {}-bit with shot and read noise, projector 1920×1080, {} frames per scan (GCLS columns with inverses). Device: {}.\n",
        cam.width,
        cam.height,
        cam.bit_depth,
        gauge_stack.frames.len(),
        device_name(gpu)
    );
    let _ = writeln!(md, "## Pictures\n");
    let _ = writeln!(md, "One camera frame of the sequence (Gray bit 3 on the gauge block):\n\n![frame](figures/gauge_frame.png)\n");
    let _ = writeln!(md, "The decoded projector column of every camera pixel, and the mask:\n\n![decoded](figures/gauge_decoded.png)\n\n![mask](figures/gauge_mask.png)\n");
    for (name, _, summary, e) in &measured {
        let _ = writeln!(
            md,
            "The {name}: height map ({:.1} % valid, {:.2} to {:.2} mm), error map against the CAD mesh and its histogram (signed point-to-mesh distance, + outside: mean {:.1} µm, RMS {:.1} µm, 99th percentile of |e| {:.1} µm):\n\n![{name}](figures/{name}_height.png)\n\n![{name} errors](figures/{name}_errormap.png)\n\n![{name} histogram](figures/{name}_histogram.png)\n",
            100.0 * summary.valid_fraction,
            summary.height_min_mm,
            summary.height_max_mm,
            1e3 * e.stats.mean_mm,
            1e3 * e.stats.rms_mm,
            1e3 * e.stats.abs_percentile("p99").unwrap_or(f64::NAN),
        );
    }
    let _ = writeln!(md, "## Accuracy\n\n{}", report.table());
    let _ = writeln!(
        md,
        "\n## Timings per stage\n\n| stage | device | seconds |\n|---|---|---|"
    );
    for s in &stages {
        let _ = writeln!(md, "| {} | {} | {:.2} |", s.name, s.device, s.seconds);
    }
    let _ = writeln!(
        md,
        "\nWhole demo: {:.1} s. Outputs: `scans/` (stacks with ground truth and the calibration), `measure/` (height maps, point clouds), `errormap/`.",
        t_all.elapsed().as_secs_f64()
    );
    let report_path = dir.path("report.md");
    crate::io::write_atomic(&report_path, |w| {
        use std::io::Write;
        w.write_all(md.as_bytes())
            .map_err(|e| Error::io(&report_path, e))
    })?;
    dir.commit()?;
    Ok(md)
}
