//! Glucose and insulin over time, one panel per cohort: the median, the 25–75 % and 5–95 % bands
//! from the run's histograms (`crate::metrics::bands`), the 70 and 180 mg/dL lines, the meals and
//! the meal plan's windows.

use super::{DrawResult, MAX_PLAN_WINDOWS, PlanWindows, PlotData, cohort_color};
use crate::metrics::bands::BandRow;
use crate::trial::limits::DAY_MIN;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Quantity {
    Glucose,
    Insulin,
}

impl Quantity {
    fn values(self, r: &BandRow) -> [f64; 5] {
        match self {
            Quantity::Glucose => r.glucose_mg_dl,
            Quantity::Insulin => r.insulin_u_per_h,
        }
    }
}

/// Height of one cohort's panel, px.
const PANEL_PX: u32 = 250;

pub fn draw(data: &PlotData, q: Quantity, svg: &mut String) -> DrawResult {
    let n = data.cohorts.len().max(1);
    let root = SVGBackend::with_string(svg, (960, 50 + PANEL_PX * n as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let (what, unit) = match q {
        Quantity::Glucose => ("Glucose", "mg/dL"),
        Quantity::Insulin => ("Insulin infusion", "U/h"),
    };
    let shaded = if data.plan.count > 0 { "; shaded: the meal plan's windows" } else { "" };
    let root = root
        .titled(&format!("{what} — {}: median, 25–75 % and 5–95 % of lanes{shaded}", data.title), ("sans-serif", 20))?;
    let hours = data.duration_min / 60.0;
    for (i, (panel, c)) in root.split_evenly((n, 1)).iter().zip(&data.cohorts).enumerate() {
        let color = cohort_color(i);
        let top = c.bands.iter().map(|r| q.values(r)[4]).fold(0.0f64, f64::max);
        let y_max = match q {
            Quantity::Glucose => top.max(250.0) * 1.05,
            Quantity::Insulin => (top * 1.1).max(0.5),
        };
        let caption = match c.diverged {
            0 => c.label.clone(),
            n => format!(
                "{} ({n} of {} lanes left the physiological box; each counts until it did)",
                c.label,
                n + c.extremes.len()
            ),
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(&caption, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..hours, 0f64..y_max)?;
        chart
            .configure_mesh()
            .light_line_style(RGBColor(240, 240, 240))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| if y_max >= 10.0 { format!("{v:.0}") } else { format!("{v:.1}") })
            .x_desc("time (h)")
            .y_desc(unit)
            .draw()?;
        if c.bands.is_empty() {
            chart.draw_series(std::iter::once(Text::new(
                "no histograms were recorded (run without --no-plots)",
                (hours * 0.25, y_max * 0.5),
                ("sans-serif", 15),
            )))?;
            continue;
        }
        plan_windows(&mut chart, &data.plan, hours, y_max)?;
        let t = |r: &BandRow| r.t_min / 60.0;
        for (lo, hi, alpha) in [(0, 4, 0.18), (1, 3, 0.35)] {
            let mut pts: Vec<(f64, f64)> = c.bands.iter().map(|r| (t(r), q.values(r)[hi])).collect();
            pts.extend(c.bands.iter().rev().map(|r| (t(r), q.values(r)[lo])));
            chart.draw_series(std::iter::once(Polygon::new(pts, color.mix(alpha).filled())))?;
        }
        chart.draw_series(LineSeries::new(c.bands.iter().map(|r| (t(r), q.values(r)[2])), color.stroke_width(2)))?;
        if q == Quantity::Glucose {
            for (level, lc) in [(70.0, RGBColor(200, 40, 40)), (180.0, RGBColor(230, 140, 0))] {
                chart.draw_series(DashedLineSeries::new([(0.0, level), (hours, level)], 6, 4, lc.stroke_width(1)))?;
            }
        }
        for &(tm, grams) in &data.meals {
            let x = tm / 60.0;
            meal_line(&mut chart, x, y_max)?;
            chart.draw_series(std::iter::once(TriangleMarker::new((x, y_max * 0.03), 6, BLACK.filled())))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{grams:.0} g"),
                (x + hours * 0.005, y_max * 0.97),
                ("sans-serif", 12),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}

/// The panel's chart: hours by the quantity.
type Chart<'a, 'b> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A meal's dashed line at `x` h (a shared meal; a plan window without width).
fn meal_line(chart: &mut Chart<'_, '_>, x: f64, y_max: f64) -> DrawResult {
    chart.draw_series(DashedLineSeries::new([(x, 0.0), (x, y_max)], 2, 4, BLACK.mix(0.4).stroke_width(1)))?;
    Ok(())
}

/// Longest trial (min) whose plan windows are labelled with their grams.
const LABEL_PLAN_MIN: f64 = 3.0 * DAY_MIN;

/// The meal plan's windows behind the bands (a line where a window has no width), labelled
/// with their grams on trials of up to three days; a note when there are too many to draw.
fn plan_windows(chart: &mut Chart<'_, '_>, plan: &PlanWindows, hours: f64, y_max: f64) -> DrawResult {
    if plan.count > plan.windows.len() {
        chart.draw_series(std::iter::once(Text::new(
            format!("meal plan: {} windows, more than {MAX_PLAN_WINDOWS} to draw", plan.count),
            (hours * 0.01, y_max * 0.97),
            ("sans-serif", 12),
        )))?;
    }
    for w in &plan.windows {
        let (a, b) = (w.start_min / 60.0, w.end_min / 60.0);
        if b > a {
            chart.draw_series(std::iter::once(Rectangle::new([(a, 0.0), (b, y_max)], BLACK.mix(0.07).filled())))?;
        } else {
            meal_line(chart, a, y_max)?;
        }
        if hours * 60.0 <= LABEL_PLAN_MIN {
            chart.draw_series(std::iter::once(Text::new(
                format!("~{:.0} g", w.carbs_g),
                (a + hours * 0.005, y_max * 0.92),
                ("sans-serif", 12),
            )))?;
        }
    }
    Ok(())
}
