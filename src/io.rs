//! Outputs that never exist half-written and never destroy anything gcls did not write.
//!
//! - Every file is written under a temporary name beside its target and renamed into place
//!   ([`write_atomic`]); output directories are assembled under a temporary name and renamed
//!   whole ([`OutputDir`]); sets of single files commit together ([`OutputFiles`]).
//! - Temporary names are `.<name>.gcls<pid>-<start>.<random>.partial` (the name cut so that the
//!   whole stays within NAME_MAX): a later run removes those whose process is gone.
//! - A committed directory carries a [`MARKER`] listing its id and the files gcls wrote (with
//!   their sizes); a directory is replaced only when it holds exactly those files.
//! - A directory is replaced by exchanging it with the new one in one step (`renameat2`
//!   `RENAME_EXCHANGE`), so the old or the new output exists at every instant; the old one is
//!   then deleted.
//! - With [`guard_inputs`] on (the CLI), readers note their inputs ([`note_input`]) and an output
//!   that is, contains or lies inside an input is refused, after resolving symlinks.
//! - Renames into place happen under [`crate::interrupt::commit_lock`]; see
//!   [`crate::interrupt`] for what a signal does.
//!
//! - Temporary working data (benchmarks) lives in a [`Scratch`] directory, removed on any exit
//!   and by the next run after a kill; outputs inside it do not pass the commit point.
//! - Files an environment variable names go through the same checks ([`write_env_file`]).
//!
//! Also the image and array writers gcls uses. `docs/outputs.md` describes all of this for users.

use std::ffi::OsStr;
use std::fs;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};

use crate::error::{Error, Result};
use crate::interrupt;

/// The file that marks a directory as a gcls output, which a later run may replace: JSON with
/// `format` = `"gcls-output"`, `version`, a unique `id` and `files` (every file gcls wrote, path
/// relative to the directory and size in bytes).
pub const MARKER: &str = ".gcls-output";
/// Format version of [`MARKER`].
pub const MARKER_VERSION: u32 = 1;

/// The longest part of a target's name kept in its temporary names (bytes), so that
/// `.<name>.gcls<pid>-<start>.<random>.old.partial` stays within NAME_MAX (255 bytes).
const MAX_SHORT_NAME: usize = 180;

/// A path as printed in messages: control characters escaped (`\n`, `\u{1b}`), so that a file
/// name cannot move the cursor or rewrite the terminal.
pub fn shown(path: &Path) -> String {
    escape_controls(&path.to_string_lossy())
}

/// The most characters of a message or value shown whole by [`escape_controls`]; a longer one
/// keeps its first and last [`SHOWN_KEEP_CHARS`] characters and says how many were left out.
pub const MAX_SHOWN_CHARS: usize = 2048;
/// The characters kept at each end of a text cut by [`escape_controls`].
pub const SHOWN_KEEP_CHARS: usize = 512;

/// `text` with every control character escaped (see [`shown`]), and cut to its first and last
/// [`SHOWN_KEEP_CHARS`] characters when longer than [`MAX_SHOWN_CHARS`] (a 10-MB value a user
/// gave is not echoed whole).
pub fn escape_controls(text: &str) -> String {
    let escape = |part: &str, out: &mut String| {
        for c in part.chars() {
            if c.is_control() {
                out.extend(c.escape_default());
            } else {
                out.push(c);
            }
        }
    };
    let mut out = String::with_capacity(text.len().min(4 * MAX_SHOWN_CHARS));
    let count = text.chars().count();
    if count <= MAX_SHOWN_CHARS {
        escape(text, &mut out);
        return out;
    }
    let head_end = text
        .char_indices()
        .nth(SHOWN_KEEP_CHARS)
        .map_or(text.len(), |(i, _)| i);
    let tail_start = text
        .char_indices()
        .nth(count - SHOWN_KEEP_CHARS)
        .map_or(text.len(), |(i, _)| i);
    escape(&text[..head_end], &mut out);
    out.push_str(&format!(
        " [... {} characters left out ...] ",
        count - 2 * SHOWN_KEEP_CHARS
    ));
    escape(&text[tail_start..], &mut out);
    out
}

/// What an existing path that is not a regular file or directory is, for messages: "FIFO
/// (named pipe)", "character device", "symlink loop (or a chain of more than 40 symlinks)"...
/// `meta` comes from `symlink_metadata` of a path already resolved with [`resolve`], so a
/// symlink there is one that does not end.
fn what_it_is(meta: &fs::Metadata) -> &'static str {
    if meta.file_type().is_symlink() {
        "symlink loop (or a chain of more than 40 symlinks)"
    } else if meta.is_file() {
        "file"
    } else {
        file_kind(meta)
    }
}

pub use crate::error::explain_os_error;

/// What a path that is not a regular file is: "FIFO (named pipe)", "socket", "directory"...
pub(crate) fn file_kind(meta: &std::fs::Metadata) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        let t = meta.file_type();
        if t.is_fifo() {
            return "FIFO (named pipe)";
        }
        if t.is_socket() {
            return "socket";
        }
        if t.is_block_device() {
            return "block device";
        }
        if t.is_char_device() {
            return "character device";
        }
    }
    if meta.is_dir() {
        "directory"
    } else {
        "special file"
    }
}

// ---- temporary names ---------------------------------------------------------------------

/// This process's start time (clock ticks since boot, `/proc/<pid>/stat` field 22), which tells
/// a live owner from a later process that got the same pid; 0 where unknown.
fn start_time_of(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

fn process_tag() -> &'static str {
    static TAG: OnceLock<String> = OnceLock::new();
    TAG.get_or_init(|| {
        let pid = std::process::id();
        format!("gcls{pid}-{}", start_time_of(pid).unwrap_or(0))
    })
}

fn short_name(target: &Path) -> String {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let mut end = name.len().min(MAX_SHORT_NAME);
    while !name.is_char_boundary(end) {
        end -= 1;
    }
    name[..end].to_string()
}

fn temp_prefix(target: &Path) -> String {
    format!(".{}.{}.", short_name(target), process_tag())
}

/// A temporary name's parts: (short name, pid, start time, is an old output set aside).
fn parse_partial(name: &OsStr) -> Option<(String, u32, u64, bool)> {
    let name = name.to_str()?;
    let s = name.strip_prefix('.')?.strip_suffix(".partial")?;
    let (s, old) = match s.strip_suffix(".old") {
        Some(s) => (s, true),
        None => (s, false),
    };
    let (head, _random) = s.rsplit_once('.')?;
    let (short, tag) = head.rsplit_once('.')?;
    let (pid, start) = tag.strip_prefix("gcls")?.split_once('-')?;
    Some((
        short.to_string(),
        pid.parse().ok()?,
        start.parse().ok()?,
        old,
    ))
}

/// Whether process `pid`, started at `start`, still runs.
fn process_alive(pid: u32, start: u64) -> bool {
    if pid == 0 || pid > i32::MAX as u32 {
        return false;
    }
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let exists = unsafe { libc::kill(pid as libc::pid_t, 0) } == 0
        || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
    if !exists {
        return false;
    }
    match (start, start_time_of(pid)) {
        (0, _) | (_, None) => true,
        (s, Some(now)) => s == now,
    }
}

fn remove_any(path: &Path) -> std::io::Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => fs::remove_dir_all(path),
        Ok(_) => fs::remove_file(path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

/// Removes the temporary outputs in `dir` whose owning process is gone (killed, crashed); an
/// old output that such a process had set aside, and whose place is empty, is put back.
/// Returns what it removed or restored.
pub fn clean_stale_partials(dir: &Path) -> Vec<PathBuf> {
    let mut done = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else {
        return done;
    };
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some((short, pid, start, old)) = parse_partial(&name) else {
            continue;
        };
        if process_alive(pid, start) {
            continue;
        }
        let path = entry.path();
        let home = dir.join(&short);
        if old && short.len() < MAX_SHORT_NAME && fs::symlink_metadata(&home).is_err() {
            if fs::rename(&path, &home).is_ok() {
                done.push(home);
            }
            continue;
        }
        if remove_any(&path).is_ok() {
            done.push(path);
        }
    }
    done
}

/// Removes every temporary output of this process in `dir` (on a signal).
/// Registers a temporary output with the signal cleanup (which then also sweeps its
/// directory with [`remove_own_partials`]).
fn register_temporary(path: &Path) {
    interrupt::set_partials_cleanup(remove_own_partials);
    interrupt::register(path);
}

pub(crate) fn remove_own_partials(dir: &Path) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let tag = process_tag();
    for entry in entries.flatten() {
        let name = entry.file_name();
        if parse_partial(&name).is_some() && name.to_string_lossy().contains(&format!(".{tag}.")) {
            let _ = remove_any(&entry.path());
        }
    }
}

/// Pids of other live gcls processes writing `target` now.
fn live_writers(target: &Path) -> Vec<u32> {
    let short = short_name(target);
    let Some(dir) = target.parent() else {
        return Vec::new();
    };
    let Ok(entries) = fs::read_dir(dir) else {
        return Vec::new();
    };
    let me = std::process::id();
    let mut pids: Vec<u32> = entries
        .flatten()
        .filter_map(|e| parse_partial(&e.file_name()))
        .filter(|(s, pid, start, old)| {
            !old && *s == short && *pid != me && process_alive(*pid, *start)
        })
        .map(|(_, pid, _, _)| pid)
        .collect();
    pids.sort_unstable();
    pids.dedup();
    pids
}

// ---- paths and inputs ----------------------------------------------------------------------

/// `path` made absolute with every symlink resolved, also where its last components do not
/// exist yet (a dangling symlink resolves to where it points).
pub fn resolve(path: &Path) -> PathBuf {
    let mut p = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(path)
    };
    for _ in 0..40 {
        match fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => match fs::read_link(&p) {
                Ok(link) if link.is_absolute() => p = link,
                Ok(link) => p = p.parent().map(|d| d.join(&link)).unwrap_or(link),
                Err(_) => return p,
            },
            Ok(_) => return fs::canonicalize(&p).unwrap_or(p),
            Err(_) => {
                return match (p.parent(), p.file_name()) {
                    (Some(parent), Some(name)) if parent != p => resolve(parent).join(name),
                    // `missing/..`: nothing under `missing` exists to resolve, so `..` cancels
                    // it lexically.
                    (Some(parent), None) if p.ends_with("..") => {
                        resolve(parent.parent().unwrap_or(Path::new("/")))
                    }
                    _ => p,
                };
            }
        }
    }
    p
}

static GUARD_INPUTS: AtomicBool = AtomicBool::new(false);
static INPUTS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Turns on the input guard for this process (the CLI does): from now on every input noted
/// with [`note_input`] is protected from being written over by an output.
pub fn guard_inputs() {
    GUARD_INPUTS.store(true, Ordering::SeqCst);
}

/// Notes that this command reads `path` (a stack, config, calibration, mesh, point cloud...).
/// Outputs that are, contain or lie inside it are then refused (with [`guard_inputs`] on).
pub fn note_input(path: &Path) {
    if GUARD_INPUTS.load(Ordering::SeqCst) {
        let p = resolve(path);
        let mut list = INPUTS.lock().unwrap_or_else(|e| e.into_inner());
        if !list.contains(&p) {
            list.push(p);
        }
    }
}

/// Whether `path` lies inside a temporary output of this process (an output nested in another).
fn inside_own_partial(path: &Path) -> bool {
    interrupt::registered().iter().any(|d| path.starts_with(d))
}

/// Refuses an output `target` (resolved; `shown_as` as the user gave it) that is, contains or
/// lies inside a noted input.
fn check_not_input(target: &Path, shown_as: &Path) -> Result<()> {
    if inside_own_partial(target) {
        return Ok(());
    }
    let mut inputs = INPUTS.lock().unwrap_or_else(|e| e.into_inner()).clone();
    // The input the target is, before one it contains or lies inside.
    inputs.sort_by_key(|i| i.as_path() != target);
    for input in inputs.iter().filter(|i| !inside_own_partial(i)) {
        let relation = if target == input {
            "is"
        } else if input.starts_with(target) {
            "contains"
        } else if target.starts_with(input) {
            "lies inside"
        } else {
            continue;
        };
        return Err(Error::param(
            "output",
            format!(
                "{} {relation} the input {} of this command; gcls never writes over its inputs: choose another output",
                shown(shown_as),
                shown(input)
            ),
        ));
    }
    Ok(())
}

// ---- renames -------------------------------------------------------------------------------

#[cfg(target_os = "linux")]
fn rename2(from: &Path, to: &Path, flags: libc::c_uint) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let a = std::ffi::CString::new(from.as_os_str().as_bytes())?;
    let b = std::ffi::CString::new(to.as_os_str().as_bytes())?;
    // SAFETY: both are NUL-terminated paths that live across the call.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            flags,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

fn unsupported(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP)
    )
}

/// Renames `from` to `to`, failing with `AlreadyExists` when `to` exists.
fn rename_noreplace(from: &Path, to: &Path) -> std::io::Result<()> {
    #[cfg(target_os = "linux")]
    match rename2(from, to, libc::RENAME_NOREPLACE) {
        Err(e) if unsupported(&e) => {}
        r => return r,
    }
    if fs::symlink_metadata(to).is_ok() {
        return Err(std::io::ErrorKind::AlreadyExists.into());
    }
    fs::rename(from, to)
}

/// Puts directory `new` in the place of directory `old` (both exist); returns where the old
/// directory now is. Atomic where the file system can exchange two names; elsewhere the old
/// one is renamed aside first (a crash in between leaves it there, and a later run puts it
/// back, see [`clean_stale_partials`]).
fn replace_dir(new: &Path, old: &Path) -> std::io::Result<PathBuf> {
    #[cfg(target_os = "linux")]
    match rename2(new, old, libc::RENAME_EXCHANGE) {
        Ok(()) => return Ok(new.to_path_buf()),
        Err(e) if unsupported(&e) => {}
        Err(e) => return Err(e),
    }
    let aside = aside_name(old);
    fs::rename(old, &aside)?;
    if let Err(e) = fs::rename(new, old) {
        let _ = fs::rename(&aside, old);
        return Err(e);
    }
    Ok(aside)
}

fn aside_name(target: &Path) -> PathBuf {
    let parent = target.parent().unwrap_or(Path::new("."));
    let random: String = std::iter::repeat_with(fastrand::alphanumeric)
        .take(6)
        .collect();
    parent.join(format!("{}{random}.old.partial", temp_prefix(target)))
}

// ---- ownership -----------------------------------------------------------------------------

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Marker {
    format: String,
    version: u32,
    id: String,
    gcls_version: String,
    created_unix_s: u64,
    files: Vec<MarkedFile>,
}

#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MarkedFile {
    path: String,
    bytes: u64,
}

enum Entry {
    File(u64),
    Dir,
    Other,
}

/// Every entry under `dir` (not following symlinks), as paths relative to it with `/`.
fn walk(dir: &Path) -> std::io::Result<Vec<(String, Entry)>> {
    let mut out = Vec::new();
    let mut stack = vec![(dir.to_path_buf(), String::new())];
    while let Some((d, rel)) = stack.pop() {
        for entry in fs::read_dir(&d)? {
            let entry = entry?;
            let name = entry.file_name().to_string_lossy().into_owned();
            let r = if rel.is_empty() {
                name
            } else {
                format!("{rel}/{name}")
            };
            let ft = entry.file_type()?;
            if ft.is_dir() {
                stack.push((entry.path(), r.clone()));
                out.push((r, Entry::Dir));
            } else if ft.is_file() {
                out.push((r, Entry::File(entry.metadata()?.len())));
            } else {
                out.push((r, Entry::Other));
            }
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// Checks that the existing directory `dir` may be replaced: empty, or holding exactly the files
/// its marker lists (same sizes). Returns the marker's id (None when empty).
fn check_owned(dir: &Path, shown_as: &Path) -> Result<Option<String>> {
    let entries = walk(dir).map_err(|e| Error::io(dir, e))?;
    if entries.is_empty() {
        return Ok(None);
    }
    let refuse = |why: String| {
        Err(Error::param(
            "output",
            format!(
                "{} {why}; gcls replaces only directories it wrote itself: choose another output, or move the directory away yourself",
                shown(shown_as)
            ),
        ))
    };
    let marker_path = dir.join(MARKER);
    let marker = match fs::symlink_metadata(&marker_path) {
        Ok(m) if m.is_file() => fs::read(&marker_path).map_err(|e| Error::io(&marker_path, e))?,
        Ok(_) => return refuse(format!("has a {MARKER} that is not a plain file")),
        Err(_) => return refuse(format!("exists, is not empty and has no {MARKER} marker")),
    };
    let marker: Marker = match serde_json::from_slice(&marker) {
        Ok(m) => m,
        Err(e) => {
            return refuse(format!(
                "has a {MARKER} marker that is not one this gcls writes ({e}; a marker lists the files gcls wrote)"
            ))
        }
    };
    if marker.format != "gcls-output" || marker.version != MARKER_VERSION {
        return refuse(format!(
            "has a {MARKER} marker of format {:?} version {}, expected \"gcls-output\" version {MARKER_VERSION}",
            marker.format, marker.version
        ));
    }
    let listed: std::collections::BTreeMap<&str, u64> = marker
        .files
        .iter()
        .map(|f| (f.path.as_str(), f.bytes))
        .collect();
    let mut foreign = Vec::new();
    let mut changed = Vec::new();
    for (rel, kind) in &entries {
        match kind {
            Entry::Dir => {}
            Entry::File(_) if rel == MARKER => {}
            Entry::File(n) => match listed.get(rel.as_str()) {
                Some(b) if b == n => {}
                Some(b) => changed.push(format!("{rel} ({n} bytes, gcls wrote {b})")),
                None => foreign.push(rel.clone()),
            },
            Entry::Other => foreign.push(rel.clone()),
        }
    }
    let list = |v: &[String]| {
        let mut s: Vec<String> = v.iter().take(10).map(|r| escape_controls(r)).collect();
        if v.len() > 10 {
            s.push(format!("and {} more", v.len() - 10));
        }
        s.join(", ")
    };
    if !foreign.is_empty() {
        return refuse(format!(
            "holds {} file(s) gcls did not write: {}",
            foreign.len(),
            list(&foreign)
        ));
    }
    if !changed.is_empty() {
        return refuse(format!(
            "holds {} file(s) changed since gcls wrote them: {}",
            changed.len(),
            list(&changed)
        ));
    }
    Ok(Some(marker.id))
}

fn write_marker(dir: &Path, id: &str) -> Result<()> {
    let files = walk(dir)
        .map_err(|e| Error::io(dir, e))?
        .into_iter()
        .filter_map(|(path, kind)| match kind {
            Entry::File(bytes) if path != MARKER => Some(MarkedFile { path, bytes }),
            _ => None,
        })
        .collect();
    let marker = Marker {
        format: "gcls-output".into(),
        version: MARKER_VERSION,
        id: id.to_string(),
        gcls_version: env!("CARGO_PKG_VERSION").into(),
        created_unix_s: std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0),
        files,
    };
    let path = dir.join(MARKER);
    let mut text = serde_json::to_vec_pretty(&marker).map_err(|e| Error::io(&path, e.into()))?;
    text.push(b'\n');
    fs::write(&path, text).map_err(|e| Error::io(&path, e))
}

fn unique_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let random: String = std::iter::repeat_with(fastrand::alphanumeric)
        .take(12)
        .collect();
    format!("{nanos:x}-{}-{random}", std::process::id())
}

// ---- single files --------------------------------------------------------------------------

/// `mode` less the umask, as a plain `create` would give (temporary files are 0600 otherwise,
/// and would stay so once renamed into place).
fn default_mode(mode: u32) -> fs::Permissions {
    use std::os::unix::fs::PermissionsExt;
    fs::Permissions::from_mode(mode)
}

/// A temporary file that is removed unless persisted, and removed by a signal too.
struct TempFile {
    path: Option<PathBuf>,
}

impl TempFile {
    fn create(target: &Path) -> Result<(TempFile, fs::File)> {
        interrupt::check()?;
        let dir = target
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let tmp = tempfile::Builder::new()
            .prefix(&temp_prefix(target))
            .suffix(".partial")
            .rand_bytes(6)
            .permissions(default_mode(0o666))
            .tempfile_in(dir)
            .map_err(|e| Error::io(target, e))?;
        let (file, path) = tmp.keep().map_err(|e| Error::io(target, e.error))?;
        register_temporary(&path);
        Ok((TempFile { path: Some(path) }, file))
    }

    /// Renames the file to `target` (replacing a file there).
    fn persist(mut self, target: &Path) -> Result<()> {
        let path = self.path.take().expect("persisted twice");
        match fs::rename(&path, target) {
            Ok(()) => {
                interrupt::unregister(&path);
                Ok(())
            }
            Err(e) => {
                let _ = fs::remove_file(&path);
                interrupt::unregister(&path);
                Err(Error::io(target, e))
            }
        }
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = fs::remove_file(&p);
            interrupt::unregister(&p);
        }
    }
}

/// Writes `path` through `fill`, atomically: a temporary sibling is written, flushed and renamed.
/// Meant for files inside an [`OutputDir`] being assembled; a command's own top-level files go
/// through [`OutputFiles`], which also checks ownership and commits them together.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut BufWriter<fs::File>) -> Result<()>,
) -> Result<()> {
    let written = (|| {
        let (tmp, file) = TempFile::create(path)?;
        let mut writer = BufWriter::new(file);
        fill(&mut writer)?;
        writer.flush().map_err(|e| Error::io(path, e))?;
        drop(writer);
        let _guard = interrupt::commit_lock()?;
        tmp.persist(path)
    })();
    written.map_err(as_recorded)
}

/// An I/O error on a file inside an output directory being assembled names the file where it
/// would have been once committed ([`recorded_path`]), not its temporary `.partial` place.
fn as_recorded(e: Error) -> Error {
    match e {
        Error::Io { path, source } => Error::Io {
            path: PathBuf::from(recorded_path(&path)),
            source,
        },
        e => e,
    }
}

/// What an existing file must look like for [`OutputFiles`] to replace it: something gcls wrote.
#[derive(Clone, Copy, Debug)]
pub enum FileKind {
    /// A binary file that starts with these bytes (a `.gcal` file: `GCLSCAL`).
    Magic(&'static [u8]),
    /// A JSON object that shares at least half of its top-level keys with the new one.
    Json,
    /// A text file whose first line is the new one's first line (only for a first line that
    /// holds no figure, time or date; else [`FileKind::Header`]).
    Text,
    /// A text report that starts with this stable header (the part of its first line that
    /// holds no figure, timing or date), as the new one does.
    Header(&'static str),
    /// A file holding one non-negative decimal integer and a newline (the peak memory file
    /// [`crate::mem::PEAK_RSS_FILE_ENV`] names).
    Integer,
    /// Any file: the user asked to replace it (`--force`).
    Forced,
}

impl FileKind {
    fn owns(self, old: &[u8], new: &[u8]) -> bool {
        match self {
            FileKind::Magic(m) => old.starts_with(m),
            FileKind::Json => {
                let keys = |b: &[u8]| -> Option<Vec<String>> {
                    match serde_json::from_slice::<serde_json::Value>(b).ok()? {
                        serde_json::Value::Object(m) => Some(m.keys().cloned().collect()),
                        _ => None,
                    }
                };
                match (keys(old), keys(new)) {
                    (Some(o), Some(n)) if !n.is_empty() => {
                        2 * n.iter().filter(|k| o.contains(k)).count() >= n.len()
                    }
                    _ => false,
                }
            }
            FileKind::Text => {
                let first = |b: &[u8]| b.split(|&c| c == b'\n').next().map(<[u8]>::to_vec);
                !new.is_empty() && first(old) == first(new)
            }
            FileKind::Header(h) => old.starts_with(h.as_bytes()) && new.starts_with(h.as_bytes()),
            FileKind::Integer => {
                let digits = old.strip_suffix(b"\n").unwrap_or(old);
                !digits.is_empty() && digits.len() <= 20 && digits.iter().all(u8::is_ascii_digit)
            }
            FileKind::Forced => true,
        }
    }

    fn describe(self) -> &'static str {
        match self {
            FileKind::Magic(_) => "a file of this kind gcls wrote (its magic bytes differ)",
            FileKind::Json => "a JSON report of this kind gcls wrote",
            FileKind::Text => "a report of this kind gcls wrote",
            FileKind::Header(_) => "a report of this kind gcls wrote (its first line differs)",
            FileKind::Integer => "a peak memory figure gcls wrote (one decimal number)",
            FileKind::Forced => "any file",
        }
    }
}

/// Checks, before any work, that `path` may become a top-level output file of `kind`: not a
/// directory or other non-file, not an input of the command, and, if it exists, something gcls
/// wrote (for [`FileKind::Json`]: a JSON object; the key comparison waits for the content).
pub fn precheck_file(path: &Path, kind: FileKind) -> Result<()> {
    check_file_target(path, kind, None).map(|_| ())
}

/// The checks of [`precheck_file`] and [`OutputFiles::add`]; returns the resolved target.
fn check_file_target(path: &Path, kind: FileKind, new: Option<&[u8]>) -> Result<PathBuf> {
    let target = resolve(path);
    check_not_input(&target, path)?;
    match fs::symlink_metadata(&target) {
        Ok(m) if m.is_dir() => Err(Error::param(
            "output",
            format!("{} is a directory, expected a file", shown(path)),
        )),
        Ok(m) if !m.is_file() => Err(Error::param(
            "output",
            format!(
                "{} is a {}, not a regular file; gcls writes its output files only as regular files: choose another path",
                shown(path),
                what_it_is(&m)
            ),
        )),
        Ok(_) => {
            let mut head = Vec::new();
            use std::io::Read;
            fs::File::open(&target)
                .and_then(|f| f.take(64 << 20).read_to_end(&mut head))
                .map_err(|e| Error::io(path, e))?;
            let owned = match (kind, new) {
                (_, Some(new)) => kind.owns(&head, new),
                (FileKind::Json, None) => matches!(
                    serde_json::from_slice::<serde_json::Value>(&head),
                    Ok(serde_json::Value::Object(_))
                ),
                (FileKind::Text, None) => std::str::from_utf8(&head).is_ok(),
                (FileKind::Header(h), None) => kind.owns(&head, h.as_bytes()),
                (_, None) => kind.owns(&head, &[]),
            };
            if owned {
                Ok(target)
            } else {
                Err(Error::param(
                    "output",
                    format!(
                        "{} exists and is not {}; gcls does not overwrite files it did not write: choose another path, or remove it yourself",
                        shown(path),
                        kind.describe()
                    ),
                ))
            }
        }
        Err(_) => Ok(target),
    }
}

struct PendingFile {
    target: PathBuf,
    tmp: TempFile,
}

/// A command's top-level output files (a `.gcal` and its `.json` summary, a report and its
/// table), committed together: either all replace their targets or none does.
#[derive(Default)]
pub struct OutputFiles {
    files: Vec<PendingFile>,
}

impl OutputFiles {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// Writes `bytes` to a temporary file beside `path`, to become `path` at [`Self::commit`].
    /// Refuses a `path` that is a directory, is or lies inside an input of the command, or is
    /// an existing file that does not look like `kind` (gcls did not write it).
    pub fn add(&mut self, path: &Path, kind: FileKind, bytes: &[u8]) -> Result<()> {
        let target = check_file_target(path, kind, Some(bytes))?;
        if self.files.iter().any(|f| f.target == target) {
            return Err(Error::param(
                "output",
                format!("{} is named twice among the outputs", shown(path)),
            ));
        }
        if let Some(parent) = target.parent() {
            fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
            clean_stale_partials(parent);
        }
        let (tmp, mut file) = TempFile::create(&target)?;
        file.write_all(bytes)
            .and_then(|()| file.flush())
            .map_err(|e| Error::io(path, e))?;
        self.files.push(PendingFile { target, tmp });
        Ok(())
    }

    /// Renames every file into place. A file replaced is first linked aside, so that a failure
    /// halfway puts every earlier target back as it was.
    pub fn commit(self) -> Result<()> {
        let nested = self.files.iter().all(|f| inside_own_partial(&f.target));
        let guard = interrupt::commit_lock()?;
        let mut done: Vec<(PathBuf, Option<PathBuf>)> = Vec::new();
        let mut result = Ok(());
        for f in self.files {
            let aside = if f.target.is_file() {
                let a = aside_name(&f.target);
                fs::hard_link(&f.target, &a).ok().map(|()| a)
            } else {
                None
            };
            let target = f.target.clone();
            match f.tmp.persist(&target) {
                Ok(()) => done.push((target, aside)),
                Err(e) => {
                    if let Some(a) = aside {
                        let _ = fs::remove_file(a);
                    }
                    result = Err(e);
                    break;
                }
            }
        }
        if result.is_err() {
            for (target, aside) in done.iter().rev() {
                match aside {
                    Some(a) => {
                        let _ = fs::rename(a, target);
                    }
                    None => {
                        let _ = fs::remove_file(target);
                    }
                }
            }
            return result;
        }
        if !nested {
            interrupt::mark_committed();
        }
        drop(guard);
        for (_, aside) in done {
            if let Some(a) = aside {
                let _ = fs::remove_file(a);
            }
        }
        Ok(())
    }
}

// ---- directories ---------------------------------------------------------------------------

/// An output directory assembled under a temporary name; [`OutputDir::commit`] puts it in the
/// place of its target (replacing an earlier gcls output there). Dropped without commit, or
/// stopped by a signal, it is removed.
pub struct OutputDir {
    target: PathBuf,
    shown_as: PathBuf,
    tmp: Option<PathBuf>,
    /// The marker id of the output that was at the target when this one started.
    seen: Option<String>,
    id: String,
}

impl OutputDir {
    /// Starts assembling `target` (a symlink is followed). Refuses a target that is a file,
    /// that is, contains or lies inside an input of the command, a non-empty directory that
    /// holds anything gcls did not write (named in the error), or one that another live gcls
    /// process is writing. Removes stale temporary outputs beside it.
    pub fn create(target: &Path) -> Result<Self> {
        interrupt::check()?;
        let shown_as = target.to_path_buf();
        let target = resolve(target);
        check_not_input(&target, &shown_as)?;
        let seen = check_dir_target(&target, &shown_as)?;
        let parent = target.parent().unwrap_or(Path::new("/")).to_path_buf();
        fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
        clean_stale_partials(&parent);
        let others = live_writers(&target);
        if !others.is_empty() {
            return Err(Error::param(
                "output",
                format!(
                    "another gcls process (pid {}) is writing {} now; wait for it to finish or choose another output",
                    others.iter().map(u32::to_string).collect::<Vec<_>>().join(", "),
                    shown(&shown_as)
                ),
            ));
        }
        let tmp = tempfile::Builder::new()
            .prefix(&temp_prefix(&target))
            .suffix(".partial")
            .rand_bytes(6)
            .permissions(default_mode(0o777))
            .tempdir_in(&parent)
            .map_err(|e| Error::io(&parent, e))?
            .keep();
        register_temporary(&tmp);
        assembling().push((tmp.clone(), shown_as.clone()));
        Ok(OutputDir {
            target,
            shown_as,
            tmp: Some(tmp),
            seen,
            id: unique_id(),
        })
    }

    /// The path of `name` inside the directory being assembled.
    pub fn path(&self, name: &str) -> PathBuf {
        self.tmp.as_ref().expect("committed").join(name)
    }

    /// Creates the subdirectory `name` (`a/b` allowed) inside the directory being assembled;
    /// never re-creates the assembled directory itself (a signal may have removed it).
    pub fn subdir(&self, name: &str) -> Result<PathBuf> {
        let mut p = self.tmp.clone().expect("committed");
        for part in Path::new(name).components() {
            p.push(part);
            match fs::create_dir(&p) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && p.is_dir() => {}
                Err(e) => return Err(Error::io(&p, e)),
            }
        }
        Ok(p)
    }

    /// Writes the marker and puts the assembled directory in the place of the target; this is
    /// the command's commit point (unless the target lies in another output being assembled).
    /// On failure the assembled directory is removed and the target left as it was.
    pub fn commit(mut self) -> Result<PathBuf> {
        let tmp = self.tmp.take().expect("committed twice");
        forget_assembling(&tmp);
        let result = self.commit_from(&tmp);
        if result.is_err() {
            let _ = fs::remove_dir_all(&tmp);
            interrupt::unregister(&tmp);
        }
        result.map(|()| self.shown_as.clone())
    }

    fn commit_from(&self, tmp: &Path) -> Result<()> {
        check_not_input(&self.target, &self.shown_as)?;
        write_marker(tmp, &self.id)?;
        let nested = inside_own_partial(&self.target);
        let guard = interrupt::commit_lock()?;
        let raced = || {
            Error::param(
                "output",
                format!(
                    "{} was written by another process while this run worked; this run's output was discarded and that one kept",
                    shown(&self.shown_as)
                ),
            )
        };
        let old = match fs::symlink_metadata(&self.target) {
            Err(_) => {
                rename_noreplace(tmp, &self.target).map_err(|e| {
                    if e.kind() == std::io::ErrorKind::AlreadyExists
                        || e.raw_os_error() == Some(libc::ENOTEMPTY)
                    {
                        raced()
                    } else {
                        Error::io(&self.target, e)
                    }
                })?;
                None
            }
            Ok(m) if m.is_dir() => {
                if check_owned(&self.target, &self.shown_as)? != self.seen {
                    return Err(raced());
                }
                Some(replace_dir(tmp, &self.target).map_err(|e| Error::io(&self.target, e))?)
            }
            Ok(m) => return Err(not_a_dir(&self.shown_as, &m)),
        };
        if !nested {
            interrupt::mark_committed();
        }
        drop(guard);
        if let Some(old) = old {
            let _ = fs::remove_dir_all(&old);
            if old != tmp {
                interrupt::unregister(&old);
            }
        }
        interrupt::unregister(tmp);
        Ok(())
    }
}

fn not_a_dir(shown_as: &Path, meta: &fs::Metadata) -> Error {
    Error::param(
        "output",
        format!(
            "{} is a {}, expected a directory",
            shown(shown_as),
            what_it_is(meta)
        ),
    )
}

/// The ownership checks of an output directory (`target` resolved): not a file or other
/// non-directory, and empty or holding only what gcls wrote; returns the marker id found.
fn check_dir_target(target: &Path, shown_as: &Path) -> Result<Option<String>> {
    match fs::symlink_metadata(target) {
        Ok(m) if m.is_dir() => check_owned(target, shown_as),
        Ok(m) => Err(not_a_dir(shown_as, &m)),
        Err(_) => Ok(None),
    }
}

/// Checks, before any work, that `path` may become an output directory ([`OutputDir::create`]
/// checks it again when it starts): not a file or other non-directory, not an input of the
/// command (as far as the inputs are noted by then), and empty or an output gcls wrote.
pub fn precheck_dir(path: &Path) -> Result<()> {
    interrupt::check()?;
    let target = resolve(path);
    check_not_input(&target, path)?;
    check_dir_target(&target, path).map(|_| ())
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            forget_assembling(&tmp);
            let _ = fs::remove_dir_all(&tmp);
            interrupt::unregister(&tmp);
        }
    }
}

// ---- scratch directories -------------------------------------------------------------------

/// The name part that marks a scratch directory's temporary name.
const SCRATCH_NAME: &str = "gcls-scratch";

/// A temporary working directory (a benchmark's stack and its decodes) in the system's
/// temporary directory, named like every temporary output
/// (`.gcls-scratch.gcls<pid>-<start>.<random>.partial`): removed when dropped (on any error),
/// removed by a signal, and, should the process be killed, found and removed by the next gcls
/// run that makes one. Outputs written inside it are not the command's output: committing one
/// does not pass the command's commit point, so a signal still stops the command.
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// Creates a scratch directory in [`std::env::temp_dir`], first removing the scratch
    /// directories of gcls processes that are gone.
    pub fn new() -> Result<Self> {
        Self::new_in(&std::env::temp_dir())
    }

    /// Creates a scratch directory in `parent` (see [`Scratch::new`]).
    pub fn new_in(parent: &Path) -> Result<Self> {
        interrupt::check()?;
        clean_stale_partials(parent);
        let path = tempfile::Builder::new()
            .prefix(&temp_prefix(Path::new(SCRATCH_NAME)))
            .suffix(".partial")
            .rand_bytes(6)
            .tempdir_in(parent)
            .map_err(|e| Error::io(parent, e))?
            .keep();
        // Resolved as output targets are, so that an output inside it is known to be.
        let path = fs::canonicalize(&path).unwrap_or(path);
        register_temporary(&path);
        Ok(Scratch { path })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.path);
        interrupt::unregister(&self.path);
    }
}

/// Checks, before any work, a file that an environment variable names as an output (the
/// peak memory file [`crate::mem::PEAK_RSS_FILE_ENV`]): the checks of [`precheck_file`], with
/// the variable named in the error.
pub fn precheck_env_file(var: &str, path: &Path, kind: FileKind) -> Result<()> {
    precheck_file(path, kind).map_err(|e| env_error(var, e))
}

/// Writes `bytes` to the file that the environment variable `var` names, through the same
/// guard as every output file ([`OutputFiles`]): never over or inside an input, never over a
/// non-regular file or one gcls did not write as `kind`, atomically.
pub fn write_env_file(var: &str, path: &Path, kind: FileKind, bytes: &[u8]) -> Result<()> {
    let mut files = OutputFiles::new();
    files
        .add(path, kind, bytes)
        .and_then(|()| files.commit())
        .map_err(|e| env_error(var, e))
}

fn env_error(var: &str, e: Error) -> Error {
    match e {
        Error::Param { message, .. } => Error::param(var, message),
        e => e,
    }
}

/// The output directories this process is assembling: (temporary path, target as named).
fn assembling() -> std::sync::MutexGuard<'static, Vec<(PathBuf, PathBuf)>> {
    static LIVE: Mutex<Vec<(PathBuf, PathBuf)>> = Mutex::new(Vec::new());
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

fn forget_assembling(tmp: &Path) {
    assembling().retain(|(t, _)| t != tmp);
}

/// `path` as an output file records it (the `stack`, `calibration` and `points` fields of the
/// summaries): a path inside an output directory this process is still assembling is given
/// where it will be once committed, so that a recorded path never names a temporary
/// `.partial` directory. Other paths are shown as given.
pub fn recorded_path(path: &Path) -> String {
    let live = assembling();
    let mut p = path.to_path_buf();
    // Nested outputs (an error map inside the demo's output) map through each level.
    for _ in 0..=live.len() {
        let Some((tmp, target)) = live
            .iter()
            .filter(|(t, _)| p.starts_with(t))
            .max_by_key(|(t, _)| t.components().count())
        else {
            break;
        };
        p = target.join(p.strip_prefix(tmp).expect("starts_with"));
    }
    p.display().to_string()
}

/// Writes an 8-bit grayscale PNG.
pub fn write_png_gray8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    write_image(path, width, height, data, image::ExtendedColorType::L8)
}

/// Writes a 16-bit grayscale PNG.
pub fn write_png_gray16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<()> {
    write_image(
        path,
        width,
        height,
        bytemuck::cast_slice(data),
        image::ExtendedColorType::L16,
    )
}

/// Writes an 8-bit RGB PNG.
pub fn write_png_rgb8(path: &Path, width: u32, height: u32, data: &[u8]) -> Result<()> {
    write_image(path, width, height, data, image::ExtendedColorType::Rgb8)
}

/// Writes a 16-bit RGB PNG (3 interleaved samples a pixel).
pub fn write_png_rgb16(path: &Path, width: u32, height: u32, data: &[u16]) -> Result<()> {
    write_image(
        path,
        width,
        height,
        bytemuck::cast_slice(data),
        image::ExtendedColorType::Rgb16,
    )
}

fn write_image(
    path: &Path,
    width: u32,
    height: u32,
    data: &[u8],
    color: image::ExtendedColorType,
) -> Result<()> {
    write_atomic(path, |w| {
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            w,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        );
        image::ImageEncoder::write_image(encoder, data, width, height, color)
            .map_err(|e| encode_error(path, e))
    })
}

/// An image encoder's failure: a write that failed is an I/O error on `path` (disk full, file
/// size limit), not an image that cannot be decoded.
fn encode_error(path: &Path, e: image::ImageError) -> Error {
    match e {
        image::ImageError::IoError(io) => Error::io(path, io),
        e => Error::param(
            "output",
            format!("{}: cannot encode the image: {e}", shown(path)),
        ),
    }
}

fn tiff_error(path: &Path, e: tiff::TiffError) -> Error {
    match e {
        tiff::TiffError::IoError(io) => Error::io(path, io),
        e => Error::param(
            "output",
            format!("{}: cannot encode the TIFF image: {e}", shown(path)),
        ),
    }
}

/// Writes a 32-bit float grayscale TIFF (NaN allowed).
pub fn write_tiff_f32(path: &Path, width: u32, height: u32, data: &[f32]) -> Result<()> {
    write_atomic(path, |w| {
        let mut enc = tiff::encoder::TiffEncoder::new(w).map_err(|e| tiff_error(path, e))?;
        enc.write_image::<tiff::encoder::colortype::Gray32Float>(width, height, data)
            .map_err(|e| tiff_error(path, e))
    })
}

/// Writes a `.npy` array of shape `(height, width)`.
pub fn write_npy<T: npyz::Serialize + npyz::AutoSerialize + bytemuck::NoUninit>(
    path: &Path,
    width: u32,
    height: u32,
    data: &[T],
) -> Result<()> {
    write_npy_nd(path, &[height as u64, width as u64], data)
}

/// Writes a C-order `.npy` array of any `shape` (e.g. `[height, width, 3]`): format 1.0, the
/// header padded to 64 bytes as numpy writes it, then the samples as they lie in memory
/// (little-endian; npyz's per-item writer elsewhere).
pub fn write_npy_nd<T: npyz::Serialize + npyz::AutoSerialize + bytemuck::NoUninit>(
    path: &Path,
    shape: &[u64],
    data: &[T],
) -> Result<()> {
    debug_assert_eq!(shape.iter().product::<u64>(), data.len() as u64);
    write_atomic(path, |w| {
        if cfg!(target_endian = "little") {
            let dims: String = shape.iter().map(|d| format!("{d}, ")).collect();
            let mut header = format!(
                "{{'descr': {}, 'fortran_order': False, 'shape': ({dims}), }}",
                T::default_dtype().descr()
            );
            // magic (6) + version (2) + length (2) + header, ending in '\n', a multiple of 64.
            let total = (10 + header.len() + 1).next_multiple_of(64);
            header.extend(std::iter::repeat_n(' ', total - 10 - header.len() - 1));
            header.push('\n');
            let mut head = b"\x93NUMPY\x01\x00".to_vec();
            head.extend((header.len() as u16).to_le_bytes());
            head.extend(header.as_bytes());
            w.write_all(&head).map_err(|e| Error::io(path, e))?;
            return w
                .write_all(bytemuck::cast_slice(data))
                .map_err(|e| Error::io(path, e));
        }
        use npyz::WriterBuilder;
        let mut writer = npyz::WriteOptions::new()
            .default_dtype()
            .shape(shape)
            .writer(w)
            .begin_nd()
            .map_err(|e| Error::io(path, e))?;
        writer
            .extend(data.iter().copied())
            .map_err(|e| Error::io(path, e))?;
        writer.finish().map_err(|e| Error::io(path, e))
    })
}

/// Writes pretty JSON.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    write_atomic(path, |w| {
        serde_json::to_writer_pretty(&mut *w, value).map_err(|e| Error::io(path, e.into()))?;
        w.write_all(b"\n").map_err(|e| Error::io(path, e))
    })
}

// ---- library callers -------------------------------------------------------------------------

/// Calls in progress of a library caller (see [`guarded_call`]).
static GUARDED_CALLS: Mutex<usize> = Mutex::new(0);

/// One call of a library caller that reads and writes files in a long-lived process (the Python
/// package), guarded as a CLI command is: while it lives, inputs are noted ([`note_input`]) and
/// outputs over, inside or containing them are refused. The inputs noted are forgotten once no
/// guarded call is in progress, so that one call's inputs do not bind later calls (calls in
/// progress at the same time share them). The first call of a batch also clears an earlier
/// call's stop request and commit mark ([`interrupt::begin_library_call`]).
#[must_use = "the guard lasts as long as the value"]
pub struct GuardedCall {
    _private: (),
}

/// Starts a [`GuardedCall`].
pub fn guarded_call() -> GuardedCall {
    let mut calls = GUARDED_CALLS.lock().unwrap_or_else(|e| e.into_inner());
    if *calls == 0 {
        INPUTS.lock().unwrap_or_else(|e| e.into_inner()).clear();
        interrupt::begin_library_call();
    }
    *calls += 1;
    GUARD_INPUTS.store(true, Ordering::SeqCst);
    GuardedCall { _private: () }
}

impl Drop for GuardedCall {
    fn drop(&mut self) {
        let mut calls = GUARDED_CALLS.lock().unwrap_or_else(|e| e.into_inner());
        *calls = calls.saturating_sub(1);
        if *calls == 0 {
            INPUTS.lock().unwrap_or_else(|e| e.into_inner()).clear();
        }
    }
}
