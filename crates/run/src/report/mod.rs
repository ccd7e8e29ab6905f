//! What a run leaves for its reader: `output` (summary.json, lanes.csv, bands.csv, traces.csv),
//! `summary` (summary.json's one schema, written and read), `files` (writing a set of files all or nothing), `plots` (the figures), `html` (the
//! self-contained report page), `terminal` (the tables `aptrial run` prints), `text` (fast CSV text: numbers as `Display` writes
//! them, rows formatted in parallel).

pub mod histograms;
pub mod html;
pub mod lanes_parquet;
pub mod output;
pub mod plots;
pub mod summary;
pub mod terminal;
pub mod text;
