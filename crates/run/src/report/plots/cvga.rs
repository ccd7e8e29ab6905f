//! Magni's control-variability grid: x = minimum glucose from 110 down to 50 mg/dL, y = maximum
//! glucose from 110 up to 400 mg/dL, both clamped (docs/MODEL.md), the nine zones shaded and labelled
//! as in Magni 2008, whose y axis draws its three bands 110-180, 180-300 and 300-400 at equal
//! height (and so does its x axis, 20 mg/dL each); a dot per lane, or a density past
//! `CVGA_DOT_LIMIT` lanes.

use super::{CVGA_DOT_LIMIT, DrawResult, PlotData, cohort_color};
use crate::metrics::CvgaZone;
use plotters::prelude::*;

/// Drawn x: the inverted axis as 160 − min, so x runs 50 → 110 left to right.
fn x_of(min_mg_dl: f64) -> f64 {
    160.0 - min_mg_dl
}

/// The maximum glucose's band edges, mg/dL: each band is one unit of the drawn y axis.
const Y_EDGES: [f64; 4] = [110.0, 180.0, 300.0, 400.0];

/// Drawn y of a (clamped) maximum glucose: piecewise linear, band k spanning [k, k + 1].
pub fn y_of(max_mg_dl: f64) -> f64 {
    let g = max_mg_dl.clamp(Y_EDGES[0], Y_EDGES[3]);
    let k = Y_EDGES[1..3].iter().filter(|&&e| g >= e).count();
    k as f64 + (g - Y_EDGES[k]) / (Y_EDGES[k + 1] - Y_EDGES[k])
}

/// The maximum glucose drawn at `y` (the inverse of [`y_of`]), for the axis labels.
pub fn max_at(y: f64) -> f64 {
    let k = (y.floor().max(0.0) as usize).min(2);
    Y_EDGES[k] + (y - k as f64) * (Y_EDGES[k + 1] - Y_EDGES[k])
}

/// Density cells per axis.
const CELLS: usize = 40;

pub fn draw(data: &PlotData, svg: &mut String) -> DrawResult {
    let root = SVGBackend::with_string(svg, (820, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("CVGA — {}", data.title), ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(48)
        .y_label_area_size(60)
        .build_cartesian_2d(50f64..110f64, 0f64..3f64)?;
    // zones: columns min > 90, 70 < min <= 90, min <= 70; rows max < 180, < 300, >= 300
    let cols = [(110.0, 90.0), (90.0, 70.0), (70.0, 50.0)];
    let rows = [(110.0, 180.0), (180.0, 300.0), (300.0, 400.0)];
    let shade = [
        RGBColor(165, 214, 167),
        RGBColor(220, 237, 200),
        RGBColor(255, 245, 157),
        RGBColor(255, 204, 128),
        RGBColor(239, 154, 154),
    ];
    for &(y0, y1) in &rows {
        for &(m0, m1) in &cols {
            let zone = CvgaZone::of(0.5 * (m0 + m1), 0.5 * (y0 + y1));
            let (x0, x1) = (x_of(m0), x_of(m1));
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x0, y_of(y0)), (x1, y_of(y1))],
                shade[super::letter(zone)].filled(),
            )))?;
            let name = match zone.name() {
                "A" | "B" | "E" => zone.name().to_string(),
                n => format!("{} {}", &n[..5], &n[5..]),
            };
            chart.draw_series(std::iter::once(Text::new(
                name,
                (x0 + 1.0, y_of(y1) - 0.06),
                ("sans-serif", 15).into_font().color(&RGBColor(60, 60, 60)),
            )))?;
        }
    }
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(7)
        .y_labels(7)
        .x_label_formatter(&|v| format!("{:.0}", 160.0 - v))
        .y_label_formatter(&|v| format!("{:.0}", max_at(*v)))
        .x_desc("Minimum glucose (mg/dL), clamped to 50–110")
        .y_desc("Maximum glucose (mg/dL), clamped to 110–400; bands at equal height")
        .axis_desc_style(("sans-serif", 15))
        .draw()?;
    let total: usize = data.cohorts.iter().map(|c| c.extremes.len()).sum();
    for (i, c) in data.cohorts.iter().enumerate() {
        let color = cohort_color(i);
        let s = c.letter_shares();
        let label = format!(
            "{}: A {:.0}% B {:.0}% C {:.0}% D {:.0}% E {:.0}% ({} lanes)",
            c.label,
            s[0],
            s[1],
            s[2],
            s[3],
            s[4],
            c.extremes.len()
        );
        let points = c.extremes.iter().map(|&(lo, hi)| {
            let (lo, hi) = CvgaZone::point(lo, hi);
            (x_of(lo), y_of(hi))
        });
        if total <= CVGA_DOT_LIMIT {
            chart
                .draw_series(points.map(|p| Circle::new(p, 3, color.mix(0.7).filled())))?
                .label(label)
                .legend(move |(x, y)| Circle::new((x + 8, y), 5, color.filled()));
        } else {
            // counts per cell, shaded on a log scale
            let mut grid = vec![0u32; CELLS * CELLS];
            let (w, h) = (60.0 / CELLS as f64, 3.0 / CELLS as f64);
            for (x, y) in points {
                let cx = (((x - 50.0) / w) as usize).min(CELLS - 1);
                let cy = ((y / h) as usize).min(CELLS - 1);
                grid[cy * CELLS + cx] += 1;
            }
            let top = (*grid.iter().max().unwrap_or(&1)).max(1) as f64;
            let cells = grid.iter().enumerate().filter(|(_, n)| **n > 0).map(|(k, &n)| {
                let (cx, cy) = ((k % CELLS) as f64, (k / CELLS) as f64);
                let alpha = 0.15 + 0.8 * (1.0 + n as f64).ln() / (1.0 + top).ln();
                Rectangle::new(
                    [(50.0 + cx * w, cy * h), (50.0 + (cx + 1.0) * w, (cy + 1.0) * h)],
                    color.mix(alpha).filled(),
                )
            });
            chart
                .draw_series(cells)?
                .label(format!("{label}, density"))
                .legend(move |(x, y)| Rectangle::new([(x + 2, y - 5), (x + 14, y + 5)], color.filled()));
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{max_at, y_of};

    /// Magni's bands at equal height: 110, 180, 300, 400 at 0, 1, 2, 3, linear within each.
    #[test]
    fn the_max_axis_draws_its_bands_at_equal_height() {
        for (g, y) in [(110.0, 0.0), (145.0, 0.5), (180.0, 1.0), (240.0, 1.5), (300.0, 2.0), (350.0, 2.5), (400.0, 3.0)]
        {
            assert!((y_of(g) - y).abs() < 1e-12, "{g}: {}", y_of(g));
            assert!((max_at(y) - g).abs() < 1e-9, "{y}: {}", max_at(y));
        }
        assert_eq!((y_of(50.0), y_of(900.0)), (0.0, 3.0));
    }
}
