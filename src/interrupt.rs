//! SIGINT and SIGTERM: every command stops within milliseconds, leaves no partial output and
//! keeps the previous output, or, when the signal comes after its commit point, finishes.
//!
//! [`install`] routes both signals to a watcher thread (the handler only writes the signal
//! number to a pipe, which is async-signal-safe). The watcher sets the flag that long loops
//! poll ([`check`]) and takes the commit lock ([`commit_lock`]), so it runs either wholly before
//! or wholly after a commit, never inside one:
//! - before the commit point, it marks the run stopped (a later commit fails with
//!   [`Error::Interrupted`]), removes every temporary output this process registered
//!   ([`register`]) and exits at once with 128 + the signal number (130 for SIGINT, 143 for
//!   SIGTERM), whatever the other threads are blocked in (a channel send, a GPU wait, a kernel);
//! - after the commit point ([`mark_committed`]), it prints that the output is complete and
//!   lets the command finish, which then exits 0.
//!
//! Child processes registered with [`register_child`] (or run through [`run_child`]) get the
//! same signal before the watcher cleans up. [`install`] also ignores SIGXFSZ, so that a write
//! past `ulimit -f` fails with EFBIG and is reported and cleaned up like any failed write.
//!
//! Without [`install`] (library use) nothing changes but the flag, which stays unset.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};

use crate::error::{Error, Result};

static INSTALLED: AtomicBool = AtomicBool::new(false);
static INTERRUPTED: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);
static COMMITTED: AtomicBool = AtomicBool::new(false);
static STOPPED: AtomicBool = AtomicBool::new(false);
static PIPE_WRITE: AtomicI32 = AtomicI32::new(-1);
/// What removes this process's leftover temporaries in a directory that held a registered
/// output (set by the layer that names them, `io`, so that this module imports none above it).
static PARTIALS_CLEANUP: OnceLock<fn(&Path)> = OnceLock::new();

/// Sets the function the signal cleanup runs on every directory that held a registered
/// temporary (the first one set stays).
pub fn set_partials_cleanup(cleanup: fn(&Path)) {
    let _ = PARTIALS_CLEANUP.set(cleanup);
}
/// Held while outputs are renamed into place, and by the watcher while it decides.
static COMMIT: Mutex<()> = Mutex::new(());
/// Temporary outputs (partial directories, temporary files) that exist now.
static PARTIALS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
/// Directories this process created temporary outputs in; swept for its own temporary names
/// on a signal (catching one created but not yet registered).
static PARENTS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// The exit status for an interrupt by `signal`: 128 + its number (SIGINT 130, SIGTERM 143).
pub fn exit_status(signal: i32) -> u8 {
    (128 + signal).clamp(0, 255) as u8
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "signal",
    }
}

extern "C" fn on_signal(signal: libc::c_int) {
    let fd = PIPE_WRITE.load(Ordering::Relaxed);
    let byte = signal as u8;
    // SAFETY: write(2) on a pipe is async-signal-safe; `byte` outlives the call.
    unsafe {
        libc::write(fd, (&byte as *const u8).cast(), 1);
    }
}

/// Installs the SIGINT and SIGTERM handling described in the module docs (once; later calls
/// are no-ops). On systems without it, the default actions stay.
pub fn install() {
    if INSTALLED.swap(true, Ordering::SeqCst) {
        return;
    }
    let mut fds = [0 as libc::c_int; 2];
    // SAFETY: `fds` has room for the two descriptors pipe(2) writes.
    if unsafe { libc::pipe(fds.as_mut_ptr()) } != 0 {
        INSTALLED.store(false, Ordering::SeqCst);
        return;
    }
    PIPE_WRITE.store(fds[1], Ordering::SeqCst);
    let read_fd = fds[0];
    let spawned = std::thread::Builder::new()
        .name("gcls-signals".into())
        .spawn(move || loop {
            let mut byte = 0u8;
            // SAFETY: reads one byte into `byte` from the pipe this thread owns.
            let n = unsafe { libc::read(read_fd, (&mut byte as *mut u8).cast(), 1) };
            if n == 1 {
                on_interrupt(byte as i32);
            } else if n < 0
                && std::io::Error::last_os_error().kind() != std::io::ErrorKind::Interrupted
            {
                return;
            }
        });
    if spawned.is_err() {
        INSTALLED.store(false, Ordering::SeqCst);
        return;
    }
    // A write past `ulimit -f` then fails with EFBIG, which the writer reports naming its file
    // ("file size limit exceeded") and cleans up after, instead of the process dying of
    // SIGXFSZ with its temporary outputs left behind.
    // SAFETY: setting a signal's disposition to SIG_IGN is always valid.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction with a plain handler and an empty mask is valid; the
        // handler only calls write(2).
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(signal, &action, std::ptr::null_mut());
        }
    }
}

/// The watcher's work for one signal (see the module docs).
fn on_interrupt(signal: i32) {
    INTERRUPTED.store(true, Ordering::SeqCst);
    let _ = SIGNAL.compare_exchange(0, signal, Ordering::SeqCst, Ordering::SeqCst);
    let guard = COMMIT.lock().unwrap_or_else(|e| e.into_inner());
    if COMMITTED.load(Ordering::SeqCst) {
        eprintln!(
            "gcls: {} after the output was committed; it is complete, finishing",
            signal_name(signal)
        );
        drop(guard);
        return;
    }
    STOPPED.store(true, Ordering::SeqCst);
    stop_children(signal);
    remove_partials();
    eprintln!(
        "gcls: interrupted by {}: stopped before the commit point; no output was written, any earlier output is unchanged",
        signal_name(signal)
    );
    // SAFETY: _exit ends the process without running destructors or atexit handlers, which
    // other threads (a GPU driver, a blocked reader) might be inside.
    unsafe { libc::_exit(exit_status(signal) as libc::c_int) }
}

fn remove_partials() {
    let list = PARTIALS.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let parents = PARENTS.lock().unwrap_or_else(|e| e.into_inner()).clone();
    // Other threads may still be adding files to a partial directory: retry a few times.
    for path in list.iter().rev() {
        for _ in 0..5 {
            let gone = match std::fs::symlink_metadata(path) {
                Err(_) => true,
                Ok(m) if m.is_dir() => std::fs::remove_dir_all(path).is_ok(),
                Ok(_) => std::fs::remove_file(path).is_ok(),
            };
            if gone && std::fs::symlink_metadata(path).is_err() {
                break;
            }
        }
    }
    if let Some(cleanup) = PARTIALS_CLEANUP.get() {
        for dir in &parents {
            cleanup(dir);
        }
    }
}

/// Child processes running now (a benchmark's `gcls decode`, a Python peer).
static CHILDREN: Mutex<Vec<u32>> = Mutex::new(Vec::new());

/// Passes the signal on to every registered child process and waits (up to 0.5 s) for them
/// to exit, so that none runs on, or writes into a removed temporary directory, once this
/// process is gone.
fn stop_children(signal: i32) {
    let children = CHILDREN.lock().unwrap_or_else(|e| e.into_inner()).clone();
    for &pid in &children {
        // SAFETY: signals a child this process spawned and has not reaped (it is unregistered
        // after `wait`), so the pid is not reused.
        unsafe { libc::kill(pid as libc::pid_t, signal) };
    }
    for _ in 0..50 {
        let running = children.iter().any(|&pid| {
            // SAFETY: signal 0 only checks whether the (unreaped) child still runs.
            let exists = unsafe { libc::kill(pid as libc::pid_t, 0) } == 0;
            // A zombie has exited.
            let zombie = std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
                s.rsplit_once(')')
                    .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
            });
            exists && !zombie
        });
        if !running {
            return;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// Records a child process, to be passed a SIGINT or SIGTERM this process gets before its
/// commit point; [`unregister_child`] once it has been waited for.
pub fn register_child(pid: u32) {
    CHILDREN.lock().unwrap_or_else(|e| e.into_inner()).push(pid);
}

/// Forgets a child process registered with [`register_child`] (after waiting for it).
pub fn unregister_child(pid: u32) {
    CHILDREN
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .retain(|&p| p != pid);
}

/// Runs `command` to its end as a child that a signal to this process stops too
/// ([`register_child`]); fails with [`Error::Interrupted`] once a signal stopped the run.
pub fn run_child(command: &mut std::process::Command) -> std::io::Result<std::process::ExitStatus> {
    check().map_err(|_| std::io::Error::from(std::io::ErrorKind::Interrupted))?;
    let mut child = command.spawn()?;
    register_child(child.id());
    let status = child.wait();
    unregister_child(child.id());
    status
}

/// Runs `command` to its end, capturing its output, as [`run_child`] does.
pub fn run_child_output(
    command: &mut std::process::Command,
) -> std::io::Result<std::process::Output> {
    check().map_err(|_| std::io::Error::from(std::io::ErrorKind::Interrupted))?;
    let child = command.spawn()?;
    let pid = child.id();
    register_child(pid);
    let output = child.wait_with_output();
    unregister_child(pid);
    output
}

/// Records a temporary output, to be removed if a signal stops the run.
pub fn register(path: &Path) {
    if let Some(parent) = path.parent() {
        let mut parents = PARENTS.lock().unwrap_or_else(|e| e.into_inner());
        if !parents.iter().any(|p| p == parent) {
            parents.push(parent.to_path_buf());
        }
    }
    PARTIALS
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .push(path.to_path_buf());
}

/// Forgets a temporary output (committed or removed).
pub fn unregister(path: &Path) {
    let mut list = PARTIALS.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(i) = list.iter().rposition(|p| p == path) {
        list.remove(i);
    }
}

/// The temporary outputs registered now.
pub fn registered() -> Vec<PathBuf> {
    PARTIALS.lock().unwrap_or_else(|e| e.into_inner()).clone()
}

/// Takes the commit lock, so that no signal is handled while outputs are renamed into place.
/// Fails with [`Error::Interrupted`] once a signal stopped the run.
pub fn commit_lock() -> Result<MutexGuard<'static, ()>> {
    let guard = COMMIT.lock().unwrap_or_else(|e| e.into_inner());
    if STOPPED.load(Ordering::SeqCst) {
        return Err(Error::Interrupted);
    }
    Ok(guard)
}

/// Marks the command's commit point as passed (call while holding [`commit_lock`]): a signal
/// from now on lets the command finish.
pub fn mark_committed() {
    COMMITTED.store(true, Ordering::SeqCst);
}

/// Whether the command's outputs are committed.
pub fn committed() -> bool {
    COMMITTED.load(Ordering::SeqCst)
}

/// Fails with [`Error::Interrupted`] once SIGINT or SIGTERM arrived, unless the command already
/// passed its commit point (then it may finish).
pub fn check() -> Result<()> {
    if INTERRUPTED.load(Ordering::SeqCst) && !COMMITTED.load(Ordering::SeqCst) {
        Err(Error::Interrupted)
    } else {
        Ok(())
    }
}

/// Whether a signal stopped the run (it arrived before the commit point): any error the
/// command then ends with is a consequence (its temporary data was removed under it), and the
/// CLI reports the interrupt instead.
pub fn stopped() -> bool {
    INTERRUPTED.load(Ordering::SeqCst) && !COMMITTED.load(Ordering::SeqCst)
}

/// The exit status for [`Error::Interrupted`]: 128 + the signal that arrived (130 if none did).
pub fn interrupted_status() -> u8 {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => 130,
        s => exit_status(s),
    }
}

/// Called by the CLI when a command ended with [`Error::Interrupted`]: when the watcher thread
/// handles the signal, waits for it to clean up and exit (it does so within milliseconds);
/// returns if it is not running.
pub fn wait_for_watcher() {
    if !INSTALLED.load(Ordering::SeqCst) || !INTERRUPTED.load(Ordering::SeqCst) {
        return;
    }
    for _ in 0..200 {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// For a library caller that handles signals itself (the Python package, between its polls of
/// the interpreter's signals): makes the work in progress stop at its next [`check`] with
/// [`Error::Interrupted`], as a signal would before the commit point, without exiting. Temporary
/// outputs are removed as their owners drop them.
pub fn request_stop() {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// Starts a library call in a long-lived process (no [`install`]): clears the stop request and
/// the commit mark an earlier call left, so that [`check`] answers for this call.
pub fn begin_library_call() {
    if INSTALLED.load(Ordering::SeqCst) {
        return;
    }
    INTERRUPTED.store(false, Ordering::SeqCst);
    COMMITTED.store(false, Ordering::SeqCst);
    SIGNAL.store(0, Ordering::SeqCst);
}
