//! Raw trial file → resolved [`Trial`]: defaults, range and grid checks, built-in subjects, the
//! operating point and the RK4 stability limit. Every rejection names the field.

use super::file::ReferenceFile;
use super::file::{CohortFile, InitialValue, TrialFile};
use super::limits::*;
use super::{Cohort, Dist, Meal, MealModel, Overrides, Reference, Trial, Variability, default_reference_note};
use crate::error::{TrialError, num};
use crate::metrics::METRIC_NAMES;
use crate::model::{DEFAULT_BIOAVAILABILITY, DEFAULT_TMAX_MIN, GLUCOSE_MAX_MG_DL, Params, UU_PER_MIN_PER_U_PER_H};
use crate::stability;
use crate::subjects;
use std::path::Path;

/// The paper's initial state [x1, x2, x3, x4] (Scenario 1), used where `[initial]` is silent.
pub const DEFAULT_INITIAL: [f64; 4] = [120.0, 0.01, 1.0, 1.0];
pub const DEFAULT_DURATION_MIN: f64 = 1440.0;
pub const DEFAULT_DT_MIN: f64 = 1.0;
pub const DEFAULT_SAMPLE_PERIOD_MIN: f64 = 5.0;

struct Ctx<'a> {
    path: &'a Path,
}

impl Ctx<'_> {
    fn err(&self, field: impl Into<String>, message: impl Into<String>) -> TrialError {
        TrialError::Invalid { path: self.path.to_path_buf(), field: field.into(), message: message.into() }
    }

    fn positive(&self, field: &str, v: f64) -> Result<f64, TrialError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a finite number > 0, found {}", num(v))))
        }
    }

    /// A number in (0, max].
    fn positive_max(&self, field: &str, v: f64, max: f64, unit: &str) -> Result<f64, TrialError> {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a number in (0, {}]{unit}, found {}", num(max), num(v))))
        }
    }

    /// A number in [lo, hi].
    fn within(&self, field: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<f64, TrialError> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a number in [{}, {}]{unit}, found {}", num(lo), num(hi), num(v))))
        }
    }

    /// A finite number with |v| <= max.
    fn finite_abs(&self, field: &str, v: f64, max: f64) -> Result<f64, TrialError> {
        if v.is_finite() && v.abs() <= max {
            Ok(v)
        } else {
            Err(self.err(field, format!("expected a finite number with |value| <= {}, found {}", num(max), num(v))))
        }
    }

    /// Text of at most `max` characters with no control characters (newlines and tabs allowed
    /// where `multiline`).
    fn text(&self, field: &str, s: &str, max: usize, multiline: bool) -> Result<(), TrialError> {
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
    fn on_grid(&self, field: &str, v: f64, dt: f64) -> Result<usize, TrialError> {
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

pub fn resolve(path: &Path, raw: TrialFile, ov: &Overrides) -> Result<Trial, TrialError> {
    let cx = Ctx { path };
    check_name(&cx, &raw.name)?;
    cx.text("description", &raw.description, MAX_TEXT_CHARS, true)?;
    let dt = cx.within("dt_min", raw.dt_min.unwrap_or(DEFAULT_DT_MIN), (MIN_DT_MIN, MAX_DT_MIN), " min")?;
    let duration = cx.positive("duration_min", raw.duration_min.unwrap_or(DEFAULT_DURATION_MIN))?;
    let steps = cx.on_grid("duration_min", duration, dt)?;
    if steps == 0 {
        return Err(cx.err(
            "duration_min",
            format!("expected at least one step of dt_min = {}, found {}", num(dt), num(duration)),
        ));
    }
    let control = cx.positive("control_period_min", raw.control_period_min.unwrap_or(dt))?;
    let sample = cx.positive("sample_period_min", raw.sample_period_min.unwrap_or(DEFAULT_SAMPLE_PERIOD_MIN))?;
    let control_every = cx.on_grid("control_period_min", control, dt)?;
    let sample_every = cx.on_grid("sample_period_min", sample, dt)?;
    if control_every == 0 || control_every > steps {
        return Err(cx.err("control_period_min", "expected a period between dt_min and duration_min"));
    }
    let samples_per_lane = steps.div_ceil(sample_every.max(1));
    if sample_every == 0 || samples_per_lane < 2 {
        return Err(cx.err(
            "sample_period_min",
            format!(
                "expected a period that gives at least 2 glucose samples in duration_min = {duration}, found {sample}"
            ),
        ));
    }

    let meal_model = MealModel {
        bioavailability: cx.positive_max(
            "meal_model.bioavailability",
            raw.meal_model.bioavailability.unwrap_or(DEFAULT_BIOAVAILABILITY),
            1.0,
            "",
        )?,
        tmax_min: cx.positive_max(
            "meal_model.tmax_min",
            raw.meal_model.tmax_min.unwrap_or(DEFAULT_TMAX_MIN),
            MAX_TMAX_MIN,
            " min",
        )?,
    };

    if raw.meals.len() > MAX_MEALS {
        return Err(cx.err("meals", format!("expected at most {MAX_MEALS} meals, found {}", raw.meals.len())));
    }
    let mut meals = Vec::with_capacity(raw.meals.len());
    for (i, m) in raw.meals.iter().enumerate() {
        let f = |k: &str| format!("meals[{i}].{k}");
        let t = m.time_min;
        if !(t.is_finite() && (0.0..duration).contains(&t)) {
            return Err(
                cx.err(f("time_min"), format!("expected a time in [0, {}) min, found {}", num(duration), num(t)))
            );
        }
        let step = cx.on_grid(&f("time_min"), t, dt)?;
        let carbs = cx.within(&f("carbs_g"), m.carbs_g, (0.0, MAX_CARBS_G), " g")?;
        meals.push(Meal { time_min: t, carbs_g: carbs, step });
    }
    meals.sort_by_key(|m| m.step);

    let v = &raw.variability;
    let var = Variability {
        p1: half_width(&cx, "p1", v.p1)?,
        p2: half_width(&cx, "p2", v.p2)?,
        p3: half_width(&cx, "p3", v.p3)?,
        p4: half_width(&cx, "p4", v.p4)?,
        p5: half_width(&cx, "p5", v.p5)?,
        egp: half_width(&cx, "egp", v.egp)?,
        p6: half_width(&cx, "p6", v.p6)?,
        vg: half_width(&cx, "vg", v.vg)?,
    };

    let init = &raw.initial;
    let initial_raw = [
        ("initial.x1_mg_dl", init.x1_mg_dl, DEFAULT_INITIAL[0]),
        ("initial.x2_per_min", init.x2_per_min, DEFAULT_INITIAL[1]),
        ("initial.x3_uU_ml", init.x3_uU_ml, DEFAULT_INITIAL[2]),
        ("initial.x4_uU_ml", init.x4_uU_ml, DEFAULT_INITIAL[3]),
    ];
    for (field, value, _) in &initial_raw {
        if let Some(v) = value {
            check_initial(&cx, field, *v)?;
        }
    }

    if raw.cohorts.is_empty() || raw.cohorts.len() > MAX_COHORTS {
        return Err(
            cx.err("cohorts", format!("expected 1 to {MAX_COHORTS} [[cohorts]] tables, found {}", raw.cohorts.len()))
        );
    }
    let mut cohorts = Vec::with_capacity(raw.cohorts.len());
    for (index, c) in raw.cohorts.iter().enumerate() {
        cohorts.push(resolve_cohort(&cx, index, c, &initial_raw, dt, &meal_model, ov)?);
    }

    let total: usize = cohorts.iter().map(|c| c.lanes).sum();
    if total > MAX_TOTAL_LANES {
        let field = if ov.lanes.is_some() { "--lanes".to_string() } else { "cohorts[*].lanes".to_string() };
        return Err(cx.err(
            field,
            format!(
                "expected at most {MAX_TOTAL_LANES} lanes in all (a run holds about 600 bytes per lane in memory), found {total} in {} cohorts",
                cohorts.len()
            ),
        ));
    }
    let certified = cohorts.iter().all(|c| c.certificate.is_some());
    let reference = raw.reference.map(|r| resolve_reference(&cx, r, cohorts.len(), certified)).transpose()?;

    Ok(Trial {
        source: path.display().to_string(),
        name: raw.name,
        description: raw.description,
        seed: check_seed(&cx, ov.seed, raw.seed)?,
        duration_min: duration,
        dt_min: dt,
        control_period_min: control,
        sample_period_min: sample,
        steps,
        control_every,
        sample_every,
        samples_per_lane,
        meal_model,
        meals,
        variability: var,
        cohorts,
        reference,
    })
}

/// A recorded certificate: a glucose range 0 < lo < hi and finite rates.
fn check_certificate(cx: &Ctx, index: usize, c: &CohortFile) -> Result<Option<super::CertificateFile>, TrialError> {
    let Some(cert) = &c.certificate else { return Ok(None) };
    let f = |k: &str| format!("cohorts[{index}].certificate.{k}");
    let [lo, hi] = cert.glucose_range_mg_dl;
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo < hi && hi <= GLUCOSE_MAX_MG_DL) {
        return Err(cx.err(
            f("glucose_range_mg_dl"),
            format!(
                "expected [lo, hi] with 0 < lo < hi <= {GLUCOSE_MAX_MG_DL} mg/dL, found [{}, {}]",
                num(lo),
                num(hi)
            ),
        ));
    }
    cx.finite_abs(&f("observer_rate_per_min"), cert.observer_rate_per_min, MAX_RATE_ABS_PER_MIN)?;
    cx.finite_abs(&f("controller_rate_per_min"), cert.controller_rate_per_min, MAX_RATE_ABS_PER_MIN)?;
    cx.text(&f("designed_by"), &cert.designed_by, MAX_TEXT_CHARS, false)?;
    Ok(Some(cert.clone()))
}

/// `[reference]`: one table per cohort, known metric names, finite values.
fn resolve_reference(cx: &Ctx, r: ReferenceFile, cohorts: usize, certified: bool) -> Result<Reference, TrialError> {
    if r.cohorts.len() != cohorts {
        return Err(cx.err(
            "reference.cohorts",
            format!("expected one table per cohort ({cohorts}), found {}", r.cohorts.len()),
        ));
    }
    cx.text("reference.source", &r.source, MAX_TEXT_CHARS, true)?;
    if let Some(note) = &r.note {
        cx.text("reference.note", note, MAX_TEXT_CHARS, true)?;
    }
    let mut out = Vec::with_capacity(cohorts);
    for (i, table) in r.cohorts.into_iter().enumerate() {
        let mut row = Vec::with_capacity(table.len());
        for (name, v) in table {
            let field = format!("reference.cohorts[{i}].{name}");
            if !METRIC_NAMES.contains(&name.as_str()) {
                return Err(cx.err(field, format!("expected a metric name, one of {}", METRIC_NAMES.join(", "))));
            }
            // in the metrics' order, so tables list them alike
            row.push((name, cx.finite_abs(&field, v, MAX_REFERENCE_ABS)?));
        }
        row.sort_by_key(|(n, _)| METRIC_NAMES.iter().position(|m| m == n));
        out.push(row);
    }
    Ok(Reference { source: r.source, note: r.note.unwrap_or_else(|| default_reference_note(certified)), cohorts: out })
}

fn half_width(cx: &Ctx, name: &str, v: Option<f64>) -> Result<f64, TrialError> {
    let v = v.unwrap_or(0.0);
    if v.is_finite() && (0.0..1.0).contains(&v) {
        Ok(v)
    } else {
        Err(cx
            .err(format!("variability.{name}"), format!("expected a relative half-width in [0, 1), found {}", num(v))))
    }
}

/// Range checks of one `[initial]` value: glucose in (0, 10 000] mg/dL, x2 in [0, 10] /min, x3
/// and x4 in [0, 10 000] µU/mL.
fn check_initial(cx: &Ctx, field: &str, v: InitialValue) -> Result<(), TrialError> {
    let glucose = field.ends_with("x1_mg_dl");
    let max = if glucose {
        GLUCOSE_MAX_MG_DL
    } else if field.ends_with("x2_per_min") {
        MAX_X2_PER_MIN
    } else {
        MAX_INSULIN_UU_ML
    };
    let ok = |x: f64| x.is_finite() && x <= max && if glucose { x > 0.0 } else { x >= 0.0 };
    let expected = if glucose { format!("in (0, {}]", num(max)) } else { format!("in [0, {}]", num(max)) };
    match v {
        InitialValue::Steady => Ok(()),
        InitialValue::Fixed(x) if ok(x) => Ok(()),
        InitialValue::Fixed(x) => Err(cx.err(field, format!("expected a value {expected}, found {}", num(x)))),
        InitialValue::Uniform(lo, hi) if !(ok(lo) && ok(hi)) => {
            Err(cx.err(field, format!("expected uniform bounds {expected}, found [{}, {}]", num(lo), num(hi))))
        }
        InitialValue::Uniform(lo, hi) if lo > hi => {
            Err(cx.err(field, format!("expected uniform = [lo, hi] with lo <= hi, found [{}, {}]", num(lo), num(hi))))
        }
        InitialValue::Uniform(..) => Ok(()),
    }
}

fn resolve_cohort(
    cx: &Ctx,
    index: usize,
    c: &CohortFile,
    initial_raw: &[(&str, Option<InitialValue>, f64); 4],
    dt: f64,
    meal_model: &MealModel,
    ov: &Overrides,
) -> Result<Cohort, TrialError> {
    let f = |k: &str| format!("cohorts[{index}].{k}");
    let (subject, nominal) = match (c.subject, &c.params) {
        (Some(_), Some(_)) => {
            return Err(cx.err(f("subject"), "expected either `subject` or `params`, not both"));
        }
        (None, None) => {
            return Err(cx.err(f("subject"), "expected `subject = <built-in id>` or `params = { p1 = …, … }`"));
        }
        (Some(id), None) => {
            let known: Vec<String> = subjects::all().iter().map(|s| s.id.to_string()).collect();
            let s = u32::try_from(id).ok().and_then(subjects::get).ok_or_else(|| {
                cx.err(f("subject"), format!("expected a built-in subject id ({}), found {id}", known.join(", ")))
            })?;
            (Some(s.id), s.params)
        }
        (None, Some(p)) => {
            let g = |k: &str, v: f64, max: f64, unit: &str| cx.positive_max(&f(&format!("params.{k}")), v, max, unit);
            let params = Params {
                p1: g("p1", p.p1, MAX_RATE_PER_MIN, " /min")?,
                p2: g("p2", p.p2, MAX_RATE_PER_MIN, " /min")?,
                p3: g("p3", p.p3, MAX_P3, "")?,
                p4: g("p4", p.p4, MAX_RATE_PER_MIN, " /min")?,
                p5: g("p5", p.p5, MAX_RATE_PER_MIN, " /min")?,
                egp: g("egp_mg_dl_per_min", p.egp_mg_dl_per_min, MAX_EGP_MG_DL_PER_MIN, " mg/dL/min")?,
                p6: g("p6", p.p6, MAX_P6, "")?,
                vg_dl: cx.within(&f("params.vg_dl"), p.vg_dl, VG_RANGE_DL, " dL")?,
            };
            (None, params)
        }
    };
    let label = match (&c.label, subject) {
        (Some(l), _) => {
            cx.text(&f("label"), l, MAX_NAME_CHARS, false)?;
            if l.trim().is_empty() {
                return Err(cx.err(f("label"), "expected a non-empty label"));
            }
            l.clone()
        }
        (None, Some(id)) => format!("subject {id}"),
        (None, None) => format!("cohort {index}"),
    };

    let lanes = match ov.lanes {
        Some(n) if (1..=MAX_TOTAL_LANES).contains(&n) => n,
        Some(n) => {
            return Err(cx.err("--lanes", format!("expected a lane count in [1, {MAX_TOTAL_LANES}], found {n}")));
        }
        None if c.lanes > 0 && c.lanes as u64 <= MAX_TOTAL_LANES as u64 => c.lanes as usize,
        None => {
            return Err(
                cx.err(f("lanes"), format!("expected a lane count in [1, {MAX_TOTAL_LANES}], found {}", c.lanes))
            );
        }
    };

    let target = cx.within(&f("target_mg_dl"), c.target_mg_dl, TARGET_RANGE_MG_DL, " mg/dL")?;
    let g_eq = nominal.zero_insulin_equilibrium();
    if target >= g_eq {
        return Err(cx.err(
            f("target_mg_dl"),
            format!(
                "expected a target below the subject's zero-insulin equilibrium EGP/p1 = {g_eq:.1} mg/dL \
                 (at or above it the basal infusion would be <= 0), found {target}"
            ),
        ));
    }
    let u_max_u_per_h = cx.positive_max(&f("u_max_u_per_h"), c.u_max_u_per_h, MAX_PUMP_U_PER_H, " U/h")?;
    let u_max = u_max_u_per_h * UU_PER_MIN_PER_U_PER_H;
    let op = nominal.operating_point(target);
    if op.u_b > u_max {
        return Err(cx.err(
            f("u_max_u_per_h"),
            format!(
                "expected a pump maximum at or above the basal rate {:.3} U/h needed to hold {target} mg/dL, found {u_max_u_per_h}",
                op.basal_u_per_h()
            ),
        ));
    }
    for (k, v) in c.observer_gains.iter().enumerate() {
        cx.finite_abs(&format!("{}[{k}]", f("observer_gains")), *v, MAX_OBSERVER_GAIN)?;
    }
    for (k, v) in c.controller_gains.iter().enumerate() {
        cx.finite_abs(&format!("{}[{k}]", f("controller_gains")), *v, MAX_CONTROLLER_GAIN)?;
    }

    let mut initial = [Dist::Fixed(0.0); 4];
    for (j, (_, value, default)) in initial_raw.iter().enumerate() {
        initial[j] = match value.unwrap_or(InitialValue::Fixed(*default)) {
            InitialValue::Fixed(x) => Dist::Fixed(x),
            InitialValue::Uniform(lo, hi) => Dist::Uniform { lo, hi },
            InitialValue::Steady => Dist::Fixed(op.x[j]),
        };
    }
    let observer_initial = [initial[1].nominal(), initial[2].nominal(), initial[3].nominal()];

    let lin = stability::Linearization {
        nominal,
        op,
        inv_tmax: 1.0 / meal_model.tmax_min,
        l: c.observer_gains,
        k: c.controller_gains,
    };
    let rk4 = lin.rk4_limit().ok_or_else(|| {
        cx.err(
            f("controller_gains"),
            format!(
                "the eigenvalues of cohort {index}'s linearized closed loop at {target} mg/dL could not be computed \
                 with these observer and controller gains, so RK4's stability can't be checked; expected gains of a \
                 size the model can hold"
            ),
        )
    })?;
    if dt > rk4.max_dt_min {
        let blame = lin.blame();
        return Err(cx.err(
            "dt_min",
            format!(
                "dt_min = {dt} is outside RK4's stability region for cohort {index} ({label}): the linearized \
                 closed loop at {target} mg/dL has a mode at {} /min, so dt must be at most {:.4} min. {blame}",
                rk4.fastest, rk4.max_dt_min
            ),
        ));
    }
    Ok(Cohort {
        index,
        label,
        subject,
        nominal,
        lanes,
        target_mg_dl: target,
        u_max_u_per_h,
        u_max_uu_per_min: u_max,
        observer_gains: c.observer_gains,
        controller_gains: c.controller_gains,
        operating_point: op,
        initial,
        observer_initial,
        rk4,
        certificate: check_certificate(cx, index, c)?,
    })
}

/// The trial's name names its results folder: one path component of at most
/// [`MAX_NAME_CHARS`] characters, without `/`, `\\`, control characters, a leading `.` (hidden,
/// `.` and `..`) or surrounding spaces.
fn check_name(cx: &Ctx, name: &str) -> Result<(), TrialError> {
    cx.text("name", name, MAX_NAME_CHARS, false)?;
    if name.trim().is_empty() {
        return Err(cx.err("name", "expected a non-empty name"));
    }
    if name.contains(['/', '\\']) || name.starts_with('.') || name.trim() != name {
        return Err(cx.err(
            "name",
            format!(
                "expected one folder name (it becomes results/<name>/): no `/` or `\\`, no leading `.` or surrounding spaces, found {name:?}"
            ),
        ));
    }
    Ok(())
}

/// `--seed` or the file's seed, at most [`MAX_SEED`] (what a TOML integer holds).
fn check_seed(cx: &Ctx, over: Option<u64>, file: u64) -> Result<u64, TrialError> {
    match over {
        Some(s) if s > MAX_SEED => Err(cx.err("--seed", format!("expected a seed in [0, {MAX_SEED}], found {s}"))),
        Some(s) => Ok(s),
        None => Ok(file),
    }
}
