//! CPU time of this process and of its children (`getrusage`), for the benchmarks' per-CPU-second
//! rates and their CPU-time bounds.

/// User + system CPU seconds of this process so far.
pub fn process_cpu_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_SELF)
}

/// User + system CPU seconds of this process's waited-for children so far.
pub fn children_cpu_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_CHILDREN)
}

/// User + system CPU seconds of `getrusage(who)` (NaN where it fails).
fn rusage_cpu_s(who: libc::c_int) -> f64 {
    let mut u = std::mem::MaybeUninit::<libc::rusage>::uninit();
    // SAFETY: getrusage fills the struct it is given; it fails only for an invalid `who`.
    let r = unsafe { libc::getrusage(who, u.as_mut_ptr()) };
    if r != 0 {
        return f64::NAN;
    }
    // SAFETY: initialised by the successful call above.
    let u = unsafe { u.assume_init() };
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    s(u.ru_utime) + s(u.ru_stime)
}
