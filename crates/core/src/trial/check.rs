//! The range and text checks of trial fields, shared by `resolve` and the parts' own tables:
//! each rejection names the file and the field.

use super::limits::MAX_STEPS;
use crate::error::{TrialError, num};
use std::path::Path;

/// The checks every trial field goes through, each naming the file and the field it rejects.
#[derive(Clone, Copy)]
pub struct Ctx<'a> {
    pub path: &'a Path,
}

impl Ctx<'_> {
    pub fn err(&self, field: impl Into<String>, message: impl Into<String>) -> TrialError {
        TrialError::Invalid { path: self.path.to_path_buf(), field: field.into(), message: message.into() }
    }

    pub fn positive(&self, field: &str, v: f64) -> Result<f64, TrialError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a finite number > 0, found {}", num(v))))
        }
    }

    /// A number in (0, max].
    pub fn positive_max(&self, field: &str, v: f64, max: f64, unit: &str) -> Result<f64, TrialError> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a number in (0, {}]{unit}, found {}", num(max), num(v))))
        }
    }

    /// A number in [lo, hi].
    pub fn within(&self, field: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<f64, TrialError> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a number in [{}, {}]{unit}, found {}", num(lo), num(hi), num(v))))
        }
    }

    /// A finite number with |v| <= max.
    pub fn finite_abs(&self, field: &str, v: f64, max: f64) -> Result<f64, TrialError> {
        if v.is_finite() && v.abs() <= max {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a finite number with |value| <= {}, found {}", num(max), num(v))))
        }
    }

    /// Text of at most `max` characters with no control characters (newlines and tabs allowed
    /// where `multiline`).
    pub fn text(&self, field: &str, s: &str, max: usize, multiline: bool) -> Result<(), TrialError> {
        let n = s.chars().count();
        if n > max {
            return Err(self.err(field, format!("expected at most {max} characters, found {n}")));
        }
        if let Some(c) = s.chars().find(|&c| c.is_control() && !(multiline && (c == '\n' || c == '\t'))) {
            return Err(self.err(field, format!("expected no control characters, found {:?}", c)));
        }
        Ok(())
    }

    /// `v / dt` as a whole number of steps, or an error saying the value is off the dt grid.
    pub fn on_grid(&self, field: &str, v: f64, dt: f64) -> Result<usize, TrialError> {
        let k = (v / dt).round();
        if !(k.is_finite() && k <= MAX_STEPS as f64) {
            return Err(self.err(
                field,
                format!(
                    "expected at most {MAX_STEPS} steps of dt_min = {}, found {} (= {} dt)",
                    num(dt),
                    num(v),
                    num(v / dt)
                ),
            ));
        }
        if (v / dt - k).abs() > 1e-9 * k.max(1.0) {
            return Err(self.err(
                field,
                format!("expected a multiple of dt_min = {}, found {} (= {} dt)", num(dt), num(v), num(v / dt)),
            ));
        }
        Ok(k as usize)
    }
}
