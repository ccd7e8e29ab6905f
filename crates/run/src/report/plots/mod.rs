//! The figures of a run, drawn with plotters as SVG and rasterized to PNG with resvg (the text in
//! the embedded DejaVu Sans, so a PNG looks the same on every machine): the CVGA, the glucose and
//! insulin percentile bands per cohort, LBGI/HBGI per cohort, and the observer's estimates against
//! the true states when lanes of an observer's cohort were traced.

mod cvga;
mod data;
mod envelope;
pub mod observer;
mod risk;

pub use data::{MAX_PLAN_WINDOWS, PlanWindow, PlanWindows, PlotCohort, PlotData, letter, read_json, read_observer};

use crate::error::{Error, Result};
use plotters::style::RGBColor;

/// Lanes above which the CVGA draws a density instead of one dot per lane.
pub const CVGA_DOT_LIMIT: usize = 5000;

/// A drawn figure: its file stem and its SVG text.
#[derive(Clone, Debug)]
pub struct Figure {
    pub name: &'static str,
    pub title: &'static str,
    pub svg: String,
}

/// The figures, in the order the report shows them.
pub const FIGURES: [(&str, &str); 4] = [
    ("cvga", "Control-variability grid analysis"),
    ("glucose", "Glucose over time"),
    ("insulin", "Insulin infusion over time"),
    ("risk", "Low and high blood glucose risk"),
];

/// What a figure's drawing returns (plotters' errors boxed).
pub type DrawResult = std::result::Result<(), Box<dyn std::error::Error>>;

/// One colour per cohort (Tableau 10, repeating).
pub fn cohort_color(i: usize) -> RGBColor {
    const P: [(u8, u8, u8); 10] = [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ];
    let (r, g, b) = P[i % P.len()];
    RGBColor(r, g, b)
}

/// The observer figure, drawn after [`FIGURES`] when the run traced a lane of an observer's
/// cohort (`observer::ObserverTrace`).
pub const OBSERVER_FIGURE: (&str, &str) = ("observer", "Observer estimates against the true states");

/// Draws every figure of `data`: [`FIGURES`], and [`OBSERVER_FIGURE`] when it has observer traces.
pub fn draw_all(data: &PlotData) -> Result<Vec<Figure>> {
    let observer = (!data.observer.is_empty()).then_some(OBSERVER_FIGURE);
    FIGURES
        .iter()
        .copied()
        .chain(observer)
        .map(|(name, title)| Ok(Figure { name, title, svg: draw(name, data, name)? }))
        .collect()
}

/// The SVG of figure `name` (one of [`FIGURES`]) of `data`; errors name the plot as `file`.svg.
pub fn draw(name: &str, data: &PlotData, file: &str) -> Result<String> {
    let mut svg = String::new();
    let drawn = match name {
        "cvga" => cvga::draw(data, &mut svg),
        "glucose" => envelope::draw(data, envelope::Quantity::Glucose, &mut svg),
        "insulin" => envelope::draw(data, envelope::Quantity::Insulin, &mut svg),
        "observer" => observer::draw(data, &mut svg),
        _ => risk::draw(data, &mut svg),
    };
    drawn.map_err(|e| Error::Plot { plot: format!("{file}.svg"), message: e.to_string() })?;
    Ok(svg)
}

/// The PNG of an SVG drawn by [`draw_all`].
pub fn rasterize(name: &str, svg: &str) -> Result<Vec<u8>> {
    let err = |message: String| Error::Plot { plot: format!("{name}.png"), message };
    let mut opt = resvg::usvg::Options::default();
    opt.fontdb_mut().load_font_data(dejavu::sans::regular().to_vec());
    opt.fontdb_mut().set_sans_serif_family("DejaVu Sans");
    opt.font_family = "DejaVu Sans".to_string();
    let tree = resvg::usvg::Tree::from_str(svg, &opt).map_err(|e| err(e.to_string()))?;
    let size = tree.size().to_int_size();
    let mut pixmap = resvg::tiny_skia::Pixmap::new(size.width(), size.height())
        .ok_or_else(|| err(format!("can't allocate {}x{} pixels", size.width(), size.height())))?;
    resvg::render(&tree, resvg::tiny_skia::Transform::default(), &mut pixmap.as_mut());
    pixmap.encode_png().map_err(|e| err(e.to_string()))
}

/// The plot files of `data`: NAME.svg and NAME.png of every figure, as (file name, bytes).
pub fn plot_files(figures: &[Figure]) -> Result<Vec<(String, Vec<u8>)>> {
    // the figures rasterized in parallel: a tenth of a second of a big run's time outside the
    // simulation
    use rayon::prelude::*;
    let pngs = figures.par_iter().map(|f| rasterize(f.name, &f.svg)).collect::<Result<Vec<_>>>()?;
    let mut files = Vec::with_capacity(2 * figures.len());
    for (f, png) in figures.iter().zip(pngs) {
        files.push((format!("{}.svg", f.name), f.svg.clone().into_bytes()));
        files.push((format!("{}.png", f.name), png));
    }
    Ok(files)
}
