"""MATLAB export of a run log (scipy.io.savemat): one struct per group, SI units in the names, value tables, metadata."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from runlog.codes import tables_of
from runlog.metadata import to_json
from runlog.run_log import LogError, RunLog

N = 6
# group -> field -> (column prefix or name, unit); a prefix with cylinders becomes an (n, 6) matrix (column i = cylinder i,
# NaN where the log has no such cylinder), boards an (n, 3) one, a plain column an (n, 1) one.
PER_CYLINDER = {
    "strokes": {"ref_m": ("ref", "m"), "pos_m": ("pos", "m"), "ref_vel_m_per_s": ("ref_vel", "m/s"),
                "ref_acc_m_per_s2": ("ref_acc", "m/s^2"), "adc_counts": ("adc", "counts")},
    "commands": {"u_V": ("u", "V"), "dac_counts": ("dac", "counts"), "gain_set": ("dir", "+1 expansion / -1 retraction"),
                 "s_m_per_s": ("s", "m/s")},
}
PER_BOARD = {"boards": {"link": ("link", "enum link"), "dio_in": ("dio_in", "bits dio_in"),
                        "status": ("status", "bits status")}}
SINGLE = {
    "time": {"t_s": ("t", "s"), "tick": ("tick", "1")},
    "state": {"state": ("state", "enum state"), "segment": ("segment", "enum segment"),
              "fault_flags": ("fault_flags", "bits fault_flags")},
    "timing": {"wake_lateness_us": ("wake_lateness_us", "us"), "compute_us": ("compute_us", "us")},
    "pose_desired": {"u_m": ("pose_d_u", "m"), "v_m": ("pose_d_v", "m"), "w_m": ("pose_d_w", "m"),
                     "alpha_rad": ("pose_d_alpha", "rad"), "beta_rad": ("pose_d_beta", "rad"),
                     "gamma_rad": ("pose_d_gamma", "rad")},
}


def mat_variables(log: RunLog) -> dict:
    """The MATLAB variables: a struct per group, `units` (same layout, unit text), `enums`, `meta`."""
    groups, units = {}, {}
    for group, fields in SINGLE.items():
        _add(groups, units, group, {name: (_single(log, column), unit) for name, (column, unit) in fields.items()})
    for group, fields in PER_CYLINDER.items():
        _add(groups, units, group, {name: _stacked(log, prefix, N, unit) for name, (prefix, unit) in fields.items()})
    for group, fields in PER_BOARD.items():
        _add(groups, units, group, {name: _stacked(log, prefix, 3, unit) for name, (prefix, unit) in fields.items()})
    tables = tables_of(log.metadata)
    if log.has("fault_flags"):
        groups.setdefault("state", {})["faults"] = _fault_bits(log.column("fault_flags"), tables["fault_flags"])
    groups["units"] = units
    groups["enums"] = {key: _enum_struct(table) for key, table in tables.items()}
    groups["meta"] = _meta(log, tables)
    return groups


def _add(groups: dict, units: dict, group: str, fields: dict) -> None:
    present = {name: (values, unit) for name, (values, unit) in fields.items() if values is not None}
    if present:
        groups[group] = {name: values for name, (values, _) in present.items()}
        units[group] = {name: unit for name, (_, unit) in present.items()}


def _single(log: RunLog, column: str) -> np.ndarray | None:
    return log.column(column).reshape(-1, 1) if log.has(column) else None


def _stacked(log: RunLog, prefix: str, count: int, unit: str):
    names = [f"{prefix}_{i}" for i in range(1, count + 1)]
    if not any(log.has(name) for name in names):
        return None, unit
    nan = np.full(log.n_ticks, np.nan)
    return np.column_stack([log.column(name) if log.has(name) else nan for name in names]), unit


def _fault_bits(flags: np.ndarray, table: dict) -> dict:
    """One logical column per fault flag, named as the flag: true from the tick it was raised."""
    as_int = flags.astype(np.int64)
    return {name: ((as_int & int(bit)) != 0).reshape(-1, 1) for bit, name in table["values"].items()}


def _enum_struct(table: dict) -> dict:
    """A value table as MATLAB reads it: value (k x 1 double), name (k x 1 cell of char), kind, columns."""
    entries = sorted(table["values"].items(), key=lambda item: int(item[0]))
    names = np.empty((len(entries), 1), dtype=object)
    for i, (_, name) in enumerate(entries):
        names[i, 0] = name
    columns = np.empty((len(table["columns"]), 1), dtype=object)
    for i, name in enumerate(table["columns"]):
        columns[i, 0] = name
    return {"kind": table["kind"], "value": np.array([[float(v)] for v, _ in entries]), "name": names,
            "columns": columns}


def _meta(log: RunLog, tables: dict) -> dict:
    meta = {"rate_hz": log.rate_hz, "controller": log.controller, "command_delay_ticks": float(log.command_delay_ticks),
            "n_ticks": float(log.n_ticks), "source": str(log.path), "truncated": bool(log.truncated),
            "metadata_json": to_json({**log.metadata, "value_tables": tables})}
    for key in ("format", "start_time_utc", "rig_name", "config_source", "software_version", "git_commit"):
        if isinstance(log.metadata.get(key), str):
            meta[key] = log.metadata[key]
    if log.kp_v_per_m is not None:
        meta["kp_v_per_m"] = log.kp_v_per_m
    return meta


def write_mat(log: RunLog, out_path) -> Path:
    """Write the MATLAB file (format 5, compressed); load(OUT) gives strokes, commands, state, ..., units, enums, meta."""
    import scipy.io

    try:
        scipy.io.savemat(str(out_path), mat_variables(log), do_compression=True, oned_as="column")
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc.strerror or exc})") from None
    return Path(out_path)

