//! Projector frames on disk: the PNG of every frame of a pattern set and `patterns.json`
//! beside them, rendered by the CPU twin or the GPU host of the `pattern` kernel.

use serde::{Deserialize, Serialize};

use super::PatternSet;
use crate::error::Result;

/// The file written beside projector frames by [`write_projector_frames`].
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternManifest {
    /// Always `"gcls-patterns"`.
    pub format: String,
    /// Format version, 1.
    pub version: u32,
    /// The pattern set.
    pub pattern: PatternSet,
    /// The frame files in projection order.
    pub frames: Vec<crate::stack::FrameEntry>,
}

impl PatternManifest {
    /// Reads `patterns.json` (or the `gcls patterns` directory holding it) and checks its
    /// pattern set.
    pub fn load(path: &std::path::Path) -> Result<PatternManifest> {
        crate::io::note_input(path);
        let file = if path.is_dir() {
            path.join("patterns.json")
        } else {
            path.to_path_buf()
        };
        let text = crate::limits::read_regular_text(&file, "the pattern manifest")?;
        let manifest: PatternManifest =
            serde_json::from_str(&text).map_err(|e| crate::Error::Manifest {
                path: file.clone(),
                message: e.to_string(),
            })?;
        manifest.pattern.validate()?;
        Ok(manifest)
    }
}

/// Renders every frame of `set` (on `gpu` when given, else on the CPU twin) and writes them as
/// 8-bit PNGs plus `patterns.json` into `out`, atomically. Returns the number of frames.
pub fn write_projector_frames(
    set: &PatternSet,
    out: &std::path::Path,
    gpu: Option<&crate::gpu::GpuContext>,
) -> Result<usize> {
    use rayon::prelude::*;
    set.validate()?;
    // One 8-bit frame per rendering thread, and its PNG encoding (at most as large).
    let (w, h) = (set.projector.width as u64, set.projector.height as u64);
    let threads = if gpu.is_some() {
        1
    } else {
        rayon::current_num_threads() as u64
    };
    crate::limits::check_memory(
        "projector",
        &format!("rendering {w}x{h} px projector frames on {threads} threads"),
        crate::limits::product("projector", &[w, h, 2, threads])?,
    )?;
    let dir = crate::io::OutputDir::create(out)?;
    let roles = set.frames();
    let entries: Vec<crate::stack::FrameEntry> = roles
        .iter()
        .enumerate()
        .map(|(i, role)| crate::stack::FrameEntry {
            file: format!("p{i:03}_{}.png", role.file_stem()),
            role: *role,
        })
        .collect();
    let (w, h) = (set.projector.width, set.projector.height);
    let bar = crate::progress::Task::new("projector frames", "frames", roles.len() as u64);
    match gpu {
        Some(ctx) => {
            for e in &entries {
                crate::interrupt::check()?;
                let img = crate::pattern::gpu::render(ctx, set, e.role, 255, 0)?;
                crate::io::write_png_gray8(&dir.path(&e.file), w, h, &img)?;
                bar.inc(1);
            }
        }
        None => entries.par_iter().try_for_each(|e| {
            crate::interrupt::check()?;
            let img = crate::pattern::cpu::render(set, e.role, 255, 0);
            bar.inc(1);
            crate::io::write_png_gray8(&dir.path(&e.file), w, h, &img)
        })?,
    }
    drop(bar);
    let manifest = PatternManifest {
        format: "gcls-patterns".into(),
        version: 1,
        pattern: set.clone(),
        frames: entries,
    };
    crate::io::write_json(&dir.path("patterns.json"), &manifest)?;
    dir.commit()?;
    Ok(roles.len())
}
