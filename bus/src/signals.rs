//! Stopping cleanly: the flags every handful process watches, set by
//! SIGINT, SIGTERM or SIGHUP (stop), or, in a process that reloads what
//! it read at start (the estimator), SIGHUP (reload).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fn stop_on(signals: &[i32]) -> std::io::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for &sig in signals {
        // Registered first: exits if the flag is already set.
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, stop.clone())?;
        signal_hook::flag::register(sig, stop.clone())?;
    }
    Ok(stop)
}

/// A flag set when the process gets SIGINT, SIGTERM or SIGHUP (the
/// terminal or ssh session it ran in went away: finish what is open as
/// for a stop); a second signal of any of them ends the process at once,
/// for a stuck shutdown.
pub fn stop_flag() -> std::io::Result<Arc<AtomicBool>> {
    stop_on(&[
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ])
}

/// For a process that reloads on SIGHUP: a stop flag set by SIGINT or
/// SIGTERM, and a reload flag set by SIGHUP (the process clears it when
/// it has reloaded).
pub fn stop_and_reload_flags() -> std::io::Result<(Arc<AtomicBool>, Arc<AtomicBool>)> {
    let stop = stop_on(&[signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM])?;
    let reload = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGHUP, reload.clone())?;
    Ok((stop, reload))
}
