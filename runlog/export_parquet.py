"""Parquet export of a run log: every column, the run metadata, and per-field unit and value-table metadata."""
from __future__ import annotations

import json
from pathlib import Path

from runlog.codes import tables_of
from runlog.metadata import to_json
from runlog.run_log import LogError, RunLog
from runlog.schema import UNITS

METADATA_KEY = b"platformd"


def column_units(log: RunLog) -> dict[str, str]:
    """The unit of every column: the log's own units, today's schema for columns it does not name."""
    units = log.metadata.get("units")
    units = units if isinstance(units, dict) else {}
    return {name: str(units.get(name, UNITS.get(name, ""))) for name in log.columns}


def table_of_column(log: RunLog, name: str) -> dict | None:
    """The value table (kind, columns, values) a coded column uses, or None for a plain number column."""
    return next((t for t in tables_of(log.metadata).values() if name in t.get("columns", ())), None)


def field_metadata(log: RunLog, name: str, unit: str) -> dict[bytes, bytes]:
    meta = {b"unit": unit.encode()}
    table = table_of_column(log, name)
    if table is not None:
        meta[b"kind"] = table["kind"].encode()
        meta[b"values"] = json.dumps(table["values"]).encode()
    return meta


def arrow_table(log: RunLog):
    """The log as a pyarrow Table: float64 columns with unit (and kind, values) field metadata, run metadata."""
    import pyarrow as pa

    units = column_units(log)
    fields = [pa.field(name, pa.float64(), metadata=field_metadata(log, name, units[name])) for name in log.columns]
    metadata = {**log.metadata, "value_tables": tables_of(log.metadata)}  # an older log gets today's tables
    schema = pa.schema(fields, metadata={METADATA_KEY: to_json(metadata).encode()})
    return pa.table({name: log.column(name) for name in log.columns}, schema=schema)


def write_parquet(log: RunLog, out_path) -> Path:
    import pyarrow.parquet as pq

    try:
        pq.write_table(arrow_table(log), str(out_path))
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc})") from None
    return Path(out_path)
