//! SIGINT and SIGTERM: the process removes its temporary files (after any swap in progress has
//! finished or rolled back) before it exits with 130 or 143, so an interrupted run leaves nothing
//! behind.

use crate::files;

/// The exit code for a process ended by signal `sig`: 128 + the signal's number.
pub fn exit_code(sig: i32) -> i32 {
    128 + sig
}

/// Starts the thread that handles SIGINT and SIGTERM (once per process; on platforms without
/// them, nothing).
pub fn install() {
    #[cfg(unix)]
    {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let Ok(mut signals) = signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) else { return };
        let spawned = std::thread::Builder::new().name("aptrial-signals".into()).spawn(move || {
            if let Some(sig) = signals.forever().next() {
                // held until exit, so no file is created or renamed after the cleanup
                let _pending = files::abandon();
                eprintln!("\ninterrupted: removed the temporary files; the output folder is as it was");
                std::process::exit(exit_code(sig));
            }
        });
        drop(spawned);
    }
}
