//! Stopping cleanly: the flags every handful process watches, set by
//! SIGINT or SIGTERM (stop) and SIGHUP (reload).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// A flag set when the process gets SIGINT or SIGTERM (a second signal of
/// either kind ends the process at once, for a stuck shutdown).
pub fn stop_flag() -> std::io::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        // Registered first: exits if the flag is already set.
        signal_hook::flag::register_conditional_shutdown(sig, 130, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

/// A flag set when the process gets SIGHUP (reload what you read at start;
/// the process clears it when it has).
pub fn reload_flag() -> std::io::Result<Arc<AtomicBool>> {
    let reload = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, reload.clone())?;
    Ok(reload)
}
