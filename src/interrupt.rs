//! Ctrl-C handling: the first Ctrl-C sets a flag that long loops poll; the work then stops
//! with [`Error::Interrupted`] and temporary outputs are removed as their owners drop.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::error::{Error, Result};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

/// Installs the Ctrl-C handler (once; later calls are no-ops). A second Ctrl-C exits at once.
pub fn install() {
    let _ = ctrlc::set_handler(|| {
        if INTERRUPTED.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
        eprintln!("gcls: interrupted, cleaning up");
    });
}

/// Fails with [`Error::Interrupted`] once Ctrl-C was pressed.
pub fn check() -> Result<()> {
    if INTERRUPTED.load(Ordering::SeqCst) {
        Err(Error::Interrupted)
    } else {
        Ok(())
    }
}
