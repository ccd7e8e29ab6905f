//! The IVP model's parameters and operating point (docs/MODEL.md): one place for each fact.

use crate::parts::units::{MG_PER_G, UU_PER_MIN_PER_U_PER_H};
use serde::Serialize;

/// Plant parameters of one patient (nominal or perturbed). Units: p1, p2, p4, p5 in 1/min; p3 in
/// 1/min² per µU/mL (= p2·SI); p6 in (µU/mL)/µU (= 1/(tau1·CI)); egp in mg/dL/min; vg_dl in dL.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct Params {
    pub p1: f64,
    pub p2: f64,
    pub p3: f64,
    pub p4: f64,
    pub p5: f64,
    pub egp: f64,
    pub p6: f64,
    pub vg_dl: f64,
}

/// The names of the parameters a `[variability]` table may perturb, in sampling order. The order
/// is part of the random-stream contract: changing it changes every sampled lane.
pub const PARAM_NAMES: [&str; 8] = ["p1", "p2", "p3", "p4", "p5", "egp", "p6", "vg"];

impl Params {
    /// The parameters as an array in `PARAM_NAMES` order.
    pub fn to_array(&self) -> [f64; 8] {
        [self.p1, self.p2, self.p3, self.p4, self.p5, self.egp, self.p6, self.vg_dl]
    }

    pub fn from_array(a: [f64; 8]) -> Self {
        Params { p1: a[0], p2: a[1], p3: a[2], p4: a[3], p5: a[4], egp: a[5], p6: a[6], vg_dl: a[7] }
    }

    /// Glucose with no insulin at all, mg/dL: x1' = 0 with x2 = 0 gives EGP/p1.
    pub fn zero_insulin_equilibrium(&self) -> f64 {
        self.egp / self.p1
    }

    /// mg/dL added to d1 per gram of carbohydrate: A_G · 1000 / VG.
    pub fn meal_gain(&self, bioavailability: f64) -> f64 {
        bioavailability * MG_PER_G / self.vg_dl
    }

    /// The steady state at glucose `g` (mg/dL) with no meal: see [`OperatingPoint`].
    pub fn operating_point(&self, g: f64) -> OperatingPoint {
        let x2 = self.egp / g - self.p1;
        let x3 = self.p2 * x2 / self.p3;
        let u_b = self.p5 * x3 / self.p6;
        OperatingPoint { x: [g, x2, x3, x3], u_b }
    }
}

/// The operating point x* = [G*, x2*, x3*, x4*] at a target glucose G* and its basal infusion u_b
/// (µU/min): x2* = EGP/G* − p1, x3* = x4* = p2 x2*/p3, u_b = p5 x4*/p6 (docs/MODEL.md, "Controller").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct OperatingPoint {
    pub x: [f64; 4],
    pub u_b: f64,
}

impl OperatingPoint {
    pub fn basal_u_per_h(&self) -> f64 {
        self.u_b / UU_PER_MIN_PER_U_PER_H
    }
}

/// The paper's initial state [x1, x2, x3, x4] (Scenario 1), where the model's `initial` is silent.
pub const DEFAULT_INITIAL: [f64; 4] = [120.0, 0.01, 1.0, 1.0];

/// Relative half-widths of the uniform parameter factors, in [`PARAM_NAMES`] order.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct Variability {
    pub p1: f64,
    pub p2: f64,
    pub p3: f64,
    pub p4: f64,
    pub p5: f64,
    pub egp: f64,
    pub p6: f64,
    pub vg: f64,
}

impl Variability {
    pub fn to_array(&self) -> [f64; 8] {
        [self.p1, self.p2, self.p3, self.p4, self.p5, self.egp, self.p6, self.vg]
    }

    pub fn from_array(a: [f64; 8]) -> Self {
        Variability { p1: a[0], p2: a[1], p3: a[2], p4: a[3], p5: a[4], egp: a[5], p6: a[6], vg: a[7] }
    }
}
