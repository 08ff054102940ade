//! `gcls demo`: the main job on a bundled scene. It renders the projector patterns, synthesizes
//! the camera stack analytically (known truth), decodes it on the GPU and on the CPU, compares
//! both with the truth and with each other, and writes a Markdown report with pictures.

use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

use serde::Deserialize;

use crate::decode::{accuracy, DecodeConfig, DecodeOutput};
use crate::error::{Error, Result};
use crate::gpu::GpuContext;
use crate::pattern::{Axis, PatternSet};
use crate::synthetic::AnalyticScene;

/// The demo's scene file: a pattern set and an analytic scene.
#[derive(Clone, Debug, Deserialize)]
pub struct DemoScene {
    /// The projected patterns.
    pub pattern: PatternSet,
    /// What the camera sees.
    pub scene: AnalyticScene,
}

/// GPU against CPU on the same input: mask and stripe mismatches, largest coordinate gap.
pub fn agreement(a: &DecodeOutput, b: &DecodeOutput) -> (u64, u64, f32) {
    let masks = a.mask.iter().zip(&b.mask).filter(|(x, y)| x != y).count() as u64;
    let mut stripes = 0;
    let mut gap = 0f32;
    for (ma, mb) in a.axes.iter().zip(&b.axes) {
        stripes += ma
            .stripe
            .iter()
            .zip(&mb.stripe)
            .filter(|(x, y)| x != y)
            .count() as u64;
        for (x, y) in ma.coord_px.iter().zip(&mb.coord_px) {
            if x.is_finite() && y.is_finite() {
                gap = gap.max((x - y).abs());
            }
        }
    }
    (masks, stripes, gap)
}

/// Runs the demo into `out`; returns the report's text.
pub fn run(scene_path: &Path, out: &Path, gpu: Option<&GpuContext>) -> Result<String> {
    let text = std::fs::read_to_string(scene_path).map_err(|e| Error::io(scene_path, e))?;
    let demo: DemoScene = serde_json::from_str(&text).map_err(|e| Error::Manifest {
        path: scene_path.into(),
        message: e.to_string(),
    })?;
    demo.pattern.validate()?;
    let dir = crate::io::OutputDir::create(out)?;
    let mut md = String::new();
    let mut timing = Vec::new();

    let t = Instant::now();
    let n = crate::pattern::write_projector_frames(&demo.pattern, &dir.path("patterns"), gpu)?;
    timing.push((
        format!(
            "render {n} projector patterns ({})",
            if gpu.is_some() { "GPU" } else { "CPU" }
        ),
        t.elapsed().as_secs_f64(),
    ));

    let t = Instant::now();
    let (stack, tu, tv) = crate::synthetic::generate(&demo.pattern, &demo.scene);
    timing.push((
        "synthesize the camera stack (analytic, CPU)".into(),
        t.elapsed().as_secs_f64(),
    ));
    let t = Instant::now();
    stack.write(&dir.path("stack"))?;
    timing.push(("write the stack (PNG)".into(), t.elapsed().as_secs_f64()));

    let config = DecodeConfig::default();
    let mut runs = Vec::new();
    if let Some(ctx) = gpu {
        let (s, o) = crate::decode::run(
            &dir.path("stack"),
            &dir.path("decode-gpu"),
            &config,
            Some(ctx),
        )?;
        timing.push((format!("decode end to end, GPU: {}", s.device), s.total_s));
        timing.push(("  of which the kernel, GPU".into(), s.timings_s.kernel_s));
        runs.push(("GPU", s, o));
    }
    let (s, o) = crate::decode::run(&dir.path("stack"), &dir.path("decode-cpu"), &config, None)?;
    timing.push((format!("decode end to end, CPU: {}", s.device), s.total_s));
    timing.push(("  of which the kernel, CPU".into(), s.timings_s.kernel_s));
    runs.push(("CPU", s, o));

    let cam = demo.scene.camera;
    let _ = writeln!(md, "# gcls demo\n");
    let _ = writeln!(
        md,
        "Camera {}x{} px, {}-bit; projector {}x{} px; {} frames; blur {} px, noise {} LSB.\n",
        cam.width,
        cam.height,
        cam.bit_depth,
        demo.pattern.projector.width,
        demo.pattern.projector.height,
        stack.frames.len(),
        demo.scene.blur_px,
        demo.scene.noise_lsb
    );
    let line_frame = stack
        .manifest
        .frames
        .iter()
        .find(|f| matches!(f.role, crate::pattern::FrameRole::Line { .. }))
        .map(|f| f.file.clone());
    if let Some(f) = line_frame {
        let _ = writeln!(
            md,
            "One camera frame of the sequence (a line-shift frame):\n\n![frame](stack/{f})\n"
        );
    }
    let _ = writeln!(md, "## Accuracy against the analytic truth\n");
    let _ = writeln!(md, "| device | axis | valid pixels | RMS error (px) | max error (px) | errors > 0.5 px | RMS reported σ (px) |");
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (name, _, o) in &runs {
        for a in o
            .axes
            .iter()
            .map(|m| accuracy(o, m.axis, if m.axis == Axis::Columns { &tu } else { &tv }))
        {
            let _ = writeln!(
                md,
                "| {name} | {} | {} | {:.4} | {:.4} | {} | {:.4} |",
                a.axis.name(),
                a.valid_pixels,
                a.rms_error_px,
                a.max_error_px,
                a.period_errors,
                a.rms_sigma_px
            );
        }
    }
    if runs.len() == 2 {
        let (m, s, g) = agreement(&runs[0].2, &runs[1].2);
        let _ = writeln!(md, "\nGPU against CPU: {m} mask differences, {s} stripe differences, largest coordinate gap {g:.2e} px.\n");
    }
    let (_, s, o) = runs.last().unwrap();
    let _ = writeln!(md, "## Masks\n\n| reason | pixels |\n|---|---|");
    for (k, v) in &s.counts {
        let _ = writeln!(md, "| {k} | {v} |");
    }
    // Error map of the first axis.
    let maps = &o.axes[0];
    let t = if maps.axis == Axis::Columns { &tu } else { &tv };
    let err: Vec<f32> = maps
        .coord_px
        .iter()
        .zip(t.iter())
        .map(|(c, t)| c - t)
        .collect();
    let canvas = crate::preview::false_colour(
        &err,
        &o.mask,
        o.width,
        o.height,
        -0.1,
        0.1,
        "decode error (px)",
    );
    crate::io::write_png_rgb8(
        &dir.path("error_map.png"),
        canvas.width,
        canvas.height,
        &canvas.rgb,
    )?;
    let dec = if runs.len() == 2 {
        "decode-gpu"
    } else {
        "decode-cpu"
    };
    let _ = writeln!(md, "\n## Pictures\n\nDecoded coordinate map with the mask legend:\n\n![coordinates]({dec}/preview.png)\n");
    let _ = writeln!(
        md,
        "Decode error against the truth, {} axis:\n\n![error](error_map.png)\n",
        maps.axis.name()
    );
    let _ = writeln!(
        md,
        "## Timings (this machine)\n\n| stage | seconds |\n|---|---|"
    );
    for (k, v) in &timing {
        let _ = writeln!(md, "| {k} | {v:.3} |");
    }
    std::fs::write(dir.path("report.md"), &md).map_err(|e| Error::io(dir.path("report.md"), e))?;
    let written = dir.commit()?;
    Ok(format!(
        "{md}\nreport: {}",
        written.join("report.md").display()
    ))
}
