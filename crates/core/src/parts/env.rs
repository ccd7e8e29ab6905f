//! What a part may know of the trial and cohort around it, as plain values ([`Env`]), and the
//! trial-wide values parts share: the meal model, the carbohydrate-counting error, initial-value
//! distributions. Parts never see the trial itself.

use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use std::fmt;

/// Default carbohydrate bioavailability A_G (Hovorka). The paper's literal "Bio = 71" (mg/dL/min
/// per gram, about 10x too much glucose) is available by setting `bioavailability` and `vg_dl`
/// accordingly; see docs/MODEL.md.
pub const DEFAULT_BIOAVAILABILITY: f64 = 0.8;
/// Default time-to-maximum of the gut absorption, min (the paper).
pub const DEFAULT_TMAX_MIN: f64 = 43.0;

/// One cohort's surroundings, for its parts' per-cohort, per-lane and initial values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Env {
    pub seed: u64,
    /// The cohort's index in the trial: the key of its lanes' random streams.
    pub cohort: usize,
    pub lanes: usize,
    /// Lanes repeat the first `patients` virtual patients (`Cohort::patients`).
    pub patients: Option<usize>,
    pub dt_min: f64,
    pub control_period_min: f64,
    pub target_mg_dl: f64,
    /// The cohort's pump maximum, U/h and µU/min.
    pub u_max_u_per_h: f64,
    pub u_max_uu_per_min: f64,
    pub meal_model: MealModel,
}

impl Env {
    /// How many different virtual patients the cohort's lanes are.
    pub fn patient_count(&self) -> usize {
        self.patients.unwrap_or(self.lanes).min(self.lanes)
    }
}

/// The gut's absorption and the counting error of announced meals, the same for every cohort.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
pub struct MealModel {
    pub bioavailability: f64,
    pub tmax_min: f64,
    /// The per-lane carbohydrate-counting error of announced meals (absent when exact, so the
    /// hash of a trial without one is what it was before the field moved here).
    #[serde(default, skip_serializing_if = "CarbCount::is_exact")]
    pub carb_count: CarbCount,
}

/// The per-lane relative error of counting an announced meal's carbohydrate: each lane
/// announces `(1 + e) × carbs` for every meal, e drawn once per lane (stream
/// `random::CARB_COUNT`), and never below 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CarbCount {
    /// Counted exactly.
    #[default]
    Exact,
    /// e uniform in [−half_width, half_width].
    Uniform { half_width: f64 },
    /// e normal with mean 0 and this standard deviation.
    Normal { sd: f64 },
}

impl CarbCount {
    pub fn is_exact(&self) -> bool {
        *self == CarbCount::Exact
    }

    /// Lane `lane`'s factor 1 + e (at least 0) in cohort `cohort` of a trial seeded `seed`.
    pub fn factor(&self, seed: u64, cohort: usize, lane: usize) -> f64 {
        use crate::sim::random::{CARB_COUNT, normal_f64, uniform_f64};
        let e = match *self {
            CarbCount::Exact => 0.0,
            CarbCount::Uniform { half_width } => {
                half_width * (2.0 * uniform_f64(seed, cohort, lane, CARB_COUNT, 0) - 1.0)
            }
            CarbCount::Normal { sd } => sd * normal_f64(seed, cohort, lane, CARB_COUNT, 0),
        };
        (1.0 + e).max(0.0)
    }
}

/// A resolved initial value of one plant state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dist {
    Fixed(f64),
    Uniform { lo: f64, hi: f64 },
}

impl Dist {
    /// The value at u in [0, 1).
    pub fn at(&self, u: f64) -> f64 {
        match *self {
            Dist::Fixed(v) => v,
            Dist::Uniform { lo, hi } => lo + (hi - lo) * u,
        }
    }
    /// The nominal value: the number, or the midpoint of the range.
    pub fn nominal(&self) -> f64 {
        self.at(0.5)
    }
}

/// One initial value as written: a number, `{ uniform = [lo, hi] }`, or `"steady"` (the cohort's
/// operating point for that state).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum InitialValue {
    Fixed(f64),
    Uniform(f64, f64),
    Steady,
}

impl InitialValue {
    /// The resolved distribution, `steady` being the value at the operating point.
    pub fn resolve(self, steady: f64) -> Dist {
        match self {
            InitialValue::Fixed(x) => Dist::Fixed(x),
            InitialValue::Uniform(lo, hi) => Dist::Uniform { lo, hi },
            InitialValue::Steady => Dist::Fixed(steady),
        }
    }
}

impl<'de> Deserialize<'de> for InitialValue {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = InitialValue;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number, { uniform = [lo, hi] } or \"steady\"")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<Self::Value, E> {
                Ok(InitialValue::Fixed(v))
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<Self::Value, E> {
                Ok(InitialValue::Fixed(v as f64))
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<Self::Value, E> {
                Ok(InitialValue::Fixed(v as f64))
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Self::Value, E> {
                match v {
                    "steady" => Ok(InitialValue::Steady),
                    _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
                }
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut range: Option<[f64; 2]> = None;
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "uniform" if range.is_none() => {
                            let v: Vec<f64> = map.next_value()?;
                            let n = v.len();
                            range = Some(
                                v.try_into()
                                    .map_err(|_| de::Error::invalid_length(n, &"[lo, hi]: exactly 2 numbers"))?,
                            );
                        }
                        "uniform" => return Err(de::Error::duplicate_field("uniform")),
                        other => return Err(de::Error::unknown_field(other, &["uniform"])),
                    }
                }
                let [lo, hi] = range.ok_or_else(|| de::Error::missing_field("uniform"))?;
                Ok(InitialValue::Uniform(lo, hi))
            }
        }
        d.deserialize_any(V)
    }
}
