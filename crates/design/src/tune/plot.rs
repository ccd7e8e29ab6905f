//! tune.svg: per cohort, the best certified, feasible TIR so far and the generation's median
//! feasible TIR by generation (the objective), and every candidate's
//! TIR against its time below 70 mg/dL (the trade-off the search met; feasible ones in colour,
//! the last generation darker), the start and the tuned gains marked.

use super::CohortTune;
use crate::error::{Error, Result};
use crate::report::plots::{DrawResult, cohort_color};
use plotters::prelude::*;

/// The figure's SVG text.
pub fn svg(tunes: &[CohortTune], title: &str) -> Result<String> {
    let mut out = String::new();
    draw(tunes, title, &mut out).map_err(|e| Error::Plot { plot: "tune.svg".into(), message: e.to_string() })?;
    Ok(out)
}

fn draw(tunes: &[CohortTune], title: &str, svg: &mut String) -> DrawResult {
    let rows = tunes.len().max(1);
    let root = SVGBackend::with_string(svg, (1000, 320 * rows as u32 + 40)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(&format!("aptrial tune — {title}"), ("sans-serif", 20))?;
    for (row, (t, area)) in tunes.iter().zip(root.split_evenly((rows, 1))).enumerate() {
        let color = cohort_color(row);
        let [left, right] = [0, 1].map(|k| area.split_evenly((1, 2))[k].clone());
        // the best feasible TIR so far, by generation
        let pts: Vec<(f64, f64)> =
            t.generations.iter().filter_map(|g| g.best_tir_pct.map(|v| (g.generation as f64, v))).collect();
        let median: Vec<(f64, f64)> =
            t.generations.iter().filter_map(|g| g.median_feasible_tir_pct.map(|v| (g.generation as f64, v))).collect();
        let start_tir = t.start.outcome.map_or(0.0, |o| o.tir_pct);
        let (lo, hi) = pts
            .iter()
            .chain(&median)
            .map(|p| p.1)
            .chain([start_tir])
            .fold((100.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
        let n = t.generations.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&left)
            .caption(
                format!("{}: TIR by generation (best so far; dashed: the median feasible)", t.label),
                ("sans-serif", 15),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..n, (lo - 1.0).max(0.0)..(hi + 1.0).min(100.0))?;
        chart.configure_mesh().x_desc("generation").y_desc("TIR 70–180 %").draw()?;
        chart.draw_series(LineSeries::new(pts.iter().copied(), color.stroke_width(2)))?;
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        chart.draw_series(DashedLineSeries::new(median.iter().copied(), 4, 3, color.mix(0.6).stroke_width(1)))?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, start_tir), (n, start_tir)],
            BLACK.stroke_width(1),
        )))?;
        chart.draw_series(std::iter::once(Text::new("start gains", (0.2, start_tir), ("sans-serif", 12))))?;
        // every candidate: TIR against TBR70 (the last generation darker), the axes fitted to
        // the feasible ones, the last generation and the two marked
        let last: Vec<(f64, f64, bool)> =
            t.last.iter().filter_map(|c| c.outcome.map(|o| (o.tbr70_pct, o.tir_pct, c.feasible))).collect();
        let best = t.best.as_ref().and_then(|b| b.outcome).map(|o| (o.tbr70_pct, o.tir_pct));
        let start = t.start.outcome.map(|o| (o.tbr70_pct, o.tir_pct));
        let fit = t.evaluated.iter().filter(|p| p.2).chain(&last).map(|p| (p.0, p.1)).chain(best).chain(start);
        let (x_hi, y_lo, y_hi) =
            fit.fold((0.5f64, 100.0f64, 0.0f64), |(x, a, b), (px, py)| (x.max(px), a.min(py), b.max(py)));
        let (x_hi, y_lo, y_hi) = (x_hi * 1.3, (y_lo - 2.0).max(0.0), (y_hi + 2.0).min(100.0));
        let mut chart = ChartBuilder::on(&right)
            .caption("every candidate: TIR against time below 70 mg/dL", ("sans-serif", 15))
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..x_hi, y_lo..y_hi)?;
        chart.configure_mesh().x_desc("TBR < 70 mg/dL %").y_desc("TIR 70–180 %").draw()?;
        let inside = |p: &&(f64, f64, bool)| p.0 <= x_hi && (y_lo..=y_hi).contains(&p.1);
        for (set, alpha) in [(&t.evaluated, 0.2), (&last, 0.9)] {
            chart.draw_series(set.iter().filter(inside).map(|&(x, y, ok)| {
                let style = if ok { color.mix(alpha).filled() } else { RGBColor(150, 150, 150).mix(alpha).filled() };
                Circle::new((x, y), 2, style)
            }))?;
        }
        for (p, label) in [(start, "start"), (best, "tuned")] {
            if let Some(p) = p {
                chart.draw_series(std::iter::once(Cross::new(p, 6, BLACK.stroke_width(2))))?;
                chart.draw_series(std::iter::once(Text::new(label, (p.0, p.1), ("sans-serif", 13))))?;
            }
        }
    }
    root.present()?;
    Ok(())
}
