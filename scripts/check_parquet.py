#!/usr/bin/env python3
"""Checks a results folder's lanes.parquet against its lanes.csv outside Rust: pyarrow reads
both, every column must hold the same values (nulls where the CSV is empty), and DuckDB must
query the Parquet file. Usage: check_parquet.py RESULTS_DIR (written with --lanes-format both)."""
import sys

import duckdb
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

d = sys.argv[1]
pq_table = pq.read_table(f"{d}/lanes.parquet")
names = pq_table.column_names
# read every CSV column as the Parquet file types it: the comparison is of values, not of guesses
types = {f.name: f.type for f in pq_table.schema}
csv_table = pacsv.read_csv(
    f"{d}/lanes.csv",
    convert_options=pacsv.ConvertOptions(column_types=types, strings_can_be_null=True),
)
assert csv_table.column_names == names, (csv_table.column_names, names)
for name in names:
    a, b = csv_table.column(name).combine_chunks(), pq_table.column(name).combine_chunks()
    assert a.equals(b), f"{name}: {a} != {b}"
rows = pq_table.num_rows
ok = sum(1 for s in pq_table.column("status").to_pylist() if s == "ok")
got = duckdb.sql(
    f"select count(*), count(cvga_zone), count(tir_pct) from read_parquet('{d}/lanes.parquet')"
).fetchall()[0]
assert got == (rows, ok, ok), (got, rows, ok)
print(f"equal: {rows} rows, {len(names)} columns; duckdb: {got}")
