//! LBGI and HBGI per cohort, as in the paper's figure: the cohort mean as a bar, the 5–95 % range
//! of lanes as a whisker.

use super::{DrawResult, PlotData, cohort_color};
use crate::metrics::stats::Summary;
use plotters::prelude::*;

pub fn draw(data: &PlotData, svg: &mut String) -> DrawResult {
    let root = SVGBackend::with_string(svg, (960, 440)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(&format!("Risk indices — {}: mean and 5–95 % of lanes", data.title), ("sans-serif", 20))?;
    let n = data.cohorts.len();
    let panels = root.split_evenly((1, 2));
    type Pick = fn(&super::PlotCohort) -> Option<Summary>;
    let pick: [(&str, Pick); 2] =
        [("LBGI (low blood glucose index)", |c| c.lbgi), ("HBGI (high blood glucose index)", |c| c.hbgi)];
    for (panel, (title, get)) in panels.iter().zip(pick) {
        let top = data.cohorts.iter().filter_map(get).map(|s| s.p95.max(s.mean)).fold(0.0f64, f64::max);
        let labels: Vec<String> = data.cohorts.iter().map(|c| c.label.clone()).collect();
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0f64..(top * 1.15).max(1.0))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n.max(1))
            .x_label_formatter(&|v| {
                let k = v.round();
                if (v - k).abs() < 1e-6 && k >= 0.0 {
                    labels.get(k as usize).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc("risk index")
            .draw()?;
        for (i, c) in data.cohorts.iter().enumerate() {
            let Some(s) = get(c) else { continue };
            let x = i as f64;
            let color = cohort_color(i);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x - 0.3, 0.0), (x + 0.3, s.mean)],
                color.mix(0.75).filled(),
            )))?;
            chart.draw_series(std::iter::once(PathElement::new(vec![(x, s.p5), (x, s.p95)], BLACK.stroke_width(2))))?;
            for y in [s.p5, s.p95] {
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x - 0.1, y), (x + 0.1, y)],
                    BLACK.stroke_width(2),
                )))?;
            }
            chart.draw_series(std::iter::once(Text::new(
                format!("{:.2}", s.mean),
                (x + 0.05, s.mean),
                ("sans-serif", 13),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}
