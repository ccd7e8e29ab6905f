//! The `aptrial` command line: parses the arguments, runs the command (`aptrial::cli`) and maps
//! its typed error to the process status (2 bad input, 1 run-time failure), printing each cause
//! once.

use aptrial::cli::{self, Cli};
use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = Cli::parse();
    private_runtime_dir();
    aptrial::interrupt::install();
    match cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", message(&e));
            ExitCode::from(e.exit_code() as u8)
        }
    }
}

/// Mesa's Vulkan and GL drivers warn on every start, twice, when XDG_RUNTIME_DIR is unset: give
/// them a private one (`$TMPDIR/aptrial-runtime-UID`, mode 0700) when it is.
fn private_runtime_dir() {
    #[cfg(unix)]
    {
        use std::os::unix::fs::{DirBuilderExt, MetadataExt};
        if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|v| !v.is_empty()) {
            return;
        }
        let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else { return };
        let dir = std::env::temp_dir().join(format!("aptrial-runtime-{uid}"));
        let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
        let ours = std::fs::metadata(&dir).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.mode() & 0o077 == 0);
        if ours {
            // SAFETY: called first thing in main, before any other thread exists.
            unsafe { std::env::set_var("XDG_RUNTIME_DIR", &dir) };
        }
    }
}

/// The error and its causes, each cause once: a library error that already prints its source
/// (`can't write X: <os error>`) is not followed by the same text again.
fn message(e: &aptrial::Error) -> String {
    let mut out = String::new();
    let mut next: Option<&dyn std::error::Error> = Some(e);
    while let Some(cause) = next {
        next = cause.source();
        let text = cause.to_string();
        if !out.contains(&text) {
            if !out.is_empty() {
                out.push_str(": ");
            }
            out.push_str(&text);
        }
    }
    out
}
