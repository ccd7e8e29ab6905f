//! How many steps the next dispatch runs: its time modelled as a fixed cost per dispatch plus a
//! cost per step, both per lane, fitted to the last two dispatches. The fixed part matters on a
//! software adapter, where every lane loads and stores its values at each dispatch (about
//! 0.15 µs per lane on lavapipe): scaling the first short dispatch's time alone would take it
//! for the cost of its steps and cut the run into needlessly many dispatches.

/// Steps in the first dispatch, before any timing is known.
pub const FIRST_DISPATCH_STEPS: usize = 16;
/// On a hardware adapter a dispatch may grow at most this factor over the previous one: its
/// driver stops long dispatches, and the first timings are the least reliable.
pub const MAX_GROWTH: usize = 8;

/// One dispatch's steps and its time per lane (ms).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    steps: usize,
    ms_per_lane: f64,
}

/// The timing model and the choice it makes.
#[derive(Clone, Debug)]
pub struct Pacer {
    target_ms: f64,
    max_steps: usize,
    hardware: bool,
    last: Option<Sample>,
    before: Option<Sample>,
}

impl Pacer {
    /// Dispatches of about `target_ms`, at most `max_steps` steps, growth-limited on hardware.
    pub fn new(target_ms: f64, max_steps: usize, hardware: bool) -> Self {
        Pacer { target_ms, max_steps: max_steps.max(1), hardware, last: None, before: None }
    }

    /// Records that a dispatch of `steps` steps over `lanes` lanes took `ms`.
    pub fn record(&mut self, steps: usize, lanes: usize, ms: f64) {
        let s = Sample { steps, ms_per_lane: ms.max(1e-6) / lanes.max(1) as f64 };
        if self.last.is_none_or(|l| l.steps != steps) {
            self.before = self.last;
        }
        self.last = Some(s);
    }

    /// (fixed ms per lane, ms per lane-step) from the last two dispatches of different lengths;
    /// with one, or an inconsistent pair, all of the time is taken as per-step.
    fn model(&self) -> Option<(f64, f64)> {
        let l = self.last?;
        let per_step_only = (0.0, l.ms_per_lane / l.steps.max(1) as f64);
        let Some(b) = self.before else { return Some(per_step_only) };
        let slope = (l.ms_per_lane - b.ms_per_lane) / (l.steps as f64 - b.steps as f64);
        let fixed = l.ms_per_lane - slope * l.steps as f64;
        Some(if slope > 0.0 && fixed >= 0.0 { (fixed, slope) } else { per_step_only })
    }

    /// Steps for the next dispatch over `lanes` lanes.
    pub fn next(&self, lanes: usize) -> usize {
        let Some((fixed, per_step)) = self.model() else { return FIRST_DISPATCH_STEPS.min(self.max_steps) };
        let lanes = lanes.max(1) as f64;
        let budget = (self.target_ms - fixed * lanes).max(per_step * lanes);
        let steps = (budget / (per_step * lanes)).floor() as usize;
        let cap = match (self.hardware, self.last) {
            (true, Some(l)) => l.steps * MAX_GROWTH,
            _ => usize::MAX,
        };
        steps.clamp(1, cap).min(self.max_steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A device whose dispatches take `fixed + per_step * steps` ms per lane.
    fn time(steps: usize, lanes: usize) -> f64 {
        (0.15e-3 + 1.0 / 4.5e5 * steps as f64) * lanes as f64
    }

    #[test]
    fn the_fixed_cost_is_separated_and_the_target_met() {
        let lanes = 300_000;
        let mut p = Pacer::new(2000.0, usize::MAX, false);
        assert_eq!(p.next(lanes), FIRST_DISPATCH_STEPS);
        p.record(16, lanes, time(16, lanes));
        // one sample: all of it taken as per-step, so the estimate is short
        let second = p.next(lanes);
        assert!(second > 16 && (time(second, lanes) as f64) < 2000.0, "{second}");
        p.record(second, lanes, time(second, lanes));
        // two: the fixed cost is known and the next dispatch takes the target to a step
        let third = p.next(lanes);
        assert!((time(third, lanes) - 2000.0).abs() <= time(1, lanes) - time(0, lanes) + 1e-9, "{third}");
        // the model is per lane: a chunk of a tenth of the lanes gets the steps of its target
        let small = p.next(lanes / 10);
        assert!((time(small, lanes / 10) - 2000.0).abs() <= 1.0, "{small}");
    }

    #[test]
    fn hardware_grows_at_most_eightfold_and_the_cap_holds() {
        let mut p = Pacer::new(100.0, 500, true);
        p.record(16, 1000, 0.01);
        assert_eq!(p.next(1000), 16 * MAX_GROWTH);
        let mut q = Pacer::new(1e9, 500, false);
        q.record(16, 1000, 0.01);
        assert_eq!(q.next(1000), 500);
        // an inconsistent pair (slower for fewer steps) falls back to the last dispatch alone
        let mut r = Pacer::new(100.0, usize::MAX, false);
        r.record(100, 10, 50.0);
        r.record(200, 10, 40.0);
        assert_eq!(r.next(10), 500);
    }
}
