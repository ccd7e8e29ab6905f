//! `[circadian]`: the daily profile of insulin sensitivity (a sinusoid or a piecewise-linear
//! curve over the day) and the per-lane variability of its amplitude, as written, checked and
//! resolved; [`Circadian::profile_at`] is the profile's one definition (the engines' per-step
//! table, `sim::circadian`, samples it).

use super::check::Ctx;
use super::limits::{
    CIRCADIAN_FACTOR_RANGE, DAY_MIN, MAX_CIRCADIAN_AMPLITUDE, MAX_CIRCADIAN_AMPLITUDE_CV, MAX_CIRCADIAN_POINTS,
};
use crate::error::{TrialError, num};
use serde::{Deserialize, Serialize};

/// `[circadian]` as written: either `amplitude` (with `peak_time_min`) or `points`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircadianFile {
    /// The sinusoid's relative amplitude: the factor is 1 + amplitude × cos(2π (t − peak) / day).
    pub amplitude: Option<f64>,
    /// Minutes after midnight at which the sinusoid's factor is largest [default 0].
    pub peak_time_min: Option<f64>,
    /// The piecewise-linear profile: its factors at times of day, joined by straight lines,
    /// the last to the first across midnight.
    pub points: Option<Vec<CircadianPointFile>>,
    /// The relative standard deviation of a lane's amplitude (normal, the lane's scale never
    /// below 0) [default 0].
    pub amplitude_cv: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircadianPointFile {
    pub time_min: f64,
    pub factor: f64,
}

/// The daily profile p(t) of the sensitivity factor, t in minutes after midnight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// p(t) = 1 + amplitude · cos(2π (t − peak_time_min) / 1440).
    Sinusoid { amplitude: f64, peak_time_min: f64 },
    /// (time of day in min, factor), times strictly increasing in [0, 1440); p is linear between
    /// consecutive points and from the last to the first one's time on the next day.
    Points(Vec<(f64, f64)>),
}

/// A resolved `[circadian]`: lane k's sensitivity at time t is the model's times
/// max(0, 1 + s_k (p(t) − 1)), with s_k = max(0, 1 + amplitude_cv · z_k) (docs/MODEL.md,
/// "Circadian insulin sensitivity").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Circadian {
    pub profile: Profile,
    pub amplitude_cv: f64,
}

impl Circadian {
    /// The profile p(t) at `t_min` minutes after the trial's start (the start is midnight).
    pub fn profile_at(&self, t_min: f64) -> f64 {
        let t = t_min.rem_euclid(DAY_MIN);
        match &self.profile {
            Profile::Sinusoid { amplitude, peak_time_min } => {
                1.0 + amplitude * (std::f64::consts::TAU * (t - peak_time_min) / DAY_MIN).cos()
            }
            Profile::Points(p) => {
                // the segment [a, b) that holds t, b the next point (the first, a day later, after the last)
                let n = p.len();
                let j = p.iter().rposition(|&(pt, _)| pt <= t).unwrap_or(n - 1);
                let (ta, fa) = p[j];
                let (tb, fb) = p[(j + 1) % n];
                let ta = if ta > t { ta - DAY_MIN } else { ta };
                let tb = if tb <= ta { tb + DAY_MIN } else { tb };
                if n == 1 { fa } else { fa + (fb - fa) * (t - ta) / (tb - ta) }
            }
        }
    }

    /// The profile's smallest and largest factor over a day (at its points, or 1 ∓ amplitude).
    pub fn profile_range(&self) -> (f64, f64) {
        match &self.profile {
            Profile::Sinusoid { amplitude, .. } => (1.0 - amplitude, 1.0 + amplitude),
            Profile::Points(p) => {
                p.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, f)| (lo.min(f), hi.max(f)))
            }
        }
    }
}

/// Checks `[circadian]` (a trial whose step divides a day): exactly one profile form, every
/// number in its range, the points' times increasing within the day.
pub fn resolve(cx: &Ctx, raw: Option<CircadianFile>, dt: f64) -> Result<Option<Circadian>, TrialError> {
    let Some(raw) = raw else {
        return Ok(None);
    };
    cx.on_grid("dt_min", DAY_MIN, dt).map_err(|_| {
        cx.err(
            "dt_min",
            format!("expected a step that divides a day ({DAY_MIN} min) with [circadian], found {}", num(dt)),
        )
    })?;
    let cv =
        cx.within("circadian.amplitude_cv", raw.amplitude_cv.unwrap_or(0.0), (0.0, MAX_CIRCADIAN_AMPLITUDE_CV), "")?;
    let profile = match (raw.amplitude, raw.points) {
        (Some(a), None) => {
            let amplitude = cx.within("circadian.amplitude", a, (0.0, MAX_CIRCADIAN_AMPLITUDE), "")?;
            let peak = raw.peak_time_min.unwrap_or(0.0);
            if !(peak.is_finite() && (0.0..DAY_MIN).contains(&peak)) {
                return Err(cx.err(
                    "circadian.peak_time_min",
                    format!("expected a time of day in [0, {DAY_MIN}) min after midnight, found {}", num(peak)),
                ));
            }
            Profile::Sinusoid { amplitude, peak_time_min: peak }
        }
        (None, Some(points)) => {
            if raw.peak_time_min.is_some() {
                return Err(cx.err(
                    "circadian.peak_time_min",
                    "expected no peak_time_min with points (it belongs to amplitude)",
                ));
            }
            if points.is_empty() || points.len() > MAX_CIRCADIAN_POINTS {
                return Err(cx.err(
                    "circadian.points",
                    format!("expected 1 to {MAX_CIRCADIAN_POINTS} points, found {}", points.len()),
                ));
            }
            let mut out = Vec::with_capacity(points.len());
            for (i, p) in points.iter().enumerate() {
                let t = p.time_min;
                if !(t.is_finite() && (0.0..DAY_MIN).contains(&t)) {
                    return Err(cx.err(
                        format!("circadian.points[{i}].time_min"),
                        format!("expected a time of day in [0, {DAY_MIN}) min after midnight, found {}", num(t)),
                    ));
                }
                if let Some(&(prev, _)) = out.last()
                    && t <= prev
                {
                    return Err(cx.err(
                        format!("circadian.points[{i}].time_min"),
                        format!("expected times in increasing order, found {} after {}", num(t), num(prev)),
                    ));
                }
                let f = cx.within(&format!("circadian.points[{i}].factor"), p.factor, CIRCADIAN_FACTOR_RANGE, "")?;
                out.push((t, f));
            }
            Profile::Points(out)
        }
        (Some(_), Some(_)) => {
            return Err(cx.err("circadian", "expected either amplitude (a sinusoid) or points, not both"));
        }
        (None, None) => {
            return Err(cx.err(
                "circadian",
                "expected a profile: amplitude (with peak_time_min, a sinusoid) or points (piecewise linear)",
            ));
        }
    };
    Ok(Some(Circadian { profile, amplitude_cv: cv }))
}
