//! Large zeroed output buffers that Linux may back with transparent huge pages. A decode's
//! outputs and the synthesized frames are large and fresh; with 4 KiB pages their first touch
//! takes one page fault per 4 KiB, inside the kernel time the user waits for, and 2 MiB pages
//! take far fewer (the faults and the time saved: docs/benchmarks.md, "Design measurements").

/// `n` zeroed values. Large allocations come from the OS untouched (calloc), and are marked
/// `MADV_HUGEPAGE` before anything writes them, so that the first touch faults in 2 MiB pages
/// where the system allows it (`/sys/kernel/mm/transparent_hugepage/enabled`: `madvise` or
/// `always`); elsewhere, and on other systems, this is `vec![0; n]`.
pub fn zeroed<T: bytemuck::Zeroable + Clone>(n: usize) -> Vec<T> {
    let v = vec![T::zeroed(); n];
    advise_huge_pages(&v);
    v
}

/// Marks the pages of `v` `MADV_HUGEPAGE` (if it spans at least 8 MiB), so that untouched
/// pages fault in as 2 MiB pages where the system allows it.
#[cfg(target_os = "linux")]
pub(crate) fn advise_huge_pages<T>(v: &[T]) {
    const PAGE: usize = 4096;
    let bytes = std::mem::size_of_val(v);
    if bytes < 8 << 20 {
        return;
    }
    let start = v.as_ptr() as usize;
    let aligned = start.next_multiple_of(PAGE);
    let len = (start + bytes - aligned) / PAGE * PAGE;
    // SAFETY: the range lies inside `v`'s allocation; the advice changes how the kernel backs
    // it, not its contents or validity, and a failure only leaves the default.
    unsafe {
        libc::madvise(aligned as *mut libc::c_void, len, libc::MADV_HUGEPAGE);
    }
}

#[cfg(not(target_os = "linux"))]
pub(crate) fn advise_huge_pages<T>(_: &[T]) {}

/// This process's peak resident set (bytes): `VmHWM` from `/proc/self/status` (Linux; `None`
/// elsewhere or when it cannot be read). Unlike `getrusage`'s `ru_maxrss`, it starts afresh at
/// `exec`, so a child's figure is its own, not its parent's at the fork.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The variable naming a file where `gcls` writes its peak resident set (bytes, decimal) as it
/// exits: how `gcls bench decode` and the tests measure a decode's peak memory.
pub const PEAK_RSS_FILE_ENV: &str = "GCLS_PEAK_RSS_FILE";

/// Checks, before any work, the file [`PEAK_RSS_FILE_ENV`] names (if it is set), as every
/// output file is checked ([`crate::io::precheck_file`]): a regular file gcls wrote (one
/// decimal number) or none, never an input of the command, a directory or a device.
pub fn precheck_peak_rss_file() -> crate::Result<()> {
    let checked = match std::env::var_os(PEAK_RSS_FILE_ENV) {
        Some(path) => crate::io::precheck_env_file(
            PEAK_RSS_FILE_ENV,
            std::path::Path::new(&path),
            crate::io::FileKind::Integer,
        ),
        None => Ok(()),
    };
    PEAK_RSS_FILE_REFUSED.store(checked.is_err(), std::sync::atomic::Ordering::SeqCst);
    checked
}

/// Set when [`precheck_peak_rss_file`] refused the file: [`report_peak_rss`] then leaves it
/// alone (the error was reported already).
static PEAK_RSS_FILE_REFUSED: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// Writes [`peak_rss_bytes`] to the file named by [`PEAK_RSS_FILE_ENV`], if it is set, through
/// the guarded output ([`crate::io::write_env_file`]: never over an input of the command or a
/// file gcls did not write).
pub fn report_peak_rss() -> crate::Result<()> {
    if PEAK_RSS_FILE_REFUSED.load(std::sync::atomic::Ordering::SeqCst) {
        return Ok(());
    }
    match (std::env::var_os(PEAK_RSS_FILE_ENV), peak_rss_bytes()) {
        (Some(path), Some(bytes)) => crate::io::write_env_file(
            PEAK_RSS_FILE_ENV,
            std::path::Path::new(&path),
            crate::io::FileKind::Integer,
            format!("{bytes}\n").as_bytes(),
        ),
        _ => Ok(()),
    }
}
