//! The progress bar of `aptrial run`: on stderr when it is a terminal, shown once a run has
//! taken a second, lane-steps done and per second, and the ETA.
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

pub struct Bar {
    bar: Option<ProgressBar>,
    shown: AtomicBool,
}

impl Bar {
    pub fn new(total: u64, quiet: bool) -> Bar {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let b = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden());
            if let Ok(style) = ProgressStyle::with_template(
                "{bar:40} {percent:>3}%  {human_pos}/{human_len} lane-steps  {rate}  ETA {eta}",
            ) {
                b.set_style(style.with_key("rate", |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.3e} lane-steps/s", s.per_sec());
                }));
            }
            b
        });
        Bar { bar, shown: AtomicBool::new(false) }
    }

    /// `n` more lane-steps done (from any thread).
    pub fn inc(&self, n: u64) {
        let Some(b) = &self.bar else { return };
        b.inc(n);
        if b.elapsed().as_secs_f64() > 1.0 && !self.shown.swap(true, Ordering::Relaxed) {
            b.set_draw_target(ProgressDrawTarget::stderr());
        }
    }

    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
