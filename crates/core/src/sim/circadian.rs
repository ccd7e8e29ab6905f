//! The circadian profile in the engines' form (`[circadian]`, `trial::circadian`): its deviation
//! p − 1 at the middle of every step of a day, a lane's amplitude scale from its counter-based
//! stream (`random::CIRCADIAN`, so the same for any lane count, chunking and backend) and the
//! factor that multiplies the model's sensitivity over a step (`Model::sensitize`).
//! WGSL twin: shaders/circadian.wgsl.

use crate::sim::random::{self, Uniform};
use crate::sim::real::Real;
use crate::trial::Trial;
use crate::trial::limits::DAY_MIN;

/// A trial's circadian profile on its step grid.
#[derive(Clone, Debug)]
pub struct CircadianTable<T> {
    /// p(t) − 1 at t = (j + ½) dt, j = 0 .. steps_per_day: the factor held over step j of a day
    /// (its midpoint, so the step's error is second order in dt).
    pub dev: Vec<T>,
    /// The relative standard deviation of a lane's amplitude.
    pub amplitude_cv: T,
    pub steps_per_day: u32,
}

impl CircadianTable<f64> {
    /// The trial's table; None when it has no `[circadian]`.
    pub fn new(trial: &Trial) -> Option<Self> {
        let c = trial.circadian.as_ref()?;
        let spd = (DAY_MIN / trial.dt_min).round() as u32;
        let dev = (0..spd).map(|j| c.profile_at((j as f64 + 0.5) * trial.dt_min) - 1.0).collect();
        Some(CircadianTable { dev, amplitude_cv: c.amplitude_cv, steps_per_day: spd })
    }

    pub fn cast<T: Real>(&self) -> CircadianTable<T> {
        CircadianTable {
            dev: self.dev.iter().map(|&d| T::c(d)).collect(),
            amplitude_cv: T::c(self.amplitude_cv),
            steps_per_day: self.steps_per_day,
        }
    }
}

impl<T: Real + Uniform> CircadianTable<T> {
    /// Lane `lane`'s (its patient's) amplitude scale in cohort `cohort` under `key`.
    /// WGSL twin: `circadian_lane_scale`.
    #[inline(always)]
    pub fn lane_scale(&self, key: [u32; 2], cohort: u32, lane: u32) -> T {
        circadian_scale(self.amplitude_cv, random::normal_at(key, cohort, lane, random::CIRCADIAN, 0))
    }
}

/// A lane's amplitude scale from its standard normal deviate `z`: max(0, 1 + cv z).
/// WGSL twin: `circadian_scale`.
#[inline(always)]
pub fn circadian_scale<T: Real>(cv: T, z: T) -> T {
    cv.fma(z, T::ONE).max(T::ZERO)
}

/// The factor on the sensitivity of a lane of amplitude scale `scale` over a step whose profile
/// deviation is `dev`: max(0, 1 + scale · dev) (exactly 1 where dev = 0).
/// WGSL twin: `circadian_factor`.
#[inline(always)]
pub fn circadian_factor<T: Real>(scale: T, dev: T) -> T {
    scale.fma(dev, T::ONE).max(T::ZERO)
}
