//! Input limits: every size read from a header, manifest or parameter is checked here before
//! anything is allocated for it, with overflow-safe arithmetic, against the memory this machine
//! can give; input files are checked to be regular files before they are opened (a FIFO or a
//! device would block a read); every float of a config is checked to be finite.
//!
//! The limits and the peak-memory formulas of each command are in `docs/limits.md`.

use std::path::Path;

use crate::error::{Error, Result};

/// The most pixels one image may have: pixel indices are `u32` in the kernels and their twins.
pub const MAX_PIXELS: u64 = u32::MAX as u64;

/// Memory (bytes) this process may plan to allocate: `GCLS_MEMORY_LIMIT_MB` when set (a
/// positive integer, MiB), else the kernel's `MemAvailable` plus free swap (Linux), else
/// `isize::MAX`.
pub fn available_memory_bytes() -> Result<u64> {
    if let Ok(v) = std::env::var("GCLS_MEMORY_LIMIT_MB") {
        return match v.trim().parse::<u64>() {
            Ok(mb) if mb > 0 => Ok(mb.saturating_mul(1 << 20)),
            _ => Err(Error::param(
                "GCLS_MEMORY_LIMIT_MB",
                format!("'{v}' is not a positive number of MiB"),
            )),
        };
    }
    Ok(meminfo_available().unwrap_or(isize::MAX as u64))
}

#[cfg(target_os = "linux")]
fn meminfo_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        let kib: u64 = line[name.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        Some(kib.saturating_mul(1024))
    };
    Some(field("MemAvailable:")?.saturating_add(field("SwapFree:").unwrap_or(0)))
}

#[cfg(not(target_os = "linux"))]
fn meminfo_available() -> Option<u64> {
    None
}

/// The product of `factors`, or an [`Error::Limits`] naming `field` when it overflows `u64`.
pub fn product(field: &str, factors: &[u64]) -> Result<u64> {
    factors
        .iter()
        .try_fold(1u64, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| {
            Error::limits(
                field,
                format!(
                    "{} overflows 64 bits",
                    factors
                        .iter()
                        .map(|f| f.to_string())
                        .collect::<Vec<_>>()
                        .join(" × ")
                ),
                format!("{} (u64::MAX)", u64::MAX),
            )
        })
}

/// Checks that an image of `width × height` px (named `field`) is not empty
/// ([`Error::Param`]) and has at most [`MAX_PIXELS`] pixels ([`Error::Limits`]); returns the
/// pixel count.
pub fn check_pixels(field: &str, width: u32, height: u32) -> Result<u64> {
    let n = width as u64 * height as u64;
    if n == 0 {
        return Err(Error::param(field, format!("{width}x{height} px is empty")));
    }
    if n > MAX_PIXELS {
        return Err(Error::limits(
            field,
            format!("{width}x{height} px = {n} pixels"),
            format!("the {MAX_PIXELS} gcls indexes (32-bit pixel indices)"),
        ));
    }
    Ok(n)
}

/// Checks that `bytes` (what `what` needs, named by `field`) fit the memory available
/// ([`Error::Limits`] where they do not).
pub fn check_memory(field: &str, what: &str, bytes: u64) -> Result<()> {
    let avail = available_memory_bytes()?;
    if bytes > avail {
        return Err(Error::limits(
            field,
            format!("{what} needs {} of memory", human_bytes(bytes)),
            format!(
                "the {} available (MemAvailable + free swap, or GCLS_MEMORY_LIMIT_MB)",
                human_bytes(avail)
            ),
        ));
    }
    Ok(())
}

/// `bytes` as a short human-readable size (binary units).
pub fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 6] = ["B", "KiB", "MiB", "GiB", "TiB", "PiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} B")
    } else {
        format!("{v:.1} {} ({bytes} bytes)", UNITS[u])
    }
}

/// Refuses anything at `path` but a regular file (after following symlinks), before it is
/// opened: a FIFO, socket or device would block or never end, a directory cannot be read.
/// `what` names the file's role in errors ("frame 3", "scene file"). The file is noted as an
/// input of the command ([`crate::io::note_input`]), which no output may then replace.
pub fn check_regular_file(path: &Path, what: &str) -> Result<()> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_file() {
        crate::io::note_input(path);
        return Ok(());
    }
    let kind = crate::io::file_kind(&meta);
    Err(Error::io(
        path,
        std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{what} is a {kind}, not a regular file"),
        ),
    ))
}

/// Reads a whole regular file (refusing FIFOs, devices and directories first).
pub fn read_regular(path: &Path, what: &str) -> Result<Vec<u8>> {
    check_regular_file(path, what)?;
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Reads a whole regular file as UTF-8 text; invalid UTF-8 is an error naming `what` and the
/// byte offset.
pub fn read_regular_text(path: &Path, what: &str) -> Result<String> {
    let bytes = read_regular(path, what)?;
    String::from_utf8(bytes).map_err(|e| Error::Manifest {
        path: path.to_path_buf(),
        message: format!(
            "{what} is not UTF-8 text (invalid byte at offset {}); is this the right file?",
            e.utf8_error().valid_up_to()
        ),
    })
}

/// Largest config file [`read_config_text`] reads (bytes): a config is a few kB, a file of
/// more than 16 MiB is not one (and would be read whole before the parser could say so).
pub const MAX_CONFIG_BYTES: u64 = 16 << 20;

/// Reads a config file as UTF-8 text ([`read_regular_text`]), refusing one over
/// [`MAX_CONFIG_BYTES`] with an error naming the file, its size and the limit. The read
/// itself is bounded too, should the file grow after the check.
pub fn read_config_text(path: &Path, what: &str) -> Result<String> {
    use std::io::Read;
    check_regular_file(path, what)?;
    // An I/O error on the file, not `Error::Limits`: the file is the wrong one, and the Python
    // package raises `OSError` for files.
    let too_large = |len: u64| {
        Error::io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "{what} is {}, more than the {} a config file may have; is this the right file?",
                    human_bytes(len),
                    human_bytes(MAX_CONFIG_BYTES)
                ),
            ),
        )
    };
    let len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    if len > MAX_CONFIG_BYTES {
        return Err(too_large(len));
    }
    let mut bytes = Vec::with_capacity(len as usize);
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_end(&mut bytes))
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(too_large(bytes.len() as u64));
    }
    String::from_utf8(bytes).map_err(|e| Error::Manifest {
        path: path.to_path_buf(),
        message: format!(
            "{what} is not UTF-8 text (invalid byte at offset {}); is this the right file?",
            e.utf8_error().valid_up_to()
        ),
    })
}

/// The dotted path (`rig.camera.pose.eye_mm[0]`) of the first non-finite float in `value`.
pub fn first_non_finite(value: &toml::Value) -> Option<(String, f64)> {
    fn walk(v: &toml::Value, path: &mut String) -> Option<(String, f64)> {
        match v {
            toml::Value::Float(f) if !f.is_finite() => Some((path.clone(), *f)),
            toml::Value::Array(a) => a.iter().enumerate().find_map(|(i, x)| {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                let r = walk(x, path);
                path.truncate(len);
                r
            }),
            toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
                let r = walk(x, path);
                path.truncate(len);
                r
            }),
            _ => None,
        }
    }
    walk(value, &mut String::new())
}

/// Refuses a non-finite float anywhere in a config value, naming its field.
pub fn check_finite_toml(value: &toml::Value, file: &Path) -> Result<()> {
    match first_non_finite(value) {
        None => Ok(()),
        Some((field, v)) => Err(Error::Manifest {
            path: file.to_path_buf(),
            message: format!("{field} = {v}: every number must be finite"),
        }),
    }
}

/// Refuses a zero where a positive count of px is needed, naming the flag or field.
pub fn check_positive_px(field: &str, v: u32) -> Result<()> {
    if v == 0 {
        return Err(Error::param(field, "must be at least 1 px"));
    }
    Ok(())
}

/// Refuses a non-finite or out-of-range CLI or config number `v` of `field`.
pub fn check_f64(field: &str, v: f64, min: f64, max: f64) -> Result<()> {
    if !v.is_finite() || v < min || v > max {
        return Err(Error::param(
            field,
            format!("{v} is not a finite number within {min}..={max}"),
        ));
    }
    Ok(())
}

/// Refuses a count `v` of `field` (a CLI flag or config key) outside `min..=max`, naming the
/// field, the value and the bounds. Counts that drive allocations or run time (samples, scans,
/// planes, views, repeats) are checked with this before anything is allocated for them.
pub fn check_count(field: &str, v: u64, min: u64, max: u64) -> Result<()> {
    if v < min || v > max {
        return Err(Error::param(
            field,
            format!("{v} is not within the bounds {min}..={max}"),
        ));
    }
    Ok(())
}

/// Checks that `count` items of `bytes_each` bytes (what `what` needs, named by `field`) fit
/// the memory available ([`check_memory`]), with overflow-checked arithmetic.
pub fn check_items_memory(field: &str, what: &str, count: u64, bytes_each: u64) -> Result<()> {
    check_memory(field, what, product(field, &[count, bytes_each])?)
}

/// The longest line of a parser's message gcls echoes (chars): a config line holding a
/// megabyte string is cut, not printed whole.
pub const MAX_ECHOED_LINE_CHARS: usize = 200;

/// `text` with every line longer than [`MAX_ECHOED_LINE_CHARS`] shortened: each word (a run
/// without spaces) in it longer than 80 characters keeps its first 40 and last 20, saying how
/// much was left out (a flag's name around its echoed value stays).
pub fn cut_long_lines(text: &str) -> String {
    fn cut(s: &str, head: usize, tail: usize) -> String {
        let n = s.chars().count();
        if n <= head + tail + 20 {
            return s.to_string();
        }
        let h: String = s.chars().take(head).collect();
        let t: String = s.chars().skip(n - tail).collect();
        format!("{h}…({} characters left out)…{t}", n - head - tail)
    }
    text.lines()
        .map(|line| {
            if line.chars().count() <= MAX_ECHOED_LINE_CHARS {
                return line.to_string();
            }
            let words: Vec<String> = line.split(' ').map(|w| cut(w, 40, 20)).collect();
            words.join(" ")
        })
        .collect::<Vec<_>>()
        .join("\n")
}
