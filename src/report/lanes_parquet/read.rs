//! lanes.parquet's reader: the schema checked against this version's, a row group at a time
//! read back into [`LaneRows`], every inconsistency an error saying what.

use super::{FIRST_INPUT, FIRST_METRIC, LaneRows, LaneStatus, STATUS, ZONE, schema};
use crate::metrics::CvgaZone;
use crate::report::output::lanes_header;
use parquet::basic::Type as Physical;
use parquet::column::reader::ColumnReader;
use parquet::errors::ParquetError;
use parquet::file::reader::FileReader;
use parquet::file::serialized_reader::SerializedFileReader;
use parquet::schema::types::SchemaDescriptor;
use std::fs::File;
use std::path::Path;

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
