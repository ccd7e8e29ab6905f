//! lanes.parquet: lanes.csv's rows as a typed Parquet file, written as the chunks finish and read
//! back by `aptrial merge` and `aptrial report`. Columns and names are lanes.csv's: `cohort` and
//! `lane` INT64; the parameters, initial states and metrics DOUBLE (the metrics null where
//! lanes.csv leaves them empty); `subject`, `cvga_zone` (null likewise) and `status` dictionary
//! strings. zstd; one row group per [`ROW_GROUP_LANES`] lanes of a cohort (lane l in group
//! ⌊l / ROW_GROUP_LANES⌋, a cohort's groups apart from the next's), so the file depends on the
//! rows alone: a run's, whatever its chunks, and a merge of
//! its shards' are the same bytes.

mod read;
mod write;

pub use read::LanesReader;
pub use write::LanesWriter;

use crate::metrics::{CvgaZone, LaneMetrics, METRIC_NAMES};
pub use crate::report::output::LaneStatus;
use crate::report::output::{LANE_COLUMNS, lanes_header, subject_name};
use crate::run::CohortResult;
use crate::sim::LaneOutcome;
use crate::sim::sampling::LaneSpec;
use crate::trial::Trial;
use parquet::basic::{Compression, Type as Physical, ZstdLevel};
use parquet::errors::ParquetError;
use parquet::file::properties::{WriterProperties, WriterPropertiesPtr};
use parquet::schema::types::{ColumnPath, SchemaDescPtr, SchemaDescriptor, Type};
use std::sync::Arc;

/// Lanes of a cohort per row group (the last of a cohort may have fewer).
pub const ROW_GROUP_LANES: usize = 1 << 18;
/// zstd's level: the fastest of the ordinary levels (-1 made 10^6 lanes' file 7 % larger and
/// saved little: the encoding, the copies and the fresh pages cost as much as the compression).
const ZSTD_LEVEL: i32 = 1;
/// The parameter and initial-state columns after `cohort`, `subject`, `lane`.
const INPUTS: usize = LANE_COLUMNS.len() - 3;
/// Where each kind of column starts.
const FIRST_INPUT: usize = 3;
const FIRST_METRIC: usize = FIRST_INPUT + INPUTS;
const ZONE: usize = FIRST_METRIC + METRIC_NAMES.len();
const STATUS: usize = ZONE + 1;

/// Consecutive rows of one cohort's lanes, column by column.
#[derive(Clone, Debug, PartialEq)]
pub struct LaneRows {
    pub cohort: usize,
    pub subject: String,
    pub lane: Vec<i64>,
    /// The [`INPUTS`] parameter and initial-state columns, a value per lane.
    pub inputs: Vec<Vec<f64>>,
    pub status: Vec<LaneStatus>,
    /// The metric columns, a value per lane whose status is ok (in lane order).
    pub metrics: Vec<Vec<f64>>,
    /// The CVGA zone of each lane whose status is ok.
    pub zone: Vec<CvgaZone>,
}

impl LaneRows {
    pub fn empty(cohort: usize, subject: String) -> LaneRows {
        LaneRows {
            cohort,
            subject,
            lane: Vec::new(),
            inputs: vec![Vec::new(); INPUTS],
            status: Vec::new(),
            metrics: vec![Vec::new(); METRIC_NAMES.len()],
            zone: Vec::new(),
        }
    }

    /// The rows of a cohort's (chunk of) results; `j` is the cohort's position in the trial.
    pub fn of(trial: &Trial, j: usize, r: &CohortResult) -> LaneRows {
        let c = &trial.cohorts[j];
        LaneRows::of_lanes(c.index, subject_name(c), &r.specs, &r.outcomes, &r.metrics)
    }

    /// The rows of lanes `specs` of cohort `cohort` (the trial's index) with their outcomes and
    /// metrics.
    pub fn of_lanes(
        cohort: usize,
        subject: String,
        specs: &[LaneSpec],
        outcomes: &[LaneOutcome],
        metrics: &[Option<LaneMetrics>],
    ) -> LaneRows {
        let mut rows = LaneRows::empty(cohort, subject);
        let n = specs.len();
        rows.lane.reserve_exact(n);
        rows.status.reserve_exact(n);
        for col in &mut rows.inputs {
            col.reserve_exact(n);
        }
        for (k, spec) in specs.iter().enumerate() {
            rows.lane.push(spec.index as i64);
            for (col, v) in rows.inputs.iter_mut().zip(spec.params.to_array().iter().chain(spec.x0.iter())) {
                col.push(*v);
            }
            let (status, with) = LaneStatus::of(&metrics[k], &outcomes[k]);
            rows.status.push(status);
            if let Some(m) = with {
                for (col, v) in rows.metrics.iter_mut().zip(m.values) {
                    col.push(v);
                }
                rows.zone.push(m.zone);
            }
        }
        rows
    }

    pub fn len(&self) -> usize {
        self.lane.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lane.is_empty()
    }

    /// Each lane's metrics (None where its status is not ok).
    pub fn lane_metrics(&self) -> Vec<Option<LaneMetrics>> {
        let mut ok = 0;
        self.status
            .iter()
            .map(|s| {
                (*s == LaneStatus::Ok).then(|| {
                    let m = LaneMetrics { values: std::array::from_fn(|i| self.metrics[i][ok]), zone: self.zone[ok] };
                    ok += 1;
                    m
                })
            })
            .collect()
    }

    /// Appends rows `from..to` of `other` (the same cohort's).
    fn extend_from(&mut self, other: &LaneRows, from: usize, to: usize) {
        let ok_before = other.status[..from].iter().filter(|s| **s == LaneStatus::Ok).count();
        let ok_in = other.status[from..to].iter().filter(|s| **s == LaneStatus::Ok).count();
        self.lane.extend_from_slice(&other.lane[from..to]);
        for (a, b) in self.inputs.iter_mut().zip(&other.inputs) {
            a.extend_from_slice(&b[from..to]);
        }
        self.status.extend_from_slice(&other.status[from..to]);
        for (a, b) in self.metrics.iter_mut().zip(&other.metrics) {
            a.extend_from_slice(&b[ok_before..ok_before + ok_in]);
        }
        self.zone.extend_from_slice(&other.zone[ok_before..ok_before + ok_in]);
    }
}

/// The schema: lanes.csv's columns, typed.
fn schema() -> std::result::Result<SchemaDescPtr, ParquetError> {
    let mut fields = Vec::with_capacity(STATUS + 1);
    for (i, name) in lanes_header().into_iter().enumerate() {
        let (physical, required, string) = match i {
            0 | 2 => (Physical::INT64, true, false),
            1 | STATUS => (Physical::BYTE_ARRAY, true, true),
            ZONE => (Physical::BYTE_ARRAY, false, true),
            i if i < FIRST_METRIC => (Physical::DOUBLE, true, false),
            _ => (Physical::DOUBLE, false, false),
        };
        let mut t = Type::primitive_type_builder(name, physical).with_repetition(if required {
            parquet::basic::Repetition::REQUIRED
        } else {
            parquet::basic::Repetition::OPTIONAL
        });
        if string {
            t = t.with_logical_type(Some(parquet::basic::LogicalType::String));
        }
        fields.push(Arc::new(t.build()?));
    }
    let root = Type::group_type_builder("lanes").with_fields(fields).build()?;
    Ok(Arc::new(SchemaDescriptor::new(Arc::new(root))))
}

/// zstd, dictionaries for the string columns only, the writer named with aptrial's version.
fn properties() -> std::result::Result<WriterPropertiesPtr, ParquetError> {
    let mut p = WriterProperties::builder()
        .set_created_by(format!("aptrial {} (parquet-rs)", env!("CARGO_PKG_VERSION")))
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(ZSTD_LEVEL)?))
        .set_dictionary_enabled(false);
    for name in [lanes_header()[1], "cvga_zone", "status"] {
        p = p.set_column_dictionary_enabled(ColumnPath::from(name), true);
    }
    Ok(Arc::new(p.build()))
}
