//! lanes.parquet's reader: the schema checked against this version's, a row group at a time
//! read back into [`LaneRows`], every inconsistency an error saying what.

use super::{FIRST_INPUT, FIRST_METRIC, LaneRows, LaneStatus, STATUS, ZONE, schema};
use crate::metrics::{CvgaZone, idx};
use crate::report::output::lanes_header;
use parquet::basic::Type as Physical;
use parquet::column::reader::ColumnReader;
use parquet::errors::ParquetError;
use parquet::file::reader::{FileReader, RowGroupReader};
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

    /// Row group `g`'s rows (one cohort's; an error if it holds more than one).
    pub fn read(&self, g: usize) -> std::result::Result<LaneRows, String> {
        let group = Group::open(self, g)?;
        let lane = group.longs(2)?;
        let subjects = group.strings(1, None)?;
        let status: Vec<LaneStatus> = group
            .strings(STATUS, None)?
            .iter()
            .map(|s| LaneStatus::parse(s))
            .collect::<std::result::Result<_, _>>()
            .map_err(|m| group.here(m))?;
        let ok: Vec<i16> = status.iter().map(|s| i16::from(*s == LaneStatus::Ok)).collect();
        let mut def = Vec::new();
        let zone = group.strings(ZONE, Some(&mut def))?;
        if def != ok {
            return Err(group.here("cvga_zone is not set exactly where status is ok".into()));
        }
        let zone: Vec<CvgaZone> = zone
            .iter()
            .map(|z| CvgaZone::from_name(z).ok_or_else(|| group.here(format!("cvga_zone: `{z}` is not a zone"))))
            .collect::<std::result::Result<_, _>>()?;
        let inputs =
            (FIRST_INPUT..FIRST_METRIC).map(|i| group.doubles(i, None)).collect::<std::result::Result<_, _>>()?;
        let metrics = (FIRST_METRIC..ZONE)
            .map(|i| {
                let v = group.doubles(i, Some(&mut def))?;
                if def != ok {
                    return Err(group.here(format!("{}: not set exactly where status is ok", group.names[i])));
                }
                Ok(v)
            })
            .collect::<std::result::Result<_, _>>()?;
        let cohort = group.cohort()?;
        if subjects.iter().any(|x| *x != subjects[0]) {
            return Err(group.here("rows of more than one cohort".into()));
        }
        Ok(LaneRows { cohort, subject: subjects[0].clone(), lane, inputs, status, metrics, zone })
    }

    /// Row group `g`'s cohort and the (min, max) glucose of each of its lanes with metrics (the
    /// CVGA's points): those two columns read only.
    pub fn extremes(&self, g: usize) -> std::result::Result<(usize, Vec<(f64, f64)>), String> {
        let group = Group::open(self, g)?;
        let (mut lo_def, mut hi_def) = (Vec::new(), Vec::new());
        let lo = group.doubles(FIRST_METRIC + idx::MIN, Some(&mut lo_def))?;
        let hi = group.doubles(FIRST_METRIC + idx::MAX, Some(&mut hi_def))?;
        if lo_def != hi_def {
            return Err(group.here("min_mg_dl and max_mg_dl are not set on the same lanes".into()));
        }
        Ok((group.cohort()?, lo.into_iter().zip(hi).collect()))
    }
}

/// One row group being read, column by column.
struct Group<'a> {
    g: usize,
    rows: usize,
    reader: Box<dyn RowGroupReader + 'a>,
    names: Vec<&'static str>,
}

impl<'a> Group<'a> {
    fn open(file: &'a LanesReader, g: usize) -> std::result::Result<Group<'a>, String> {
        let reader = file.file.get_row_group(g).map_err(|e| format!("row group {g}: {e}"))?;
        let rows = usize::try_from(reader.metadata().num_rows())
            .map_err(|_| format!("row group {g}: a negative row count"))?;
        if rows == 0 {
            return Err(format!("row group {g}: no rows"));
        }
        Ok(Group { g, rows, reader, names: lanes_header() })
    }

    fn here(&self, m: String) -> String {
        format!("row group {}: {m}", self.g)
    }

    fn column(&self, i: usize) -> std::result::Result<ColumnReader, String> {
        self.reader.get_column_reader(i).map_err(|e| self.here(format!("{}: {e}", self.names[i])))
    }

    /// `r` with column `i`'s name in its error.
    fn fail<T>(&self, i: usize, r: std::result::Result<T, String>) -> std::result::Result<T, String> {
        r.map_err(|e| self.here(format!("{}: {e}", self.names[i])))
    }

    fn longs(&self, i: usize) -> std::result::Result<Vec<i64>, String> {
        let n = self.rows;
        match self.column(i)? {
            ColumnReader::Int64ColumnReader(mut r) => {
                self.fail(i, read_all(n, |k, v| r.read_records(k, None, None, v)))
            }
            _ => Err(self.here(format!("{}: not INT64", self.names[i]))),
        }
    }

    /// A string column's values (of the rows where it is set, whose definition levels go to
    /// `def` when it is optional).
    fn strings(&self, i: usize, mut def: Option<&mut Vec<i16>>) -> std::result::Result<Vec<String>, String> {
        let n = self.rows;
        if let Some(d) = def.as_deref_mut() {
            d.clear();
        }
        let values = match self.column(i)? {
            ColumnReader::ByteArrayColumnReader(mut r) => {
                self.fail(i, read_all(n, |k, v| r.read_records(k, def.as_deref_mut(), None, v)))?
            }
            _ => return Err(self.here(format!("{}: not a string", self.names[i]))),
        };
        values
            .into_iter()
            .map(|b| {
                String::from_utf8(b.data().to_vec()).map_err(|_| self.here(format!("{}: not UTF-8", self.names[i])))
            })
            .collect()
    }

    /// A DOUBLE column's values, as [`Group::strings`].
    fn doubles(&self, i: usize, mut def: Option<&mut Vec<i16>>) -> std::result::Result<Vec<f64>, String> {
        let n = self.rows;
        if let Some(d) = def.as_deref_mut() {
            d.clear();
        }
        match self.column(i)? {
            ColumnReader::DoubleColumnReader(mut r) => {
                self.fail(i, read_all(n, |k, v| r.read_records(k, def.as_deref_mut(), None, v)))
            }
            _ => Err(self.here(format!("{}: not DOUBLE", self.names[i]))),
        }
    }

    /// The group's one cohort (an error if it holds more than one).
    fn cohort(&self) -> std::result::Result<usize, String> {
        let cohort = self.longs(0)?;
        let c = cohort[0];
        if cohort.iter().any(|&x| x != c) {
            return Err(self.here("rows of more than one cohort".into()));
        }
        usize::try_from(c).map_err(|_| self.here(format!("cohort {c} is not an index")))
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
