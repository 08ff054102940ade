//! Large zeroed output buffers that Linux may back with transparent huge pages. A decode writes
//! about 200 MB of fresh output at 12 MP; with 4 KiB pages its first touch takes one page fault
//! per 4 KiB (48,000 per decode), inside the kernel time the user waits for. With huge pages:
//! 2,500 faults and a CPU decode kernel about 7 % faster at 4096×3000 (docs/benchmarks.md).
//! The synthesis frames gain nothing from it, so they keep plain allocations.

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
