//! lanes.parquet: lanes.csv's rows as a typed Parquet file, written as the chunks finish and read
//! back by `aptrial merge` and `aptrial report`. Columns and names are lanes.csv's: `cohort` and
//! `lane` INT64; the parameters, initial states and metrics DOUBLE (the metrics null where
//! lanes.csv leaves them empty); `subject`, `cvga_zone` (null likewise) and `status` dictionary
//! strings. zstd; one row group per [`ROW_GROUP_LANES`] lanes of a cohort (lane l in group
//! ⌊l / ROW_GROUP_LANES⌋, a cohort's groups apart from the next's), so the file depends on the
//! rows alone: a run's, whatever its chunks, and a merge of
//! its shards' are the same bytes.

use crate::metrics::{CvgaZone, LaneMetrics, METRIC_NAMES};
use crate::report::output::{LANE_COLUMNS, lanes_header, subject_name};
use crate::report::text;
use crate::run::CohortResult;
use crate::sim::LaneOutcome;
use crate::sim::sampling::LaneSpec;
use crate::trial::Trial;
use bytes::Bytes;
use parquet::basic::{Compression, Type as Physical, ZstdLevel};
use parquet::column::reader::ColumnReader;
use parquet::column::writer::{ColumnCloseResult, ColumnWriter, get_column_writer};
use parquet::data_type::ByteArray;
use parquet::errors::ParquetError;
use parquet::file::properties::{WriterProperties, WriterPropertiesPtr};
use parquet::file::reader::FileReader;
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::file::writer::{SerializedFileWriter, SerializedPageWriter, TrackedWrite};
use parquet::schema::types::{ColumnPath, SchemaDescPtr, SchemaDescriptor, Type};
use rayon::prelude::*;
use std::fs::File;
use std::io::Write;
use std::path::Path;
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

/// A lane's status, as lanes.csv's `status` column writes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LaneStatus {
    /// `ok`: the lane has metrics.
    Ok,
    /// `diverged@MINUTE`.
    Diverged(f64),
    /// `no-samples`: too few samples for metrics.
    NoSamples,
}

impl LaneStatus {
    /// Appends the status's text.
    pub fn push_text(&self, out: &mut Vec<u8>) {
        match self {
            LaneStatus::Ok => out.extend_from_slice(b"ok"),
            LaneStatus::Diverged(t) => {
                out.extend_from_slice(b"diverged@");
                text::push_f64(out, *t);
            }
            LaneStatus::NoSamples => out.extend_from_slice(b"no-samples"),
        }
    }

    /// Reads the status's text.
    pub fn parse(s: &str) -> std::result::Result<LaneStatus, String> {
        match s {
            "ok" => Ok(LaneStatus::Ok),
            "no-samples" => Ok(LaneStatus::NoSamples),
            _ => match s.strip_prefix("diverged@").map(str::parse::<f64>) {
                Some(Ok(t)) if t.is_finite() => Ok(LaneStatus::Diverged(t)),
                Some(_) => Err(format!("status: `{s}`: not a minute after diverged@")),
                None => Err(format!("status: expected ok, diverged@<minute> or no-samples, found `{s}`")),
            },
        }
    }
}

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
            match (&metrics[k], outcomes[k].diverged_at_min) {
                (Some(m), None) => {
                    rows.status.push(LaneStatus::Ok);
                    for (col, v) in rows.metrics.iter_mut().zip(m.values) {
                        col.push(v);
                    }
                    rows.zone.push(m.zone);
                }
                (_, Some(t)) => rows.status.push(LaneStatus::Diverged(t)),
                (None, None) => rows.status.push(LaneStatus::NoSamples),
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

fn io(e: ParquetError) -> std::io::Error {
    std::io::Error::other(e)
}

/// Writes lanes.parquet to `W` as rows are pushed, a row group at a time.
pub struct LanesWriter<W: Write + Send> {
    file: SerializedFileWriter<W>,
    schema: SchemaDescPtr,
    props: WriterPropertiesPtr,
    /// The row group being filled.
    pending: Option<LaneRows>,
    /// Whether a row group's columns are encoded in parallel (on the current rayon pool).
    parallel: bool,
}

impl<W: Write + Send> LanesWriter<W> {
    /// A writer to `w` that encodes a row group's columns in parallel on the current rayon pool
    /// (`parallel`), or one after another on the calling thread.
    pub fn new(w: W, parallel: bool) -> std::io::Result<LanesWriter<W>> {
        let (schema, props) = (schema().map_err(io)?, properties().map_err(io)?);
        let file = SerializedFileWriter::new(w, schema.root_schema_ptr(), props.clone()).map_err(io)?;
        Ok(LanesWriter { file, schema, props, pending: None, parallel })
    }

    /// Appends rows (after every row pushed before, in lane order within a cohort); full row
    /// groups are encoded and written.
    pub fn push(&mut self, rows: LaneRows) -> std::io::Result<()> {
        let group = |lane: i64| lane as usize / ROW_GROUP_LANES;
        let mut from = 0;
        while from < rows.len() {
            let g = group(rows.lane[from]);
            if self
                .pending
                .as_ref()
                .is_some_and(|p| p.cohort != rows.cohort || p.lane.last().map(|&l| group(l)) != Some(g))
            {
                self.flush()?;
            }
            let to = from + rows.lane[from..].iter().position(|&l| group(l) != g).unwrap_or(rows.len() - from);
            match &mut self.pending {
                Some(p) => p.extend_from(&rows, from, to),
                None if from == 0 && to == rows.len() => {
                    self.pending = Some(rows);
                    break;
                }
                None => {
                    let mut p = LaneRows::empty(rows.cohort, rows.subject.clone());
                    p.extend_from(&rows, from, to);
                    self.pending = Some(p);
                }
            }
            from = to;
        }
        // a group that ends where the next begins is written now
        if self
            .pending
            .as_ref()
            .and_then(|p| p.lane.last())
            .is_some_and(|&l| (l as usize + 1).is_multiple_of(ROW_GROUP_LANES))
        {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the pending rows as a row group.
    fn flush(&mut self) -> std::io::Result<()> {
        let Some(rows) = self.pending.take() else { return Ok(()) };
        let columns = 0..self.schema.num_columns();
        let one = |i| encode(&rows, i, &self.schema, &self.props);
        let encoded: Vec<(Vec<u8>, ColumnCloseResult)> = if self.parallel {
            columns.into_par_iter().map(one).collect::<std::result::Result<_, _>>()
        } else {
            columns.map(one).collect::<std::result::Result<_, _>>()
        }
        .map_err(io)?;
        let mut group = self.file.next_row_group().map_err(io)?;
        for (bytes, close) in encoded {
            group.append_column(&Bytes::from(bytes), close).map_err(io)?;
        }
        group.close().map_err(io)?;
        Ok(())
    }

    /// Writes the last row group and the footer; returns the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.flush()?;
        self.file.into_inner().map_err(io)
    }
}

/// Column `i` of `rows` as an encoded column chunk (its bytes and what the row group needs).
fn encode(
    rows: &LaneRows,
    i: usize,
    schema: &SchemaDescriptor,
    props: &WriterPropertiesPtr,
) -> std::result::Result<(Vec<u8>, ColumnCloseResult), ParquetError> {
    let mut sink = TrackedWrite::new(Vec::new());
    let close = {
        let pages = SerializedPageWriter::new(&mut sink);
        let mut w = get_column_writer(schema.column(i), props.clone(), Box::new(pages));
        let ok: Vec<i16> = rows.status.iter().map(|s| i16::from(*s == LaneStatus::Ok)).collect();
        match (&mut w, i) {
            (ColumnWriter::Int64ColumnWriter(w), 0) => {
                w.write_batch(&vec![rows.cohort as i64; rows.len()], None, None)?;
            }
            (ColumnWriter::Int64ColumnWriter(w), _) => {
                w.write_batch(&rows.lane, None, None)?;
            }
            (ColumnWriter::ByteArrayColumnWriter(w), 1) => {
                w.write_batch(&vec![ByteArray::from(rows.subject.as_str()); rows.len()], None, None)?;
            }
            (ColumnWriter::ByteArrayColumnWriter(w), ZONE) => {
                let zones: Vec<ByteArray> = rows.zone.iter().map(|z| ByteArray::from(z.name())).collect();
                w.write_batch(&zones, Some(&ok), None)?;
            }
            (ColumnWriter::ByteArrayColumnWriter(w), _) => {
                let mut buf = Vec::new();
                let status: Vec<ByteArray> = rows
                    .status
                    .iter()
                    .map(|s| {
                        buf.clear();
                        s.push_text(&mut buf);
                        ByteArray::from(buf.clone())
                    })
                    .collect();
                w.write_batch(&status, None, None)?;
            }
            (ColumnWriter::DoubleColumnWriter(w), i) if i < FIRST_METRIC => {
                w.write_batch(&rows.inputs[i - FIRST_INPUT], None, None)?;
            }
            (ColumnWriter::DoubleColumnWriter(w), i) => {
                w.write_batch(&rows.metrics[i - FIRST_METRIC], Some(&ok), None)?;
            }
            _ => return Err(ParquetError::General(format!("column {i} has no writer of its type"))),
        }
        w.close()?
    };
    Ok((sink.into_inner()?, close))
}

/// A lanes.parquet opened for reading, its schema checked.
pub struct LanesReader {
    file: SerializedFileReader<File>,
}

impl LanesReader {
    /// Opens `path`; an error says what is wrong (the caller names the file).
    pub fn open(path: &Path) -> std::result::Result<LanesReader, String> {
        let f = File::open(path).map_err(|e| format!("can't read it: {e}"))?;
        let file =
            SerializedFileReader::new(f).map_err(|e| format!("not a readable Parquet file ({e}; truncated?)"))?;
        let want = schema().map_err(|e| e.to_string())?;
        let got = file.metadata().file_metadata().schema_descr();
        let shape = |s: &SchemaDescriptor| -> Vec<(String, Physical, i16)> {
            s.columns().iter().map(|c| (c.name().to_string(), c.physical_type(), c.max_def_level())).collect()
        };
        if shape(got) != shape(&want) {
            let names: Vec<String> = got.columns().iter().map(|c| c.name().to_string()).collect();
            return Err(format!(
                "its columns ({}) are not this version's lanes.parquet columns ({})",
                names.join(","),
                lanes_header().join(",")
            ));
        }
        Ok(LanesReader { file })
    }

    pub fn row_groups(&self) -> usize {
        self.file.metadata().num_row_groups()
    }

    /// Rows in all.
    pub fn rows(&self) -> i64 {
        self.file.metadata().file_metadata().num_rows()
    }

    /// Row group `g`'s rows (one cohort's; an error if it holds more than one).
    pub fn read(&self, g: usize) -> std::result::Result<LaneRows, String> {
        let here = |m: String| format!("row group {g}: {m}");
        let group = self.file.get_row_group(g).map_err(|e| here(e.to_string()))?;
        let n = usize::try_from(group.metadata().num_rows()).map_err(|_| here("a negative row count".into()))?;
        let names = lanes_header();
        let column = |i: usize| group.get_column_reader(i).map_err(|e| here(format!("{}: {e}", names[i])));
        let mut def = Vec::new();
        let longs = |i: usize| -> std::result::Result<Vec<i64>, String> {
            match column(i)? {
                ColumnReader::Int64ColumnReader(mut r) => {
                    read_all(n, |k, v| r.read_records(k, None, None, v)).map_err(|e| here(format!("{}: {e}", names[i])))
                }
                _ => Err(here(format!("{}: not INT64", names[i]))),
            }
        };
        let cohort = longs(0)?;
        let lane = longs(2)?;
        let strings = |i: usize, def: Option<&mut Vec<i16>>| -> std::result::Result<Vec<String>, String> {
            let values = match column(i)? {
                ColumnReader::ByteArrayColumnReader(mut r) => {
                    let mut d = def;
                    read_all(n, |k, v| r.read_records(k, d.as_deref_mut(), None, v))
                }
                _ => return Err(here(format!("{}: not a string", names[i]))),
            }
            .map_err(|e| here(format!("{}: {e}", names[i])))?;
            values
                .into_iter()
                .map(|b| String::from_utf8(b.data().to_vec()).map_err(|_| here(format!("{}: not UTF-8", names[i]))))
                .collect()
        };
        let subjects = strings(1, None)?;
        let status_text = strings(STATUS, None)?;
        let status: Vec<LaneStatus> =
            status_text.iter().map(|s| LaneStatus::parse(s)).collect::<std::result::Result<_, _>>().map_err(here)?;
        let ok: Vec<i16> = status.iter().map(|s| i16::from(*s == LaneStatus::Ok)).collect();
        let zone_text = strings(ZONE, Some(&mut def))?;
        if def != ok {
            return Err(here("cvga_zone is not set exactly where status is ok".into()));
        }
        let zone: Vec<CvgaZone> = zone_text
            .iter()
            .map(|z| {
                CvgaZone::ALL
                    .into_iter()
                    .find(|x| x.name() == z)
                    .ok_or_else(|| here(format!("cvga_zone: `{z}` is not a zone")))
            })
            .collect::<std::result::Result<_, _>>()?;
        let mut doubles = |i: usize, optional: bool| -> std::result::Result<Vec<f64>, String> {
            def.clear();
            let v = match column(i)? {
                ColumnReader::DoubleColumnReader(mut r) => {
                    let d = optional.then_some(&mut def);
                    let mut d = d;
                    read_all(n, |k, v| r.read_records(k, d.as_deref_mut(), None, v))
                }
                _ => return Err(here(format!("{}: not DOUBLE", names[i]))),
            }
            .map_err(|e| here(format!("{}: {e}", names[i])))?;
            if optional && def != ok {
                return Err(here(format!("{}: not set exactly where status is ok", names[i])));
            }
            Ok(v)
        };
        let inputs = (FIRST_INPUT..FIRST_METRIC).map(|i| doubles(i, false)).collect::<std::result::Result<_, _>>()?;
        let metrics = (FIRST_METRIC..ZONE).map(|i| doubles(i, true)).collect::<std::result::Result<_, _>>()?;
        let (Some(&c), Some(s)) = (cohort.first(), subjects.first()) else {
            return Err(here("no rows".into()));
        };
        if cohort.iter().any(|&x| x != c) || subjects.iter().any(|x| x != s) {
            return Err(here("rows of more than one cohort".into()));
        }
        let c = usize::try_from(c).map_err(|_| here(format!("cohort {c} is not an index")))?;
        Ok(LaneRows { cohort: c, subject: s.clone(), lane, inputs, status, metrics, zone })
    }
}

/// Reads a column chunk's `n` records through `read(k, values)` (which reads up to `k` records,
/// appends their values and returns (records, values, levels)); an error unless there are exactly `n`.
fn read_all<T>(
    n: usize,
    mut read: impl FnMut(usize, &mut Vec<T>) -> std::result::Result<(usize, usize, usize), ParquetError>,
) -> std::result::Result<Vec<T>, String> {
    let mut values = Vec::new();
    let mut records = 0;
    while records < n {
        let (r, _, _) = read(n - records, &mut values).map_err(|e| e.to_string())?;
        if r == 0 {
            return Err(format!("{records} of the row group's {n} rows (truncated?)"));
        }
        records += r;
    }
    Ok(values)
}
