//! `aptrial tune`: the paper's controller gains optimized per cohort over a whole virtual
//! tuning cohort by CMA-ES ([`cmaes`]), each generation one batch (an `observer_feedback_sets`
//! cohort: every candidate on the same patients), every candidate kept only if a constant metric
//! certifies it, then validated on the trial's own cohort and on a held-out one ([`search`],
//! [`validate`]). docs/MODEL.md, "Tuning".

pub mod cmaes;
pub mod plot;

use crate::analysis::contraction::certify::{self, controller_metric, controller_rate_under};
use crate::analysis::contraction::{DEFAULT_GLUCOSE_RANGE, M4, STATE_SCALE, j_observer};
use crate::analysis::stability;
use crate::error::{Error, Result, TrialError};
use crate::metrics::idx;
use crate::parts::controller::model::ControllerModel;
use crate::parts::controller::observer_feedback_sets::{GainSet, SetsConfig};
use crate::parts::registry::ControllerSpec;
use crate::run::{self, CohortResult, Engine, RunOptions};
use crate::trial::{Cohort, Trial};
use nalgebra::DVector;
use serde::Serialize;
use std::time::Instant;

/// The tuning cohort's seed and the held-out cohort's (never a trial's: the next free one is
/// taken if a trial uses one).
pub const TUNING_SEED: u64 = 881_001;
pub const HOLDOUT_SEED: u64 = 881_002;
/// Candidates per generation whose certificate the semidefinite program is asked for when no
/// metric found so far certifies them (the best of the generation first).
pub const SDP_PER_GENERATION: usize = 2;
/// Metrics kept for the cheap check (the most recent).
pub const MAX_METRICS: usize = 16;
/// CMA-ES's initial step, in the scaled gains (a gain's own magnitude is 1).
pub const INITIAL_SIGMA: f64 = 0.3;

/// What a tune does.
#[derive(Clone, Debug)]
pub struct Options {
    /// Candidates per generation (CMA-ES's λ).
    pub population: usize,
    pub generations: usize,
    /// Patients of the tuning cohort (each candidate runs on all of them).
    pub tuning_lanes: usize,
    pub holdout_lanes: usize,
    /// Each gain k_i is searched in k0_i ± bound |k0_i| (k0: the trial's gains).
    pub bound: f64,
    /// Constraints: no glucose below this, mean time below 70 mg/dL under this.
    pub min_glucose_mg_dl: f64,
    pub max_tbr70_pct: f64,
    /// The glucose range the certificate holds over.
    pub glucose: (f64, f64),
    /// Keep only certified candidates (the default). Without it (`--uncertified`, analysis
    /// only) the search shows what the certificate costs; nothing is written but tune.json.
    pub require_certificate: bool,
    pub run: RunOptions,
}

impl Options {
    pub fn new(run: RunOptions) -> Self {
        Options {
            population: 64,
            generations: 30,
            tuning_lanes: 100,
            holdout_lanes: 1000,
            bound: 1.0,
            min_glucose_mg_dl: crate::design::MIN_GLUCOSE_MG_DL,
            max_tbr70_pct: crate::design::MAX_TBR70_PCT,
            glucose: DEFAULT_GLUCOSE_RANGE,
            require_certificate: true,
            run,
        }
    }
}

/// A gain set's numbers on a cohort: lane means, the lowest glucose, diverged lanes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Outcome {
    pub lanes: usize,
    pub tir_pct: f64,
    pub tbr70_pct: f64,
    pub tbr54_pct: f64,
    pub tar180_pct: f64,
    pub mean_mg_dl: f64,
    pub cv_pct: f64,
    pub min_mg_dl: f64,
    pub diverged: usize,
}

impl Outcome {
    /// Lanes `range` of a run.
    fn of(r: &CohortResult, range: std::ops::Range<usize>) -> Outcome {
        let ms: Vec<_> = r.metrics[range.clone()].iter().flatten().collect();
        let n = ms.len().max(1) as f64;
        let mean = |i: usize| ms.iter().map(|m| m.values[i]).sum::<f64>() / n;
        Outcome {
            lanes: range.len(),
            tir_pct: mean(idx::TIR),
            tbr70_pct: mean(idx::TBR70),
            tbr54_pct: mean(idx::TBR54),
            tar180_pct: mean(idx::TAR180),
            mean_mg_dl: mean(idx::MEAN),
            cv_pct: mean(idx::CV),
            min_mg_dl: ms.iter().map(|m| m.values[idx::MIN]).fold(f64::INFINITY, f64::min),
            diverged: range.len() - ms.len(),
        }
    }
}

/// Runs `sets` on `per_set` patients each of cohort `c` drawn with `seed` (one
/// `observer_feedback_sets` cohort), the outcome of each set.
pub fn evaluate(
    trial: &Trial,
    c: &Cohort,
    sets: &[GainSet],
    per_set: usize,
    seed: u64,
    engine: &Engine,
    o: &Options,
) -> Result<Vec<Outcome>> {
    if sets.is_empty() {
        return Ok(Vec::new());
    }
    let Some(&model) = c.controller_model() else {
        return Err(Error::Trial(TrialError::Invalid {
            path: trial.source.clone().into(),
            field: format!("cohorts[{}].controller", c.index),
            message: "expected a controller with an IVP model (the paper's observer runs one)".into(),
        }));
    };
    let mut t = trial.clone();
    let mut c = c.clone();
    c.parts.controller = ControllerSpec::ObserverFeedbackSets(Box::new(SetsConfig { sets: sets.to_vec(), model }));
    c.lanes = sets.len() * per_set;
    c.patients = Some(per_set);
    t.cohorts = vec![c];
    t.seed = seed;
    t.reference = None;
    t.warnings.clear();
    let mut opts = o.run;
    opts.recording.bands = false;
    opts.recording.traces = 0;
    opts.check_certificates = false;
    let r = run::run_on(&t, engine, &opts)?;
    let cr = &r.cohorts[0];
    Ok((0..sets.len()).map(|s| Outcome::of(cr, s * per_set..(s + 1) * per_set)).collect())
}

/// A seed no trial cohort uses.
fn free_seed(want: u64, trial: &Trial, taken: &[u64]) -> u64 {
    let mut s = want;
    while s == trial.seed || taken.contains(&s) {
        s += 1;
    }
    s
}

/// One candidate of a generation.
#[derive(Clone, Debug, Serialize)]
pub struct Candidate {
    pub controller_gains: [f64; 4],
    /// RK4's largest stable dt with these gains (min); candidates beyond the trial's dt are not run.
    pub rk4_max_dt_min: f64,
    /// The best constant-metric controller rate found for them (1/min; None: none found).
    pub certified_rate_per_min: Option<f64>,
    pub outcome: Option<Outcome>,
    /// Certified, within RK4's limit and meeting the constraints.
    pub feasible: bool,
    /// What CMA-ES ranked (lower is better).
    pub fitness: f64,
}

/// One generation's summary (tune.json, the progress line, the plot).
#[derive(Clone, Debug, Serialize)]
pub struct Generation {
    pub generation: usize,
    pub best_fitness: f64,
    pub median_fitness: f64,
    /// The best feasible TIR so far (%).
    pub best_tir_pct: Option<f64>,
    /// The median TIR of this generation's feasible candidates (%).
    pub median_feasible_tir_pct: Option<f64>,
    pub certified: usize,
    pub feasible: usize,
    pub candidates: usize,
    pub sigma: f64,
    pub seconds: f64,
}

/// A cohort's tune.
#[derive(Clone, Debug, Serialize)]
pub struct CohortTune {
    pub index: usize,
    pub label: String,
    pub tuning_seed: u64,
    pub holdout_seed: u64,
    pub tuning_lanes: usize,
    pub holdout_lanes: usize,
    pub start_controller_gains: [f64; 4],
    pub observer_gains: [f64; 4],
    pub start: Candidate,
    pub generations: Vec<Generation>,
    /// The last generation's candidates.
    pub last: Vec<Candidate>,
    /// Every candidate run: (TBR70 %, TIR %, feasible), the TIR/TBR trade-off the search saw.
    pub evaluated: Vec<(f64, f64, bool)>,
    /// The best feasible candidate found (None: none).
    pub best: Option<Candidate>,
    /// The final gains' certificate: the metric SDP's rates, recomputed.
    pub observer_rate_per_min: f64,
    pub controller_rate_per_min: f64,
    /// Start and tuned gains on the tuning cohort, the trial's own cohort and the held-out one.
    pub validation: Vec<Validation>,
    pub seconds: f64,
}

/// The start and tuned gains on one cohort.
#[derive(Clone, Debug, Serialize)]
pub struct Validation {
    pub cohort: String,
    pub seed: u64,
    pub lanes: usize,
    pub start: Outcome,
    pub tuned: Outcome,
}

/// The search's parameterization: k_i = k0_i + s_i θ_i with s_i = |k0_i| (or, for a zero gain,
/// a thousandth of the largest gain in the contraction analysis's scaled units).
struct Scale {
    k0: [f64; 4],
    s: [f64; 4],
    bound: f64,
}

impl Scale {
    fn new(k0: [f64; 4], bound: f64) -> Self {
        let top = (0..4).map(|i| (k0[i] * STATE_SCALE[i]).abs()).fold(0.0, f64::max).max(f64::MIN_POSITIVE);
        let s = std::array::from_fn(|i| if k0[i] != 0.0 { k0[i].abs() } else { 1e-3 * top / STATE_SCALE[i] });
        Scale { k0, s, bound }
    }

    /// θ clipped to the box, and its squared distance from it.
    fn clip(&self, th: &DVector<f64>) -> ([f64; 4], f64) {
        let mut out = [0.0; 4];
        let mut d2 = 0.0;
        for i in 0..4 {
            let c = th[i].clamp(-self.bound, self.bound);
            d2 += (th[i] - c).powi(2);
            out[i] = c;
        }
        (out, d2)
    }

    fn gains(&self, th: &[f64; 4]) -> [f64; 4] {
        std::array::from_fn(|i| self.k0[i] + self.s[i] * th[i])
    }
}

/// What a cohort's search knows about certificates: metrics found so far (model units).
struct Certifier<'a> {
    c: &'a Cohort,
    /// The observer's model.
    model: &'a ControllerModel,
    glucose: (f64, f64),
    metrics: Vec<M4>,
}

impl Certifier<'_> {
    /// The best rate a known metric certifies for k.
    fn cheap(&self, k: &[f64; 4]) -> Option<f64> {
        controller_rate_under(&self.model.nominal, self.c.u_max_u_per_h, self.glucose, k, &self.metrics)
            .map(|(r, _)| r)
            .filter(|r| *r > 0.0)
    }

    /// The metric SDP for k; a metric with a positive rate is kept for the cheap checks.
    fn full(&mut self, k: &[f64; 4]) -> Option<f64> {
        let (m, rate) = controller_metric(&self.model.nominal, self.c.u_max_u_per_h, self.glucose, k)?;
        if rate <= 0.0 {
            return None;
        }
        if self.metrics.len() == MAX_METRICS {
            self.metrics.remove(0);
        }
        self.metrics.push(m);
        Some(rate)
    }
}

/// The observer's best constant-metric rate over `glucose` (1/min) for observer gains `l`.
fn observer_rate(m: &ControllerModel, l: &[f64; 4], glucose: (f64, f64)) -> f64 {
    let jo: Vec<M4> = [glucose.0, glucose.1].iter().map(|&x1| j_observer(&m.nominal, l, x1)).collect();
    certify::best_metric(&jo).map_or(f64::NEG_INFINITY, |(_, rate)| rate)
}

/// The start gains' certified rate (the SDP); when they have none, whether a corner of the
/// search box is certified, else bad input (`--bound`): the box holds no certified gain the
/// search can start from.
fn start_certificate(
    trial: &Trial,
    ci: usize,
    scale: &Scale,
    o: &Options,
    cert: &mut Certifier,
) -> Result<Option<f64>> {
    let c = &trial.cohorts[ci];
    let start = cert.full(&scale.k0);
    if start.is_some() || !o.require_certificate {
        return Ok(start);
    }
    let corners = (0..16).map(|m| std::array::from_fn(|i| if m >> i & 1 == 1 { o.bound } else { -o.bound }));
    if corners.into_iter().any(|th: [f64; 4]| cert.full(&scale.gains(&th)).is_some()) {
        return Ok(None);
    }
    Err(Error::Usage {
        option: "--bound".into(),
        message: format!(
            "no constant metric certifies {}'s controller gains {:?} or any corner of the box k0 ± {} |k0| over {}–{} mg/dL; expected a box that holds certified gains (cohorts[{ci}].controller_gains of {})",
            c.label, scale.k0, o.bound, o.glucose.0, o.glucose.1, trial.source
        ),
    })
}

/// RK4's largest stable dt for the cohort's loop with observer gains l and controller gains k.
fn rk4_max_dt(trial: &Trial, m: &ControllerModel, l: [f64; 4], k: [f64; 4]) -> f64 {
    let lin = stability::Linearization {
        nominal: m.nominal,
        op: m.operating_point,
        inv_tmax: 1.0 / trial.meal_model.tmax_min,
        l,
        k,
    };
    lin.rk4_limit().map_or(0.0, |r| r.max_dt_min)
}

/// The rank CMA-ES sees (lower is better; the constraints by ranking): a feasible candidate is
/// −TIR (−100 … 0); any other 1000 plus its violation (mg/dL below the minimum glucose, ten per
/// point of TBR70 over the limit, 100 per diverged share, 50 uncertified, 500 beyond RK4's limit),
/// so every feasible one ranks first and the others towards feasibility.
fn fitness(o: &Options, cert: Option<f64>, rk4_ok: bool, out: Option<&Outcome>) -> (bool, f64) {
    let Some(r) = out.filter(|_| rk4_ok) else { return (false, 1500.0) };
    let certified = cert.is_some() || !o.require_certificate;
    let v = (o.min_glucose_mg_dl - r.min_mg_dl).max(0.0)
        + 10.0 * (r.tbr70_pct - o.max_tbr70_pct).max(0.0)
        + 100.0 * r.diverged as f64 / r.lanes.max(1) as f64
        + if certified { 0.0 } else { 50.0 };
    let feasible = certified && r.diverged == 0 && r.min_mg_dl >= o.min_glucose_mg_dl && r.tbr70_pct < o.max_tbr70_pct;
    if feasible { (true, -r.tir_pct) } else { (false, 1000.0 + v) }
}

/// What a cohort's search starts from, checked: the paper's controller, its observer certified,
/// a search box that holds a certified controller gain (else exit 2 naming the field).
struct Start<'a> {
    l: [f64; 4],
    observer_rate: f64,
    scale: Scale,
    cert: Certifier<'a>,
    start_rate: Option<f64>,
}

fn prepare<'a>(trial: &'a Trial, ci: usize, o: &Options) -> Result<Start<'a>> {
    let c = &trial.cohorts[ci];
    let invalid = |field: String, message: String| {
        Err(Error::Trial(TrialError::Invalid { path: trial.source.clone().into(), field, message }))
    };
    let Some(of) = c.parts.observer_feedback() else {
        return invalid(
            format!("cohorts[{ci}].controller"),
            format!(
                "aptrial tune tunes the paper's controller (kind \"observer_feedback\"); cohort {ci} ({}) uses \"{}\"",
                c.label,
                c.parts.controller.kind()
            ),
        );
    };
    // the observer is kept: it must be certified itself
    let observer_rate = observer_rate(&of.model, &of.observer_gains, o.glucose);
    if observer_rate <= 0.0 {
        return invalid(
            format!("cohorts[{ci}].observer_gains"),
            format!(
                "no constant metric certifies {}'s observer over {}–{} mg/dL (best rate {observer_rate:.3e}/min); aptrial tune keeps the observer and tunes the controller: expected certified observer gains (aptrial design gives them)",
                c.label, o.glucose.0, o.glucose.1
            ),
        );
    }
    let scale = Scale::new(of.controller_gains, o.bound);
    let mut cert = Certifier { c, model: &of.model, glucose: o.glucose, metrics: Vec::new() };
    let start_rate = start_certificate(trial, ci, &scale, o, &mut cert)?;
    Ok(Start { l: of.observer_gains, observer_rate, scale, cert, start_rate })
}

/// Tunes cohort `ci` of `trial`; `progress` gets each generation as it ends.
pub fn cohort(
    trial: &Trial,
    ci: usize,
    engine: &Engine,
    o: &Options,
    progress: &mut dyn FnMut(&Generation),
) -> Result<CohortTune> {
    check_options(o)?;
    search(trial, ci, prepare(trial, ci, o)?, engine, o, progress)
}

/// The search from a checked start.
fn search(
    trial: &Trial,
    ci: usize,
    start: Start<'_>,
    engine: &Engine,
    o: &Options,
    progress: &mut dyn FnMut(&Generation),
) -> Result<CohortTune> {
    let t0 = Instant::now();
    let c = &trial.cohorts[ci];
    let Start { l, observer_rate, scale, mut cert, start_rate } = start;
    let tuning_seed = free_seed(TUNING_SEED, trial, &[]);
    let holdout_seed = free_seed(HOLDOUT_SEED, trial, &[tuning_seed]);
    let model = cert.model;
    let s = Search { trial, c, model, engine, o, l, tuning_seed };
    let k0 = scale.k0;
    let mut first = vec![s.candidate(k0, start_rate)];
    s.run(&mut first)?;
    let mut start = first.remove(0);
    (start.feasible, start.fitness) =
        fitness(o, start.certified_rate_per_min, start.rk4_max_dt_min >= trial.dt_min, start.outcome.as_ref());
    let mut best: Option<Candidate> = start.feasible.then(|| start.clone());
    let mut es = cmaes::Cmaes::new(DVector::zeros(4), INITIAL_SIGMA, o.population, tuning_seed ^ ci as u64);
    let mut generations = Vec::new();
    let mut last = Vec::new();
    let mut evaluated = Vec::new();
    for g in 0..o.generations {
        let (summary, cands) = s.generation(g, &mut es, &scale, &mut cert, &mut best)?;
        evaluated.extend(cands.iter().filter_map(|c| c.outcome.map(|r| (r.tbr70_pct, r.tir_pct, c.feasible))));
        progress(&summary);
        generations.push(summary);
        last = cands;
    }
    let Some(mut best) = best else {
        return Err(Error::Tune {
            cohort: format!("{} (cohort {})", c.label, c.index),
            message: format!(
                "no certified candidate met the constraints (no glucose below {} mg/dL, under {} % below 70, no divergence) in {} generations of {}; nothing written",
                o.min_glucose_mg_dl, o.max_tbr70_pct, o.generations, o.population
            ),
        });
    };
    let controller_rate = s.final_rate(&best)?;
    best.certified_rate_per_min = (controller_rate > 0.0).then_some(controller_rate);
    let validation = s.validate(k0, best.controller_gains, holdout_seed)?;
    Ok(CohortTune {
        index: c.index,
        label: c.label.clone(),
        tuning_seed,
        holdout_seed,
        tuning_lanes: o.tuning_lanes,
        holdout_lanes: o.holdout_lanes,
        start_controller_gains: k0,
        observer_gains: l,
        start,
        generations,
        last,
        evaluated,
        best: Some(best),
        observer_rate_per_min: observer_rate,
        controller_rate_per_min: controller_rate,
        validation,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// What every step of one cohort's search shares.
struct Search<'a> {
    trial: &'a Trial,
    c: &'a Cohort,
    /// The observer's model.
    model: &'a ControllerModel,
    engine: &'a Engine,
    o: &'a Options,
    /// The observer gains (fixed) and the tuning cohort's seed.
    l: [f64; 4],
    tuning_seed: u64,
}

impl Search<'_> {
    /// A candidate with controller gains `k` and the rate a cheap certificate gave, not yet run.
    fn candidate(&self, k: [f64; 4], rate: Option<f64>) -> Candidate {
        Candidate {
            controller_gains: k,
            rk4_max_dt_min: rk4_max_dt(self.trial, self.model, self.l, k),
            certified_rate_per_min: rate,
            outcome: None,
            feasible: false,
            fitness: f64::INFINITY,
        }
    }

    /// The candidates RK4 allows at the trial's step, run as one batch on the tuning cohort.
    fn run(&self, cands: &mut [Candidate]) -> Result<()> {
        let dt = self.trial.dt_min;
        let idx: Vec<usize> = (0..cands.len()).filter(|&j| cands[j].rk4_max_dt_min >= dt).collect();
        let sets: Vec<GainSet> = idx
            .iter()
            .map(|&j| GainSet { observer_gains: self.l, controller_gains: cands[j].controller_gains })
            .collect();
        let outs = evaluate(self.trial, self.c, &sets, self.o.tuning_lanes, self.tuning_seed, self.engine, self.o)?;
        for (j, out) in idx.into_iter().zip(outs) {
            cands[j].outcome = Some(out);
        }
        Ok(())
    }

    /// Generation `g`: the candidates asked, run and certified (the semidefinite program for
    /// the best uncertified ones that meet the constraints), ranked and told back; `best` kept.
    fn generation(
        &self,
        g: usize,
        es: &mut cmaes::Cmaes,
        scale: &Scale,
        cert: &mut Certifier<'_>,
        best: &mut Option<Candidate>,
    ) -> Result<(Generation, Vec<Candidate>)> {
        let (o, dt) = (self.o, self.trial.dt_min);
        let tg = Instant::now();
        let thetas = es.ask();
        let clipped: Vec<([f64; 4], f64)> = thetas.iter().map(|th| scale.clip(th)).collect();
        let mut cands: Vec<Candidate> = clipped
            .iter()
            .map(|(th, _)| {
                let k = scale.gains(th);
                self.candidate(k, cert.cheap(&k))
            })
            .collect();
        self.run(&mut cands)?;
        let mut order: Vec<usize> = (0..cands.len())
            .filter(|&j| {
                cands[j].certified_rate_per_min.is_none()
                    && fitness(o, Some(1.0), cands[j].rk4_max_dt_min >= dt, cands[j].outcome.as_ref()).0
            })
            .collect();
        order.sort_by(|&a, &b| {
            let tir = |j: usize| cands[j].outcome.map_or(0.0, |r| r.tir_pct);
            tir(b).total_cmp(&tir(a))
        });
        for &j in order.iter().take(if o.require_certificate { SDP_PER_GENERATION } else { 0 }) {
            let k = cands[j].controller_gains;
            cands[j].certified_rate_per_min = cert.full(&k);
        }
        let mut fits = Vec::with_capacity(cands.len());
        for (cand, (_, d2)) in cands.iter_mut().zip(&clipped) {
            let (feasible, f) =
                fitness(o, cand.certified_rate_per_min, cand.rk4_max_dt_min >= dt, cand.outcome.as_ref());
            cand.feasible = feasible;
            cand.fitness = f + 1e3 * d2;
            fits.push(cand.fitness);
            // the best by its own rank (it was run at its clipped gains)
            if feasible && best.as_ref().is_none_or(|b| f < b.fitness) {
                *best = Some(Candidate { fitness: f, ..cand.clone() });
            }
        }
        es.tell(&fits);
        let mut sorted = fits.clone();
        sorted.sort_by(f64::total_cmp);
        let mut ok: Vec<f64> =
            cands.iter().filter(|c| c.feasible).filter_map(|c| c.outcome.map(|r| r.tir_pct)).collect();
        ok.sort_by(f64::total_cmp);
        let summary = Generation {
            generation: g + 1,
            best_fitness: sorted[0],
            median_fitness: sorted[sorted.len() / 2],
            best_tir_pct: best.as_ref().and_then(|b| b.outcome.map(|r| r.tir_pct)),
            median_feasible_tir_pct: ok.get(ok.len() / 2).copied(),
            certified: cands.iter().filter(|c| c.certified_rate_per_min.is_some()).count(),
            feasible: cands.iter().filter(|c| c.feasible).count(),
            candidates: cands.len(),
            sigma: es.sigma,
            seconds: tg.elapsed().as_secs_f64(),
        };
        Ok((summary, cands))
    }

    /// The winner's certified controller rate by the metric SDP, as `aptrial certify` computes it.
    fn final_rate(&self, best: &Candidate) -> Result<f64> {
        let sdp = controller_metric(&self.model.nominal, self.c.u_max_u_per_h, self.o.glucose, &best.controller_gains)
            .map(|(_, r)| r);
        if self.o.require_certificate {
            sdp.filter(|r| *r > 0.0)
                .or(best.certified_rate_per_min)
                .ok_or_else(|| Error::Internal { what: "the tuned gains lost their certificate".into() })
        } else {
            Ok(sdp.unwrap_or(f64::NEG_INFINITY).max(best.certified_rate_per_min.unwrap_or(f64::NEG_INFINITY)))
        }
    }

    /// Start and tuned gains on the tuning, the trial's and the held-out cohorts.
    fn validate(&self, k0: [f64; 4], tuned: [f64; 4], holdout_seed: u64) -> Result<Vec<Validation>> {
        let (trial, o) = (self.trial, self.o);
        let pair = [
            GainSet { observer_gains: self.l, controller_gains: k0 },
            GainSet { observer_gains: self.l, controller_gains: tuned },
        ];
        let mut validation = Vec::new();
        for (name, seed, lanes) in [
            ("tuning", self.tuning_seed, o.tuning_lanes),
            ("trial", trial.seed, self.c.lanes),
            ("held-out", holdout_seed, o.holdout_lanes),
        ] {
            let r = evaluate(trial, self.c, &pair, lanes, seed, self.engine, o)?;
            validation.push(Validation { cohort: name.into(), seed, lanes, start: r[0], tuned: r[1] });
        }
        Ok(validation)
    }
}

/// Checks the options alone (exit 2 naming the flag): no semidefinite program.
pub fn check_options(o: &Options) -> Result<()> {
    let usage = |option: &str, message: String| Err(Error::Usage { option: option.into(), message });
    if o.population < 2 || o.population > crate::trial::limits::MAX_GAIN_SETS {
        return usage(
            "--population",
            format!("expected 2 to {} candidates, found {}", crate::trial::limits::MAX_GAIN_SETS, o.population),
        );
    }
    if o.generations == 0 || o.generations > MAX_GENERATIONS {
        return usage("--generations", format!("expected 1 to {MAX_GENERATIONS}, found {}", o.generations));
    }
    let max = crate::trial::limits::MAX_TUNING_LANES;
    if o.tuning_lanes == 0 || o.population * o.tuning_lanes > crate::trial::limits::MAX_RUN_LANES {
        return usage(
            "--tuning-lanes",
            format!(
                "expected 1 or more, with population × tuning lanes at most {}, found {} × {}",
                crate::trial::limits::MAX_RUN_LANES,
                o.population,
                o.tuning_lanes
            ),
        );
    }
    if o.holdout_lanes == 0 || o.holdout_lanes > max {
        return usage("--holdout-lanes", format!("expected 1 to {max}, found {}", o.holdout_lanes));
    }
    if !(o.bound.is_finite() && o.bound > 0.0 && o.bound <= MAX_BOUND) {
        return usage("--bound", format!("expected a relative bound in (0, {MAX_BOUND}], found {}", o.bound));
    }
    if !(o.min_glucose_mg_dl.is_finite() && (0.0..=200.0).contains(&o.min_glucose_mg_dl)) {
        return usage("--min-glucose", format!("expected 0 to 200 mg/dL, found {}", o.min_glucose_mg_dl));
    }
    if !(o.max_tbr70_pct.is_finite() && o.max_tbr70_pct > 0.0 && o.max_tbr70_pct <= 100.0) {
        return usage("--max-tbr70", format!("expected a share in (0, 100] %, found {}", o.max_tbr70_pct));
    }
    Ok(())
}

/// The most generations a tune runs.
pub const MAX_GENERATIONS: usize = 1000;
/// The widest relative search box.
pub const MAX_BOUND: f64 = 10.0;

/// Every cohort of `trial`, one after the other; `progress` gets (cohort, generation).
pub fn trial(
    trial: &Trial,
    engine: &Engine,
    o: &Options,
    progress: &mut dyn FnMut(&Cohort, &Generation),
) -> Result<Vec<CohortTune>> {
    check_options(o)?;
    // every cohort checked before any is tuned
    let starts = (0..trial.cohorts.len()).map(|ci| prepare(trial, ci, o)).collect::<Result<Vec<_>>>()?;
    let mut out = Vec::new();
    for (ci, (c, start)) in trial.cohorts.iter().zip(starts).enumerate() {
        out.push(search(trial, ci, start, engine, o, &mut |g| progress(c, g))?);
    }
    Ok(out)
}
