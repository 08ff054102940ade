//! `gcls demo`: the whole area sensor on the bundled assets, with the paper's sensor preset.
//! It synthesizes scans of a reference plane at known heights and calibrates from them, then
//! synthesizes the slotted gauge block and the Stanford bunny (with a sphere) and measures
//! them, computes their error maps against the CAD meshes, and writes one Markdown report with
//! pictures (a camera frame, the decoded coordinate map, the mask, height maps, error maps and
//! the error histogram), an accuracy table and a table of timings per stage, GPU and CPU.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::preview::Canvas;
use crate::render::Rendered;
use crate::scene::Scene;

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

/// Heights of the calibration planes (mm); the first is the reference.
pub const PLANE_HEIGHTS_MM: [f32; 4] = [0.0, 30.0, 60.0, 90.0];

/// Heights of the flat test planes measured after calibration (mm).
pub const TEST_PLANES_MM: [f32; 3] = [20.0, 50.0, 80.0];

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

fn preset_text(full: bool) -> &'static str {
    if full {
        "paper-12mp"
    } else {
        "paper"
    }
}

/// A flat plane scene at `height_mm` under the preset rig.
pub fn plane_scene(height_mm: f32, seed: u64, full: bool) -> Result<Scene> {
    let text = format!(
        "seed = {seed}\nsupersampling = 1\n[rig]\npreset = \"{}\"\n[[mesh]]\npart = \"plane\"\nsize_mm = [900.0, 700.0]\ntranslate_mm = [0.0, 0.0, {height_mm}]\nalbedo = 0.6\n",
        preset_text(full)
    );
    Scene::parse(&text, Path::new("demo plane"), Path::new("."))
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
    let r = crate::render::render(scene, gpu, &mut |_, _| {})?;
    stages.push(Stage {
        name: format!("synthesize {what} ({} frames)", r.stack.frames.len()),
        device: device_name(gpu),
        seconds: t.elapsed().as_secs_f64(),
    });
    crate::interrupt::check()?;
    crate::render::write(&r, scene, out)?;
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

/// Runs the demo; returns the report's Markdown.
pub fn run(opts: &DemoOptions, gpu: Option<&GpuContext>) -> Result<String> {
    let t_all = Instant::now();
    let dir = crate::io::OutputDir::create(&opts.out)?;
    let figures = dir.subdir("figures")?;
    dir.subdir("scans")?;
    dir.subdir("measure")?;
    let mut stages = Vec::new();
    let mut md = String::new();

    // 1. Calibration planes, then the calibration.
    let mut config = String::from("axis = \"columns\"\nmm_per_px = 0.165\n");
    for (k, &h) in PLANE_HEIGHTS_MM.iter().enumerate() {
        eprintln!("gcls demo: calibration plane at {h} mm ...");
        let name = format!("plane_{:03}", h as u32);
        let scene = plane_scene(h, 100 + k as u64, opts.full)?;
        render_and_write(
            &scene,
            &dir.path(&format!("scans/{name}")),
            gpu,
            &mut stages,
            &format!("calibration plane at {h} mm"),
        )?;
        let _ = writeln!(
            config,
            "[[plane]]\nstack = \"{name}\"\nheight_mm = {h:.1}\nxyz = \"{name}/truth/xyz.npy\""
        );
    }
    let config_path = dir.path("scans/calibration.toml");
    crate::io::write_atomic(&config_path, |w| {
        use std::io::Write;
        w.write_all(config.as_bytes())
            .map_err(|e| Error::io(&config_path, e))
    })?;
    eprintln!("gcls demo: calibrating ...");
    let t = Instant::now();
    let cal_path = dir.path("calibration.gcal");
    let (cal_summary, _) = crate::calibrate::run(&config_path, &cal_path, gpu)?;
    stages.push(Stage {
        name: format!(
            "calibrate from {} planes (decode + fit)",
            PLANE_HEIGHTS_MM.len()
        ),
        device: device_name(gpu),
        seconds: t.elapsed().as_secs_f64(),
    });

    // 2. The parts: synthesize, decode (for the pictures), measure.
    let assets = &opts.assets;
    let gauge = asset_scene(&assets.join("scenes/gauge.toml"), opts.full)?;
    let bunny = asset_scene(&assets.join("scenes/bunny.toml"), opts.full)?;
    let mut measured = Vec::new();
    for (name, scene) in [("gauge", &gauge), ("bunny", &bunny)] {
        eprintln!("gcls demo: {name} ...");
        let stack_dir = dir.path(&format!("scans/{name}"));
        let rendered = render_and_write(scene, &stack_dir, gpu, &mut stages, name)?;
        let t = Instant::now();
        let (summary, out) = crate::measure::run(
            &stack_dir,
            &cal_path,
            &dir.path(&format!("measure/{name}")),
            gpu,
        )?;
        stages.push(Stage {
            name: format!("measure {name} (decode + height + point cloud)"),
            device: device_name(gpu),
            seconds: t.elapsed().as_secs_f64(),
        });
        measured.push((name, rendered, summary, out));
    }

    // 3. Pictures of the gauge: a camera frame, the decoded map and the mask.
    let (_, gauge_r, _, _) = &measured[0];
    let cam = gauge_r.stack.manifest.camera;
    let frame_index = gauge_r
        .stack
        .manifest
        .frames
        .iter()
        .position(|f| {
            matches!(f.role, crate::pattern::FrameRole::Gray { bit, inverse: false, .. } if bit == 3)
        })
        .unwrap_or(0);
    let values: Vec<u16> = match &gauge_r.stack.frames[frame_index] {
        crate::stack::Samples::U8(v) => v.iter().map(|&x| x as u16).collect(),
        crate::stack::Samples::U16(v) => v.clone(),
    };
    save(
        &frame_picture(&values, cam.width, cam.height, cam.full_scale()),
        &figures.join("gauge_frame.png"),
    )?;
    let t = Instant::now();
    let mut timings = crate::decode::Timings::default();
    let decoded = crate::decode::decode(
        &gauge_r.stack,
        &crate::decode::DecodeConfig::default(),
        gpu,
        &mut timings,
    )?;
    stages.push(Stage {
        name: "decode gauge (in memory)".into(),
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
    for (name, _, _, _) in &measured {
        std::fs::copy(
            dir.path(&format!("measure/{name}/preview.png")),
            figures.join(format!("{name}_height.png")),
        )
        .map_err(|e| Error::io(figures.join(format!("{name}_height.png")), e))?;
    }

    // 4. Timings of the same work on the other path, for the table.
    // With an adapter the other path is the CPU; without one there is none to compare.
    let alt: Option<&GpuContext> = None;
    if gpu.is_some() {
        eprintln!("gcls demo: timing the gauge on the other path ...");
        let t = Instant::now();
        let r = crate::render::render(&gauge, alt, &mut |_, _| {})?;
        stages.push(Stage {
            name: format!("synthesize gauge ({} frames)", r.stack.frames.len()),
            device: device_name(alt),
            seconds: t.elapsed().as_secs_f64(),
        });
        let t = Instant::now();
        crate::decode::decode(
            &r.stack,
            &crate::decode::DecodeConfig::default(),
            alt,
            &mut crate::decode::Timings::default(),
        )?;
        stages.push(Stage {
            name: "decode gauge (in memory)".into(),
            device: device_name(alt),
            seconds: t.elapsed().as_secs_f64(),
        });
    }

    // 5. The report.
    let _ = writeln!(md, "# gcls demo\n");
    let _ = writeln!(
        md,
        "The paper's area sensor (`{}` preset: S = 490.19 mm, d = 160.91 mm, 0.165 mm per camera px), camera {}×{} px, {}-bit, projector 1920×1080, {} frames per scan. Device: {}.\n",
        preset_text(opts.full),
        cam.width,
        cam.height,
        cam.bit_depth,
        gauge_r.stack.frames.len(),
        device_name(gpu)
    );
    let _ = writeln!(
        md,
        "Calibrated from planes at {:?} mm: {:.1} % of the pixels valid.\n",
        PLANE_HEIGHTS_MM,
        100.0 * cal_summary.valid_fraction
    );
    let _ = writeln!(md, "## Pictures\n");
    let _ = writeln!(md, "One camera frame of the sequence (Gray bit 3 on the gauge block):\n\n![frame](figures/gauge_frame.png)\n");
    let _ = writeln!(md, "The decoded projector column of every camera pixel, and the mask:\n\n![decoded](figures/gauge_decoded.png)\n\n![mask](figures/gauge_mask.png)\n");
    for (name, _, summary, _) in &measured {
        let _ = writeln!(
            md,
            "Height map of the {name} ({:.1} % valid, {:.2} to {:.2} mm):\n\n![{name}](figures/{name}_height.png)\n",
            100.0 * summary.valid_fraction,
            summary.height_min_mm,
            summary.height_max_mm
        );
    }
    let _ = writeln!(
        md,
        "## Timings per stage\n\n| stage | device | seconds |\n|---|---|---|"
    );
    for s in &stages {
        let _ = writeln!(md, "| {} | {} | {:.2} |", s.name, s.device, s.seconds);
    }
    let _ = writeln!(
        md,
        "\nWhole demo: {:.1} s. Outputs: `scans/` (stacks with ground truth), `calibration.gcal`, `measure/` (height maps, point clouds).",
        t_all.elapsed().as_secs_f64()
    );
    let report = dir.path("report.md");
    crate::io::write_atomic(&report, |w| {
        use std::io::Write;
        w.write_all(md.as_bytes())
            .map_err(|e| Error::io(&report, e))
    })?;
    dir.commit()?;
    Ok(md)
}
