//! The file-stack part of `gcls bench decode`: the benchmark stack on disk as PNG and as JPEG,
//! reading its files once against `gcls decode` end to end (files in, every output written),
//! and the peak memory of that decode against its bound (`Manifest::decode_peak_bytes`).
//!
//! The end-to-end run is a child process (`gcls --device cpu decode`, the binary running the
//! benchmark) so that its peak resident set (`VmHWM`, which it writes as it exits) is the
//! decode's alone (`ru_maxrss` would not do: a child inherits its parent's at the fork);
//! where the benchmark does not run from the `gcls` binary (a library caller) it runs in this
//! process and the peak is not measured.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::stack::{Samples, Stack, MANIFEST_NAME};

/// The JPEG quality the benchmark stack is written at (the `image` crate's encoder, 1..=100).
pub const BENCH_JPEG_QUALITY: u8 = 95;

/// One file format's figures.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FileStackFigures {
    /// "PNG" or "JPEG q95".
    pub format: String,
    /// Size of the frame files (MB).
    pub files_mb: f64,
    /// Reading (decompressing) every frame once (`Stack::read`, frames in parallel), best of
    /// the repeats (s).
    pub read_only_s: f64,
    /// `gcls --device cpu decode` end to end, best of the repeats (s).
    pub end_to_end_s: f64,
    /// `end_to_end_s / read_only_s`.
    pub end_to_end_over_read: f64,
    /// User + system CPU time of the fastest end-to-end run (s), where it ran as a child.
    pub end_to_end_cpu_s: Option<f64>,
    /// `end_to_end_cpu_s` over the cores: the least wall time that work can take here (s).
    pub end_to_end_cpu_bound_s: Option<f64>,
    /// Peak resident set of the end-to-end run (MB), where it ran as a child process.
    pub peak_rss_mb: Option<f64>,
    /// Peak resident set of the same binary failing at once on a missing stack: the part of
    /// `peak_rss_mb` that is the program, not the decode (MB).
    pub base_rss_mb: Option<f64>,
    /// The decode's memory bound, `Manifest::decode_peak_bytes` (MB).
    pub bound_mb: f64,
    /// The fastest end-to-end run's phases (its `summary.json` `timings_s`).
    pub end_to_end_timings: Option<serde_json::Value>,
}

/// Writes `stack`'s frames as 8-bit gray JPEGs at `quality` into `dir`, with its manifest.
pub fn write_jpeg_stack(stack: &Stack, dir: &Path, quality: u8) -> Result<()> {
    use rayon::prelude::*;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let cam = stack.manifest.camera;
    let mut manifest = stack.manifest.clone();
    for f in manifest.frames.iter_mut() {
        f.file = Path::new(&f.file)
            .with_extension("jpg")
            .to_string_lossy()
            .into_owned();
    }
    manifest
        .frames
        .par_iter()
        .zip(&stack.frames)
        .try_for_each(|(f, s)| {
            let Samples::U8(v) = s else {
                return Err(Error::param("camera", "JPEG frames need an 8-bit stack"));
            };
            let path = dir.join(&f.file);
            let mut buf = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
                .encode(v, cam.width, cam.height, image::ExtendedColorType::L8)
                .map_err(|e| Error::Image {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
            std::fs::write(&path, buf).map_err(|e| Error::io(&path, e))
        })?;
    crate::io::write_json(&dir.join(MANIFEST_NAME), &manifest)
}

/// Total size of the frame files of the stack in `dir` (MB).
fn files_mb(dir: &Path) -> f64 {
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name() != MANIFEST_NAME)
        .filter_map(|e| e.metadata().ok())
        .map(|m| m.len())
        .sum::<u64>() as f64
        / 1e6
}

/// The `gcls` binary running this benchmark, if it is one.
pub(super) fn gcls_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    (exe.file_stem()? == "gcls").then_some(exe)
}

/// Runs `exe args` to its end: wall time (s) and peak resident set (MB, the child's own
/// `VmHWM`, see [`crate::mem::PEAK_RSS_FILE_ENV`]).
pub(super) fn run_child(
    exe: &Path,
    args: &[&std::ffi::OsStr],
    scratch: &Path,
    must_succeed: bool,
) -> Result<(f64, Option<f64>)> {
    let rss_file = scratch.join("peak-rss.txt");
    let _ = std::fs::remove_file(&rss_file);
    let t = Instant::now();
    let s = crate::interrupt::run_child(
        std::process::Command::new(exe)
            .args(args)
            .env(crate::mem::PEAK_RSS_FILE_ENV, &rss_file)
            .stdout(std::process::Stdio::null())
            .stderr(if must_succeed {
                std::process::Stdio::inherit()
            } else {
                std::process::Stdio::null()
            }),
    )
    .map_err(|e| Error::io(exe, e))?;
    let wall = t.elapsed().as_secs_f64();
    if must_succeed && !s.success() {
        return Err(Error::param(
            "bench",
            format!("{} {args:?} failed: {s}", exe.display()),
        ));
    }
    let rss = std::fs::read_to_string(&rss_file)
        .ok()
        .and_then(|t| t.trim().parse::<f64>().ok())
        .map(|b| b / 1e6);
    Ok((wall, rss))
}

/// Reads the stack in `dir` once and decodes it end to end `repeat` times (best kept), writing
/// the outputs under `scratch`.
pub fn measure(format: &str, dir: &Path, scratch: &Path, repeat: u32) -> Result<FileStackFigures> {
    let mut read_only = f64::INFINITY;
    let mut bound = 0;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let s = Stack::read(dir)?;
        read_only = read_only.min(t.elapsed().as_secs_f64());
        let whole = s
            .manifest
            .frames
            .iter()
            .filter(|e| !e.file.to_ascii_lowercase().ends_with(".png"))
            .count() as u64;
        bound = s.manifest.decode_peak_bytes(whole)?;
    }
    let exe = gcls_binary();
    let base_rss_mb = match &exe {
        // The program alone: a decode that fails on its missing stack at once.
        Some(exe) => {
            let missing = scratch.join("no-such-stack");
            let args = ["--device", "cpu", "decode"].map(std::ffi::OsStr::new);
            let mut args = args.to_vec();
            args.extend([missing.as_os_str(), "-o".as_ref(), missing.as_os_str()]);
            run_child(exe, &args, scratch, false)?.1
        }
        None => None,
    };
    let mut e2e = f64::INFINITY;
    let mut peak: Option<f64> = None;
    let mut timings = None;
    let mut cpu = None;
    for i in 0..repeat.max(1) {
        let out = scratch.join(format!("out-{format}-{i}").replace(' ', "-"));
        let c0 = super::cpu_time::children_cpu_s();
        let (t, rss) = match &exe {
            Some(exe) => run_child(
                exe,
                &[
                    "--device".as_ref(),
                    "cpu".as_ref(),
                    "decode".as_ref(),
                    dir.as_os_str(),
                    "-o".as_ref(),
                    out.as_os_str(),
                ],
                scratch,
                true,
            )?,
            None => {
                let t = Instant::now();
                let config = crate::decode::DecodeConfig::default();
                crate::decode::run(dir, &out, &config, None)?;
                (t.elapsed().as_secs_f64(), None)
            }
        };
        if t < e2e {
            cpu = exe.as_ref().map(|_| super::cpu_time::children_cpu_s() - c0);
            timings = std::fs::read_to_string(out.join("summary.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
                .and_then(|v| v.get("timings_s").cloned());
        }
        let _ = std::fs::remove_dir_all(&out);
        e2e = e2e.min(t);
        peak = match (peak, rss) {
            (Some(a), Some(b)) => Some(a.max(b)),
            (a, b) => a.or(b),
        };
    }
    Ok(FileStackFigures {
        format: format.into(),
        files_mb: files_mb(dir),
        read_only_s: read_only,
        end_to_end_s: e2e,
        end_to_end_over_read: e2e / read_only,
        end_to_end_cpu_s: cpu,
        end_to_end_cpu_bound_s: cpu.map(|c| c / rayon::current_num_threads() as f64),
        peak_rss_mb: peak,
        base_rss_mb,
        bound_mb: bound as f64 / 1e6,
        end_to_end_timings: timings,
    })
}

/// The table rows of [`FileStackFigures`].
pub fn table(figures: &[FileStackFigures]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    if figures.is_empty() {
        return s;
    }
    let _ = writeln!(
        s,
        "{:<10} {:>9} {:>10} {:>10} {:>9} {:>10} {:>10} {:>9}",
        "files", "MB", "read s", "e2e s", "e2e/read", "peak MB", "bound MB", "base MB"
    );
    let mb = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.0}"));
    for f in figures {
        let _ = writeln!(
            s,
            "{:<10} {:>9.0} {:>10.3} {:>10.3} {:>9.2} {:>10} {:>10.0} {:>9}",
            f.format,
            f.files_mb,
            f.read_only_s,
            f.end_to_end_s,
            f.end_to_end_over_read,
            mb(f.peak_rss_mb),
            f.bound_mb,
            mb(f.base_rss_mb)
        );
        if let Some(t) = &f.end_to_end_timings {
            let g = |k: &str| t.get(k).and_then(|v| v.as_f64()).unwrap_or(f64::NAN);
            let _ = writeln!(
                s,
                "{:<10} phases: read {:.3} s (waited for {:.3} s), kernel {:.3} s, write {:.3} s",
                "",
                g("read_s"),
                g("read_wait_s"),
                g("kernel_s"),
                g("write_s")
            );
        }
        if let (Some(c), Some(b)) = (f.end_to_end_cpu_s, f.end_to_end_cpu_bound_s) {
            let _ = writeln!(
                s,
                "{:<10} CPU time {c:.2} s over {} cores = {b:.3} s; e2e / that bound {:.2}",
                "",
                rayon::current_num_threads(),
                f.end_to_end_s / b
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_gives_end_to_end_against_reading_and_the_cpu_bound() {
        let f = FileStackFigures {
            format: "PNG".into(),
            files_mb: 124.0,
            read_only_s: 0.4,
            end_to_end_s: 1.0,
            end_to_end_over_read: 2.5,
            end_to_end_cpu_s: Some(1.6),
            end_to_end_cpu_bound_s: Some(0.8),
            bound_mb: 427.0,
            ..Default::default()
        };
        let t = table(&[f]);
        assert!(t.contains("2.50"), "{t}");
        assert!(t.contains("CPU time 1.60 s over"), "{t}");
        assert!(t.contains("e2e / that bound 1.25"), "{t}");
    }
}
