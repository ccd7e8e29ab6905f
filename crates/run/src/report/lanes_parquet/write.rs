//! lanes.parquet's writer: rows pushed as chunks finish, cut into row groups at fixed lanes, each
//! group's columns encoded (in parallel or not) and appended.

use super::{FIRST_INPUT, FIRST_METRIC, LaneRows, LaneStatus, ROW_GROUP_LANES, ZONE, properties, schema};
use bytes::Bytes;
use parquet::column::writer::{ColumnCloseResult, ColumnWriter, get_column_writer};
use parquet::data_type::ByteArray;
use parquet::errors::ParquetError;
use parquet::file::properties::WriterPropertiesPtr;
use parquet::file::writer::{SerializedFileWriter, SerializedPageWriter, TrackedWrite};
use parquet::schema::types::{SchemaDescPtr, SchemaDescriptor};
use rayon::prelude::*;
use std::io::Write;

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
