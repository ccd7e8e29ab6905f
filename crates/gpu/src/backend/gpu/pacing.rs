//! How many steps the next dispatch runs: its time modelled as a fixed cost per dispatch plus a
//! cost per step, both per lane, fitted to the last two dispatches. The fixed part matters on a
//! software adapter, where every lane loads and stores its values at each dispatch (about
//! 0.09 µs per lane on lavapipe, some 35 steps): scaling the first short dispatch's time alone
//! would take it for the cost of its steps and cut the run into needlessly many dispatches. A
//! model fitted on an earlier run of the same kernel (`Pacer::model`, kept by the GPU context)
//! sizes the first dispatch of the next run, and the steps left are spread evenly over the
//! dispatches they need.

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

/// A fitted timing model: (fixed ms per lane, ms per lane-step).
pub type Model = (f64, f64);

/// On a software adapter (no driver stops a long dispatch) the steps left are run in one
/// dispatch when they fit in this factor of the target: a short last dispatch would cost its
/// fixed part for little work.
pub const SOFTWARE_SLACK: f64 = 1.25;

/// The timing model and the choice it makes.
#[derive(Clone, Debug)]
pub struct Pacer {
    target_ms: f64,
    max_steps: usize,
    hardware: bool,
    last: Option<Sample>,
    before: Option<Sample>,
    /// A model from an earlier run, used until this run has two dispatches of its own.
    prior: Option<Model>,
}

impl Pacer {
    /// Dispatches of about `target_ms`, at most `max_steps` steps, growth-limited on hardware;
    /// `prior`: a model an earlier run of the same kernel on the same device fitted.
    pub fn new(target_ms: f64, max_steps: usize, hardware: bool, prior: Option<Model>) -> Self {
        let prior = prior.filter(|&(f, s)| f.is_finite() && f >= 0.0 && s.is_finite() && s > 0.0);
        Pacer { target_ms, max_steps: max_steps.max(1), hardware, last: None, before: None, prior }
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
    /// with one, or an inconsistent pair, the prior when there is one, else all of the time
    /// taken as per-step.
    pub fn model(&self) -> Option<Model> {
        let Some(l) = self.last else { return self.prior };
        let per_step_only = (0.0, l.ms_per_lane / l.steps.max(1) as f64);
        let fallback = self.prior.unwrap_or(per_step_only);
        let Some(b) = self.before else { return Some(fallback) };
        let slope = (l.ms_per_lane - b.ms_per_lane) / (l.steps as f64 - b.steps as f64);
        let fixed = l.ms_per_lane - slope * l.steps as f64;
        Some(if slope > 0.0 && fixed >= 0.0 { (fixed, slope) } else { fallback })
    }

    /// Steps for the next dispatch over `lanes` lanes with `left` steps still to run (at least 1
    /// and at most `left` when `left` > 0).
    pub fn next(&self, lanes: usize, left: usize) -> usize {
        let left = left.max(1);
        let Some((fixed, per_step)) = self.model() else { return FIRST_DISPATCH_STEPS.min(self.max_steps).min(left) };
        let lanes = lanes.max(1) as f64;
        let budget = (self.target_ms - fixed * lanes).max(per_step * lanes);
        let fit = (budget / (per_step * lanes)).floor() as usize;
        let cap = match (self.hardware, self.last) {
            (true, Some(l)) => l.steps * MAX_GROWTH,
            _ => usize::MAX,
        };
        let steps = fit.clamp(1, cap).min(self.max_steps);
        if !self.hardware && steps < left && self.max_steps >= left {
            // all at once when that stays within the slack
            let all_ms = (fixed + per_step * left as f64) * lanes;
            if all_ms <= SOFTWARE_SLACK * self.target_ms {
                return left;
            }
        }
        // the steps left, spread evenly over the dispatches they need
        let dispatches = left.div_ceil(steps);
        left.div_ceil(dispatches)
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
        let far = 1 << 30;
        let mut p = Pacer::new(2000.0, usize::MAX, false, None);
        assert_eq!(p.next(lanes, far), FIRST_DISPATCH_STEPS);
        assert_eq!(p.next(lanes, 5), 5);
        p.record(16, lanes, time(16, lanes));
        // one sample: all of it taken as per-step, so the estimate is short
        let second = p.next(lanes, far);
        assert!(second > 16 && time(second, lanes) < 2000.0, "{second}");
        p.record(second, lanes, time(second, lanes));
        // two: the fixed cost is known and the next dispatch takes the target to a step
        let third = p.next(lanes, far);
        assert!((time(third, lanes) - 2000.0).abs() <= time(1, lanes) - time(0, lanes) + 1e-9, "{third}");
        // the model is per lane: a chunk of a tenth of the lanes gets the steps of its target
        let small = p.next(lanes / 10, far);
        assert!((time(small, lanes / 10) - 2000.0).abs() <= 1.0, "{small}");
        // the steps left: all at once within the slack, else spread evenly
        let within = (third as f64 * 1.2) as usize;
        assert_eq!(p.next(lanes, within), within);
        let two = third * 2 - 10;
        assert_eq!(p.next(lanes, two), two.div_ceil(2));
        // the fitted model seeds the next run: its first dispatch already takes the target
        let mut q = Pacer::new(2000.0, usize::MAX, false, p.model());
        assert_eq!(q.next(lanes, far), third);
        // until two dispatches of its own replace it (here on a device twice as slow)
        q.record(third, lanes, 2.0 * time(third, lanes));
        assert_eq!(q.next(lanes, far), third, "one sample: still the prior");
        q.record(100, lanes, 2.0 * time(100, lanes));
        let slow = q.next(lanes, far);
        assert!((2.0 * time(slow, lanes) - 2000.0).abs() <= 2.0 * (time(1, lanes) - time(0, lanes)) + 1e-9, "{slow}");
    }

    #[test]
    fn hardware_grows_at_most_eightfold_and_the_cap_holds() {
        let far = 1 << 30;
        let mut p = Pacer::new(100.0, 500, true, None);
        p.record(16, 1000, 0.01);
        assert_eq!(p.next(1000, far), 16 * MAX_GROWTH);
        // no slack on hardware: a dispatch never runs past the target to finish
        let mut h = Pacer::new(100.0, usize::MAX, true, None);
        h.record(100, 1000, 100.0);
        assert_eq!(h.next(1000, 110), 55);
        let mut q = Pacer::new(1e9, 500, false, None);
        q.record(16, 1000, 0.01);
        assert_eq!(q.next(1000, far), 500);
        assert_eq!(q.next(1000, 501), 251, "the cap, spread evenly");
        // an inconsistent pair (slower for fewer steps) falls back to the last dispatch alone
        let mut r = Pacer::new(100.0, usize::MAX, false, None);
        r.record(100, 10, 50.0);
        r.record(200, 10, 40.0);
        assert_eq!(r.next(10, far), 500);
        // a prior that is no model is ignored
        assert_eq!(Pacer::new(100.0, 99, false, Some((f64::NAN, 1.0))).next(10, far), FIRST_DISPATCH_STEPS);
    }
}
