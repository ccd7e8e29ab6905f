//! A study's figures and its page: LBGI/HBGI grouped by subject with a bar per entry (the paper's
//! risk figure), one CVGA with every entry's lanes, each entry's glucose bands; `study.html`, one
//! self-contained page (the SVGs inlined) with the paper's tables beside aptrial's numbers and
//! the comparisons.

use super::tables::{Row, StudyDoc, TABLE4, TABLE5};
use super::{Entry, Loaded, Study};
use crate::error::{Error, Result};
use crate::metrics::stats::Summary as Distribution;
use crate::report::html::{SCRIPT, STYLE, esc, strip_xml_decl};
use crate::report::plots::{self, DrawResult, PlotCohort, PlotData, cohort_color};
use plotters::prelude::*;
use std::fmt::Write;

/// A study figure: its file stem, its title, its SVG.
pub struct StudyFigure {
    pub name: String,
    pub title: String,
    pub svg: String,
}

/// Whether `file` is a name [`figures`] may write (`<name>.svg`): a study owns such files in its
/// folder, so one that this study's entries no longer give (a renamed or removed entry's) is
/// removed when the study is written.
pub fn is_figure_file(file: &str) -> bool {
    let Some(stem) = file.strip_suffix(".svg") else { return false };
    [RISK, CVGA].contains(&stem)
        || [GLUCOSE, OBSERVER].iter().any(|p| stem.strip_prefix(p).is_some_and(|label| !label.is_empty()))
}

/// The study-wide figures' names.
const RISK: &str = "risk";
const CVGA: &str = "cvga";
/// The prefixes of an entry's figures (then the entry's folder name).
const GLUCOSE: &str = "glucose-";
const OBSERVER: &str = "observer-";

/// The figures: risk.svg, cvga.svg, glucose-<entry folder>.svg per entry, and
/// observer-<entry folder>.svg per entry that traced an observer's lanes.
pub fn figures(study: &Study, loaded: &[Loaded]) -> Result<Vec<StudyFigure>> {
    let mut out = Vec::new();
    let mut svg = String::new();
    // the scenarios: the entries that are rows of the paper's tables
    let rows: Vec<(&Entry, &Loaded)> = study.entries.iter().zip(loaded).filter(|(e, _)| e.tables).collect();
    risk(&study.name, &rows, &mut svg).map_err(|e| Error::Plot { plot: "risk.svg".into(), message: e.to_string() })?;
    out.push(StudyFigure { name: RISK.into(), title: "LBGI and HBGI by subject and entry".into(), svg });
    // one grid, every entry's cohorts as series
    let all = PlotData {
        title: study.name.clone(),
        duration_min: rows.iter().map(|(_, l)| l.plots.duration_min).fold(0.0, f64::max),
        meals: Vec::new(),
        plan: Default::default(),
        observer: Vec::new(),
        cohorts: rows
            .iter()
            .flat_map(|(e, l)| {
                l.plots
                    .cohorts
                    .iter()
                    .map(move |c| PlotCohort { label: format!("{} {}", e.label, c.label), ..c.clone() })
            })
            .collect(),
    };
    out.push(StudyFigure {
        name: CVGA.into(),
        title: "Control-variability grid, every entry".into(),
        svg: plots::draw("cvga", &all, "cvga")?,
    });
    for (e, l) in study.entries.iter().zip(loaded) {
        let name = format!("{GLUCOSE}{}", super::folder_name(&e.label));
        let data = PlotData { title: format!("{} ({})", e.label, l.plots.title), ..l.plots.clone() };
        let svg = plots::draw("glucose", &data, &name)?;
        out.push(StudyFigure { name, title: format!("Glucose over time: {}", e.label), svg });
        if !data.observer.is_empty() {
            let name = format!("{OBSERVER}{}", super::folder_name(&e.label));
            let svg = plots::draw("observer", &data, &name)?;
            out.push(StudyFigure { name, title: format!("Observer estimates: {}", e.label), svg });
        }
    }
    Ok(out)
}

/// The cohort labels in order of first appearance over the entries.
fn subjects(rows: &[(&Entry, &Loaded)]) -> Vec<String> {
    let mut s: Vec<String> = Vec::new();
    for (_, l) in rows {
        for c in &l.plots.cohorts {
            if !s.contains(&c.label) {
                s.push(c.label.clone());
            }
        }
    }
    s
}

/// LBGI and HBGI, a group of bars per subject, a bar per entry (its cohort mean; the whisker the
/// lanes' 5–95 %).
fn risk(name: &str, rows: &[(&Entry, &Loaded)], svg: &mut String) -> DrawResult {
    let root = SVGBackend::with_string(svg, (1100, 460)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(&format!("Risk indices — {name}: cohort mean and 5–95 % of lanes"), ("sans-serif", 20))?;
    let subjects = subjects(rows);
    let ne = rows.len();
    let width = (subjects.len() * (ne + 1)) as f64;
    type Pick = fn(&PlotCohort) -> Option<Distribution>;
    let pick: [(&str, Pick); 2] = [("LBGI", |c| c.lbgi), ("HBGI", |c| c.hbgi)];
    for (panel, (title, get)) in root.split_evenly((1, 2)).iter().zip(pick) {
        let top = rows
            .iter()
            .flat_map(|(_, l)| l.plots.cohorts.iter().filter_map(get))
            .map(|s| s.p95.max(s.mean))
            .fold(0.0f64, f64::max);
        let mut chart = ChartBuilder::on(panel)
            .caption(title, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50)
            .build_cartesian_2d(-1f64..width, 0f64..(top * 1.15).max(1.0))?;
        let group_at = |g: usize| (g * (ne + 1)) as f64 + 0.5 * (ne as f64 - 1.0);
        chart.configure_mesh().disable_x_mesh().x_labels(0).y_desc("risk index").draw()?;
        for (g, s) in subjects.iter().enumerate() {
            chart.draw_series(std::iter::once(Text::new(
                s.clone(),
                (group_at(g) - 0.4, 0.0),
                ("sans-serif", 14).into_font().color(&BLACK).pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Left,
                    plotters::style::text_anchor::VPos::Top,
                )),
            )))?;
            for (e, (entry, l)) in rows.iter().enumerate() {
                let Some(c) = l.plots.cohorts.iter().find(|c| &c.label == s) else { continue };
                let Some(v) = get(c) else { continue };
                let x = (g * (ne + 1) + e) as f64;
                let color = cohort_color(e);
                let bar = chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.4, 0.0), (x + 0.4, v.mean)],
                    color.mix(0.8).filled(),
                )))?;
                if g == 0 {
                    bar.label(entry.label.clone())
                        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled()));
                }
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x, v.p5), (x, v.p95)],
                    BLACK.stroke_width(1),
                )))?;
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn num(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() && x != 0.0 && x.abs() < 0.01 => format!("{x:.2e}"),
        Some(x) if x.is_finite() => format!("{x:.2}"),
        _ => "–".into(),
    }
}

fn paper_table(h: &mut String, id: &str, caption: &str, columns: &[(&str, &str)], rows: &[Row]) {
    let _ =
        writeln!(h, "<table id=\"{id}\"><caption>{}</caption><thead><tr><th>Subject</th><th>Entry</th>", esc(caption));
    for (_, head) in columns {
        let _ = write!(h, "<th>{}</th><th>paper</th><th>Δ</th>", esc(head));
    }
    h.push_str("</tr></thead><tbody>\n");
    let mut last = "";
    for r in rows {
        let subject = if r.subject == last { String::new() } else { esc(&r.subject) };
        last = &r.subject;
        let _ = write!(h, "<tr><td>{subject}</td><td>{}</td>", esc(&r.entry));
        for c in &r.cells {
            let _ = write!(
                h,
                "<td>{}</td><td class=\"paper\">{}</td><td>{}</td>",
                num(c.aptrial),
                num(c.paper),
                num(c.difference)
            );
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</tbody></table>\n");
}

/// study.html.
pub fn html(doc: &StudyDoc, figures: &[StudyFigure]) -> String {
    let mut h = String::new();
    let _ = writeln!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>aptrial study: {}</title>\
         <style>{STYLE}caption{{font-weight:bold;text-align:left}}.paper{{color:#555}}</style><script>{SCRIPT}</script>\
         </head><body>",
        esc(&doc.name)
    );
    let _ = writeln!(h, "<h1>{}</h1><p>{}</p>", esc(&doc.name), esc(&doc.description));
    h.push_str("<h2>Entries</h2><table id=\"entries\"><thead><tr><th>Entry</th><th>Trial</th><th>Run</th><th>Precision</th><th>Published numbers</th></tr></thead><tbody>\n");
    for e in &doc.entries {
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{} {}</td><td>{}</td></tr>",
            esc(&e.label),
            esc(&e.trial),
            if e.ran { "run now" } else { "reused" },
            esc(&e.backend),
            esc(&e.precision),
            esc(e.reference.as_deref().unwrap_or("–"))
        );
    }
    h.push_str("</tbody></table>\n");
    h.push_str("<h2>The paper's tables</h2><p>aptrial's cohort means beside the trial's published values (Δ = aptrial − paper).</p>\n");
    paper_table(&mut h, "table4", "Table 4: time spent in ranges", &TABLE4, &doc.table4);
    paper_table(&mut h, "table5", "Table 5: mean glucose, CoV, HbA1c", &TABLE5, &doc.table5);
    if !doc.comparisons.is_empty() {
        h.push_str("<h2>Comparisons</h2>\n");
    }
    for c in &doc.comparisons {
        let how = if c.paired {
            "paired t-test across lanes (lane k is the same virtual patient in both)"
        } else {
            "UNPAIRED: the lanes are not the same virtual patients; Welch's t-test"
        };
        let _ = writeln!(
            h,
            "<table class=\"comparison\"><caption>{} − {}: {how}</caption><thead><tr><th>Cohort</th><th>Metric</th>\
             <th>n</th><th>{}</th><th>{}</th><th>Δ</th><th>95 % CI</th><th>t</th><th>p</th></tr></thead><tbody>",
            esc(&c.b),
            esc(&c.a),
            esc(&c.a),
            esc(&c.b)
        );
        for co in &c.cohorts {
            for (m, t) in &co.tests {
                let _ = writeln!(
                    h,
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>[{}, {}]</td><td>{}</td><td>{}</td></tr>",
                    esc(&co.cohort),
                    esc(m),
                    t.n,
                    num(Some(t.mean_a)),
                    num(Some(t.mean_b)),
                    num(Some(t.difference)),
                    num(Some(t.ci95[0])),
                    num(Some(t.ci95[1])),
                    num(Some(t.t)),
                    if t.p < 1e-4 { format!("{:.1e}", t.p) } else { format!("{:.4}", t.p) }
                );
            }
        }
        h.push_str("</tbody></table>\n");
    }
    h.push_str("<h2>Figures</h2>\n");
    for f in figures {
        let _ = writeln!(
            h,
            "<figure class=\"plot\" id=\"fig-{}\"><figcaption><b>{}</b></figcaption>\n{}\n</figure>",
            esc(&f.name),
            esc(&f.title),
            strip_xml_decl(&f.svg)
        );
    }
    let _ = writeln!(
        h,
        "<p class=\"note\">aptrial {} · study.json holds every number of this page.</p></body></html>",
        doc.aptrial_version
    );
    h
}
