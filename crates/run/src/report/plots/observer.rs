//! The paper's first figure: per subject, the true plasma glucose and the observer's estimate of
//! it, the true plasma insulin and its estimate, over time, from the first traced lane of each
//! cohort whose controller is an observer (its trace has `est_glucose_mg_dl` and `est_x3_uU_ml`
//! beside the model's glucose and plasma insulin: `x1_mg_dl` and `x3_uU_ml` of the ivp plant,
//! `g_mg_dl` and `i_mU_l` of the hovorka one).

use super::{DrawResult, PlotData, cohort_color};
use crate::run::CohortResult;
use crate::trial::Trial;
use plotters::prelude::*;

/// The traced columns the figure draws: (true, estimate) of glucose and of plasma insulin, each
/// by the names it may have (one per patient model: ivp's, hovorka's; µU/mL = mU/L).
pub const COLUMNS: [&[&str]; 4] =
    [&["x1_mg_dl", "g_mg_dl"], &["est_glucose_mg_dl"], &["x3_uU_ml", "i_mU_l"], &["est_x3_uU_ml"]];

/// One cohort's first traced lane: the sample times and the four series of [`COLUMNS`].
#[derive(Clone, Debug, PartialEq)]
pub struct ObserverTrace {
    /// The cohort's index and label.
    pub cohort: usize,
    pub label: String,
    pub lane: usize,
    pub t_min: Vec<f64>,
    /// In [`COLUMNS`] order.
    pub series: [Vec<f64>; 4],
}

/// The observer traces of a run's cohorts (those traced with an observer), up to each lane's
/// divergence.
pub fn from_cohorts(trial: &Trial, cohorts: &[CohortResult]) -> Vec<ObserverTrace> {
    let minute = |k: usize| (k * trial.sample_every) as f64 * trial.dt_min;
    let mut out = Vec::new();
    for (j, (c, r)) in trial.cohorts.iter().zip(cohorts).enumerate() {
        let Some(tr) = r.traces.first() else { continue };
        // trace values are the names after the first two (lane and time are the trace's own)
        let at: Option<Vec<usize>> =
            COLUMNS.iter().map(|names| r.trace_names.iter().position(|x| names.contains(&x.as_str()))).collect();
        let Some(at) = at else { continue };
        let died = r.outcomes.get(tr.lane - r.first_lane).and_then(|o| o.diverged_at_min).unwrap_or(f64::INFINITY);
        let mut o = ObserverTrace {
            cohort: j,
            label: c.label.clone(),
            lane: tr.lane,
            t_min: Vec::new(),
            series: Default::default(),
        };
        for (k, s) in tr.samples().enumerate().take_while(|(k, _)| minute(*k) < died) {
            o.t_min.push(minute(k));
            for (j, &i) in at.iter().enumerate() {
                o.series[j].push(s[i]);
            }
        }
        out.push(o);
    }
    out
}

pub fn draw(data: &PlotData, svg: &mut String) -> DrawResult {
    let rows = data.observer.len().max(1);
    let root = SVGBackend::with_string(svg, (1000, 40 + 280 * rows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(&format!("Observer — {}: true states and estimates", data.title), ("sans-serif", 20))?;
    let panels = root.split_evenly((rows, 2));
    for (k, o) in data.observer.iter().enumerate() {
        let color = cohort_color(k);
        for (p, (what, unit)) in [("glucose", "mg/dL"), ("plasma insulin", "µU/mL")].iter().enumerate() {
            let (truth, est) = (&o.series[2 * p], &o.series[2 * p + 1]);
            let finite = truth.iter().chain(est).copied().filter(|v| v.is_finite());
            let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
            let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
            let pad = 0.05 * (hi - lo).max(1e-9);
            let mut chart = ChartBuilder::on(&panels[2 * k + p])
                .caption(format!("{}: {what} (lane {})", o.label, o.lane), ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(32)
                .y_label_area_size(56)
                .build_cartesian_2d(0f64..data.duration_min.max(1.0), (lo - pad)..(hi + pad))?;
            chart.configure_mesh().x_desc("time (min)").y_desc(*unit).draw()?;
            let t = &o.t_min;
            chart
                .draw_series(LineSeries::new(t.iter().copied().zip(truth.iter().copied()), BLACK.stroke_width(2)))?
                .label("true")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLACK.stroke_width(2)));
            chart
                .draw_series(LineSeries::new(t.iter().copied().zip(est.iter().copied()), color.stroke_width(2)))?
                .label("estimate")
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.9))
                .border_style(BLACK)
                .label_font(("sans-serif", 12))
                .draw()?;
        }
    }
    root.present()?;
    Ok(())
}
