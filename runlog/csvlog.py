"""CSV interchange format `platform-log-csv/1`: reader with line/column errors, and an exact (round-trip) writer."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from runlog.codes import tables_of
from runlog.metadata import CONTROLLERS
from runlog.run_log import LogError, RunLog

FORMAT = "platform-log-csv/1"
PREFIXES = ("ref", "pos", "u")
MAX_STROKE_POSITION_M = 2.5  # the schema allows strokes up to 2 m; larger values are millimetres or counts
MAX_VALVE_V = 15.0  # valves take +-10 V; larger values are millivolts or DAC counts
RATE_TOLERANCE = 0.01  # a time step may differ from 1/rate_hz by 1 %
INT_KEYS = ("command_delay_ticks", "scm_period_samples", "scm_lead_in_samples")
FLOAT_KEYS = ("rate_hz", "kp_v_per_m")
PASSED_ON_KEYS = ("signal", "scm_period_samples", "scm_lead_in_samples")
CODED = ("state", "fault_flags", "segment")  # read only from files with a '# units:' line (ours): foreign ones may differ
CSV_UNITS = {"t": "s", "ref": "m", "pos": "m", "u": "V", "state": "enum", "fault_flags": "bits", "segment": "enum"}
TABLE_KEY = {"enum": "values_", "bits": "bits_"}  # '# values_state: 0=INIT 1=READY ...', '# bits_fault_flags: 1=ESTOP ...'


# --- reading -------------------------------------------------------------------------------------

def read_csv(path: str | Path) -> RunLog:
    """Read and validate a CSV interchange log; any problem -> LogError naming the line and column."""
    path = Path(path)
    lines = _text_lines(path)
    metadata, key_lines, header_index = _read_metadata(path, lines)
    if header_index >= len(lines):
        raise LogError(path, "no header row after the metadata lines", line=header_index + 1)
    names = _header(path, lines[header_index], header_index + 1)
    wanted = _wanted_columns(path, names, header_index + 1)
    if "units" in metadata:
        metadata["units"] = _units_line(path, metadata["units"], names, wanted, key_lines["units"])
        wanted += [name for name in CODED if name in names]
    values, row_lines = _numeric_rows(path, lines, header_index + 1, names, wanted)
    data = {name: values[:, j] for j, name in enumerate(wanted)}
    _check_time(path, data["t"], row_lines, metadata, key_lines)
    _check_units(path, data, row_lines)
    return RunLog(path=path, data=data, metadata=metadata, source_format="csv")


def _text_lines(path: Path) -> list[str]:
    """The file's lines; a UTF-8 byte-order mark (spreadsheet and Windows exports write one) is dropped."""
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError as exc:
        raise LogError(path, f"not a text CSV file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise LogError(path, f"cannot read it ({exc.strerror})") from None


def _read_metadata(path: Path, lines: list[str]) -> tuple[dict, dict, int]:
    """The `# key: value` lines -> (typed metadata, key -> line number, index of the header line)."""
    metadata, key_lines = {}, {}
    index = 0
    while index < len(lines) and (lines[index].startswith("#") or not lines[index].strip()):
        text, number = lines[index], index + 1
        index += 1
        if not text.strip() or not text[1:].strip():
            continue
        key, sep, value = text[1:].partition(":")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise LogError(path, f"metadata lines must read '# key: value', got {text!r}", line=number)
        if key.startswith(tuple(TABLE_KEY.values())):
            _add_value_table(path, metadata, key, value, number)
            continue
        metadata[key] = _typed_value(path, key, value, number)
        key_lines[key] = number
    _check_metadata(path, metadata, key_lines, index + 1)
    return metadata, key_lines, index


def _typed_value(path: Path, key: str, value: str, line: int):
    try:
        if key in INT_KEYS:
            return int(value)
        if key in FLOAT_KEYS:
            number = float(value)
            if not math.isfinite(number) or number <= 0:
                raise ValueError
            return number
    except ValueError:
        kind = "a whole number" if key in INT_KEYS else "a positive number"
        raise LogError(path, f"metadata {key} must be {kind}, got {value!r}", line=line) from None
    return value


def _add_value_table(path: Path, metadata: dict, key: str, value: str, line: int) -> None:
    """'# values_state: 0=INIT 1=READY' -> metadata value_tables["state"] (kind enum; bits_ for bit fields)."""
    kind = next(k for k, prefix in TABLE_KEY.items() if key.startswith(prefix))
    column = key[len(TABLE_KEY[kind]):]
    values = {}
    for item in value.split():
        number, sep, name = item.partition("=")
        if not sep or not name or not number.isdigit():
            raise LogError(path, f"{key} entries must read NUMBER=NAME, got {item!r}", line=line)
        values[number] = name
    metadata.setdefault("value_tables", {})[column] = {"kind": kind, "columns": [column], "values": values}


def _units_line(path: Path, text: str, names: list[str], wanted: list[str], line: int) -> dict:
    """'# units: s,m,m,V' (one per header column) -> column -> unit; t, ref, pos, u must be in s, m, V."""
    units = [unit.strip() for unit in text.split(",")]
    if len(units) != len(names):
        raise LogError(path, f"the units line has {len(units)} entries for the {len(names)} columns of the header",
                       line=line)
    by_column = dict(zip(names, units))
    for name in wanted:
        expected = CSV_UNITS[name.rsplit("_", 1)[0] if name != "t" else "t"]
        if by_column[name] != expected:
            raise LogError(path, f"unit {by_column[name]!r}: this format takes {name} in {expected}; convert the column",
                           line=line, column=name)
    return by_column


def _check_metadata(path: Path, metadata: dict, key_lines: dict, header_line: int) -> None:
    if "format" in metadata and metadata["format"] != FORMAT:
        raise LogError(path, f"format is {metadata['format']!r}; this reader knows {FORMAT!r}", line=key_lines["format"])
    controller = metadata.setdefault("controller", "unknown")
    if controller not in CONTROLLERS:
        raise LogError(path, f"controller must be one of {', '.join(CONTROLLERS)}, got {controller!r}",
                       line=key_lines["controller"])
    if controller == "p" and "kp_v_per_m" not in metadata:
        raise LogError(path, "controller is p but there is no '# kp_v_per_m: GAIN' line", line=key_lines["controller"])
    if metadata.get("command_delay_ticks", 0) < 0:
        raise LogError(path, "command_delay_ticks must be >= 0", line=key_lines["command_delay_ticks"])


OTHER_SEPARATORS = {";": "semicolons", "\t": "tabs", "|": "bars"}


def _header(path: Path, text: str, line: int) -> list[str]:
    names = [name.strip() for name in text.split(",")]
    if len(names) == 1:
        for separator, called in OTHER_SEPARATORS.items():
            if separator in text:
                raise LogError(path, f"the header's fields are separated by {called}; this format takes commas (and a "
                               "decimal point): re-export the file as comma-separated", line=line)
    seen = set()
    for name in names:
        if name in seen:
            raise LogError(path, f"column {name!r} appears twice in the header", line=line, column=name)
        seen.add(name)
    return names


def _wanted_columns(path: Path, names: list[str], line: int) -> list[str]:
    """t and ref_i, pos_i, u_i of every cylinder that has any of them; a half-present cylinder is an error."""
    if "t" not in names:
        raise LogError(path, "missing column t (time, s) in the header", line=line, column="t")
    wanted = ["t"]
    for cylinder in range(1, 7):
        present = [f"{p}_{cylinder}" in names for p in PREFIXES]
        if any(present) and not all(present):
            missing = next(f"{p}_{cylinder}" for p, ok in zip(PREFIXES, present) if not ok)
            raise LogError(path, f"missing column {missing} (cylinder {cylinder} has only some of ref, pos, u)",
                           line=line, column=missing)
        if all(present):
            wanted += [f"{p}_{cylinder}" for p in PREFIXES]
    if len(wanted) == 1:
        raise LogError(path, "missing columns: no cylinder has ref_i, pos_i and u_i (i = 1..6)", line=line, column="ref_1")
    return wanted


def _numeric_rows(path: Path, lines: list[str], first_index: int, names: list[str], wanted: list[str]):
    """The wanted columns as a float64 array (rows x wanted) and the file line number of each row."""
    fast = _fast_numeric_rows(path, lines, first_index, names, wanted)
    return fast if fast is not None else _checked_numeric_rows(path, lines, first_index, names, wanted)


def _fast_numeric_rows(path: Path, lines: list[str], first_index: int, names: list[str], wanted: list[str]):
    """pyarrow's CSV parser for clean files; None when anything is off, so the line-by-line parser can say where."""
    import pyarrow as pa
    import pyarrow.csv as pacsv

    n_rows = len(lines) - first_index
    while n_rows and not lines[first_index + n_rows - 1].strip():
        n_rows -= 1
    if n_rows < 2 or any(not line.strip() for line in lines[first_index:first_index + n_rows]):
        return None
    try:
        table = pacsv.read_csv(path, read_options=pacsv.ReadOptions(column_names=names, skip_rows=first_index),
                               convert_options=pacsv.ConvertOptions(include_columns=wanted,
                                                                    column_types={w: pa.float64() for w in wanted}))
    except (pa.ArrowInvalid, OSError):
        return None
    if table.num_rows != n_rows or any(table.column(w).null_count for w in wanted):
        return None
    values = np.column_stack([table.column(w).to_numpy() for w in wanted])
    if not np.isfinite(values).all():
        return None
    return values, list(range(first_index + 1, first_index + 1 + n_rows))


def _checked_numeric_rows(path: Path, lines: list[str], first_index: int, names: list[str], wanted: list[str]):
    positions = [names.index(name) for name in wanted]
    rows, row_lines = [], []
    for index in range(first_index, len(lines)):
        text = lines[index]
        if not text.strip():
            continue
        row_lines.append(index + 1)
        fields = text.split(",")
        if len(fields) != len(names):
            raise LogError(path, f"expected {len(names)} fields as in the header, got {len(fields)}", line=index + 1)
        rows.append([_number(path, fields[p], index + 1, name) for p, name in zip(positions, wanted)])
    if len(rows) < 2:
        raise LogError(path, f"needs at least 2 data rows, got {len(rows)}", line=first_index + 1)
    return np.array(rows, dtype=np.float64), row_lines


def _number(path: Path, text: str, line: int, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise LogError(path, f"not a number: {text.strip()!r}", line=line, column=column) from None
    if not math.isfinite(value):
        raise LogError(path, f"{text.strip()} is not a finite number", line=line, column=column)
    return value


def _check_time(path: Path, t: np.ndarray, row_lines: list[int], metadata: dict, key_lines: dict) -> None:
    steps = np.diff(t)
    backwards = np.flatnonzero(steps <= 0)
    if backwards.size:
        k = int(backwards[0]) + 1
        raise LogError(path, f"time is not increasing: {t[k - 1]!r} then {t[k]!r}", line=row_lines[k], column="t")
    median_step = float(np.median(steps))
    if "rate_hz" in metadata:
        period, source = 1.0 / metadata["rate_hz"], f"1/rate_hz (line {key_lines['rate_hz']})"
        if abs(median_step / period - 1000.0) < 10.0:
            raise LogError(path, f"time steps are {median_step:g} for rate_hz {metadata['rate_hz']:g}: t looks like "
                           "milliseconds; it must be seconds", line=row_lines[1], column="t")
    else:
        if median_step > 1.0:
            raise LogError(path, f"time step is {median_step:g} s: t looks like milliseconds; it must be seconds",
                           line=row_lines[1], column="t")
        period, source = median_step, "the median step"
        metadata["rate_hz"] = 1.0 / median_step
        metadata["rate_hz_inferred"] = True
    irregular = np.flatnonzero(np.abs(steps - period) > RATE_TOLERANCE * period)
    if irregular.size:
        k = int(irregular[0]) + 1
        raise LogError(path, f"irregular time: step {steps[k - 1]:.6g} s from t={t[k - 1]!r}, expected {period:.6g} s "
                       f"({source})", line=row_lines[k], column="t")


def _check_units(path: Path, data: dict, row_lines: list[int]) -> None:
    for name, values in data.items():
        prefix = name.rsplit("_", 1)[0]
        if prefix in ("ref", "pos"):
            limit, message = MAX_STROKE_POSITION_M, "is not a stroke position in metres (|x| > {:g} m): millimetres?"
        elif prefix == "u":
            limit, message = MAX_VALVE_V, "is not a valve command in volts (|u| > {:g} V): millivolts or counts?"
        else:
            continue
        too_big = np.flatnonzero(np.abs(values) > limit)
        if too_big.size:
            k = int(too_big[0])
            raise LogError(path, f"{values[k]!r} " + message.format(limit), line=row_lines[k], column=name)


# --- writing -------------------------------------------------------------------------------------

def write_csv(log: RunLog, out_path: str | Path) -> Path:
    """Write t, ref_i, pos_i, u_i of every cylinder, then state, fault_flags, segment where the log has them, with the
    interchange metadata, the units line and the value tables of the coded columns; floats as repr (exact round trip)."""
    out_path = Path(out_path)
    names = csv_columns(log)
    columns = np.column_stack([log.column(name) for name in names])
    if log.n_ticks > 100_000:
        print(f"export: writing {log.n_ticks} ticks to {out_path}", file=sys.stderr)
    try:
        with open(out_path, "w", encoding="utf-8", newline="\n") as out:
            for key, value in csv_metadata(log).items():
                out.write(f"# {key}: {value}\n")
            for key, value in csv_value_tables(log, names).items():
                out.write(f"# {key}: {value}\n")
            out.write("# units: " + ",".join(csv_unit(name) for name in names) + "\n")
            out.write(",".join(names) + "\n")
            for row in columns.tolist():
                out.write(",".join(map(repr, row)) + "\n")
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc.strerror})") from None
    return out_path


def csv_columns(log: RunLog) -> list[str]:
    return ["t"] + [f"{p}_{c}" for p in PREFIXES for c in log.cylinders] + [name for name in CODED if log.has(name)]


def csv_unit(name: str) -> str:
    return CSV_UNITS[name if name in CSV_UNITS else name.rsplit("_", 1)[0]]


def csv_value_tables(log: RunLog, names: list[str]) -> dict:
    """'values_state' -> '0=INIT 1=READY ...' for each coded column written (the log's own tables)."""
    tables = tables_of(log.metadata)
    lines = {}
    for name in names:
        table = next((t for t in tables.values() if name in t.get("columns", ())), None)
        if name in CODED and table is not None:
            entries = sorted(table["values"].items(), key=lambda item: int(item[0]))
            lines[TABLE_KEY[table["kind"]] + name] = " ".join(f"{number}={label}" for number, label in entries)
    return lines


def csv_metadata(log: RunLog) -> dict:
    meta = {"format": FORMAT, "rate_hz": repr(log.rate_hz), "controller": log.controller}
    if log.controller == "p" and log.kp_v_per_m is not None:
        meta["kp_v_per_m"] = repr(log.kp_v_per_m)
    meta["command_delay_ticks"] = log.command_delay_ticks
    signal = log.metadata.get("signal")
    signal_info = signal if isinstance(signal, dict) else {}
    if isinstance(signal, dict):
        signal = signal.get("kind") or signal.get("name")
    if signal:
        meta["signal"] = str(signal)
    for key in PASSED_ON_KEYS[1:]:
        value = log.metadata.get(key, signal_info.get(key))
        if value is not None:
            meta[key] = int(value)
    return meta
