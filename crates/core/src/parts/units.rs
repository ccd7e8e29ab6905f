//! Units and physiological limits every part shares: one place for each fact.

/// µU/min per U/h: 1 U/h = 10^6 µU / 60 min.
pub const UU_PER_MIN_PER_U_PER_H: f64 = 1.0e6 / 60.0;

/// mg per g.
pub const MG_PER_G: f64 = 1000.0;

/// Physiological box: a lane whose glucose leaves (0, GLUCOSE_MAX_MG_DL] is marked diverged.
pub const GLUCOSE_MAX_MG_DL: f64 = 10_000.0;
/// Insulin states below minus this (in each state's unit) are not rounding: diverged.
pub const INSULIN_NEG_TOL: f64 = 1.0e-6;
