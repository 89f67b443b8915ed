"""MCAP export of a run log for Foxglove: JSON messages on strokes, commands, pose, state, faults and log topics."""
from __future__ import annotations

import json
from datetime import datetime
from pathlib import Path

import numpy as np

from runlog.codes import bit_names, enum_name, tables_of
from runlog.metadata import to_json
from runlog.run_log import LogError, RunLog

N = 6
BOARDS = (1, 2, 3)
LOG_INFO, LOG_ERROR = 2, 4  # foxglove.Log levels
NUMBERS = {"type": "array", "items": {"type": ["number", "null"]}}  # per cylinder 1..6, null where not logged


def _object(properties: dict, title: str, description: str) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": properties}


TIME = {"t_s": {"type": "number", "description": "time since the run's first tick, s"},
        "tick": {"type": "integer", "description": "tick number k"}}
POSE_FIELDS = {f"{d}_m": {"type": ["number", "null"]} for d in "uvw"} | {
    f"{a}_rad": {"type": ["number", "null"]} for a in ("alpha", "beta", "gamma")}
XYZ = {axis: {"type": "number"} for axis in "xyz"}
TIMESTAMP = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}

SCHEMAS = {
    "platformd.Strokes": _object({**TIME, "ref_m": NUMBERS, "pos_m": NUMBERS, "error_m": NUMBERS,
                                  "ref_vel_m_per_s": NUMBERS, "s_m_per_s": NUMBERS}, "platformd.Strokes",
                                 "Reference and measured stroke position per cylinder 1..6 (index 0 = cylinder 1), m; "
                                 "error = ref - pos; desired stroke speed; sliding surface"),
    "platformd.Commands": _object({**TIME, "u_v": NUMBERS, "dac_counts": NUMBERS, "gain_set": NUMBERS},
                                  "platformd.Commands", "Valve command per cylinder, V; its DAC counts; gain set "
                                  "(+1 expansion, -1 retraction)"),
    "platformd.Pose": _object({**TIME, "desired": _object(POSE_FIELDS, "pose", "from home"),
                               "measured": _object(POSE_FIELDS, "pose", "forward kinematics of the measured strokes")},
                              "platformd.Pose", "Platform pose from home: translation u, v, w (m), Bryant x-y-z angles "
                              "alpha, beta, gamma (rad); measured is null where the log has no rig config"),
    "platformd.State": _object({**TIME, "state": {"type": "integer"}, "state_name": {"type": "string"},
                                "segment": {"type": "integer"}, "segment_name": {"type": "string"}},
                               "platformd.State", "Supervisor state and the reference segment, as number and name"),
    "platformd.Faults": _object({**TIME, "fault_flags": {"type": "integer"},
                                 "flags": {"type": "array", "items": {"type": "string"}},
                                 "new": {"type": "array", "items": {"type": "string"}},
                                 "cause": {"type": "string"}}, "platformd.Faults",
                                "Fault flags (all raised so far) decoded to names, the newly raised ones, and what the "
                                "boards reported in that tick (link result, status and input bits)"),
    "foxglove.PoseInFrame": _object({"timestamp": TIMESTAMP, "frame_id": {"type": "string"},
                                     "pose": {"type": "object", "properties": {
                                         "position": {"type": "object", "properties": XYZ},
                                         "orientation": {"type": "object", "properties": XYZ | {"w": {"type": "number"}}}}}},
                                    "foxglove.PoseInFrame", "Top-plate frame in the base frame, m"),
    "foxglove.Log": _object({"timestamp": TIMESTAMP, "level": {"type": "integer"}, "message": {"type": "string"},
                             "name": {"type": "string"}, "file": {"type": "string"}, "line": {"type": "integer"}},
                            "foxglove.Log", "Supervisor transitions and faults"),
}
TOPICS = {"/strokes": "platformd.Strokes", "/commands": "platformd.Commands", "/pose": "platformd.Pose",
          "/pose/desired": "foxglove.PoseInFrame", "/pose/measured": "foxglove.PoseInFrame",
          "/state": "platformd.State", "/faults": "platformd.Faults", "/log": "foxglove.Log"}


def write_mcap(log: RunLog, out_path) -> Path:
    """Write the log as MCAP (JSON messages, jsonschema schemas, log_time in ns from the run's start time)."""
    from mcap.writer import Writer

    try:
        with open(out_path, "wb") as stream:
            writer = Writer(stream)
            writer.start(profile="", library="platformd")
            channels = _register(writer)
            for topic, log_time, message in messages(log):
                writer.add_message(channels[topic], log_time=log_time, publish_time=log_time,
                                   data=json.dumps(message, allow_nan=False).encode())
            writer.add_metadata("platformd", _mcap_metadata(log))
            writer.finish()
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc.strerror or exc})") from None
    return Path(out_path)


def _register(writer) -> dict[str, int]:
    schema_ids = {name: writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
                  for name, schema in SCHEMAS.items()}
    return {topic: writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[schema])
            for topic, schema in TOPICS.items()}


def _mcap_metadata(log: RunLog) -> dict[str, str]:
    tables = tables_of(log.metadata)
    return {"run_metadata": to_json({**log.metadata, "value_tables": tables}), "value_tables": json.dumps(tables),
            "source": str(log.path)}


def log_times_ns(log: RunLog) -> np.ndarray:
    """Per tick: the run's start time (metadata start_time_utc) plus t, in ns since the epoch; t alone without one."""
    start = log.metadata.get("start_time_utc")
    start_ns = 0
    if isinstance(start, str):
        try:
            start_ns = int(round(datetime.fromisoformat(start).timestamp() * 1e6)) * 1000
        except ValueError:
            start_ns = 0
    return start_ns + np.round(log.t * 1e9).astype(np.int64)


def messages(log: RunLog):
    """(topic, log_time_ns, message) in time order: every tick's strokes, commands, pose, state; faults and log lines
    where something changed."""
    times = log_times_ns(log)
    columns = _plain_columns(log)
    poses = _poses(log, columns)
    coded = _Coded(log, columns)
    for k in range(log.n_ticks):
        base = {"t_s": columns["t"][k], "tick": int(columns["tick"][k]) if "tick" in columns else k}
        yield "/strokes", int(times[k]), _strokes(columns, k, base)
        yield "/commands", int(times[k]), _commands(columns, k, base)
        if poses is not None:
            for topic, message in _pose_messages(poses, k, base, int(times[k])):
                yield topic, int(times[k]), message
        if coded.has_state:
            yield "/state", int(times[k]), coded.state(k, base)
        for topic, message in coded.changes(k, base, int(times[k])):
            yield topic, int(times[k]), message


def _plain_columns(log: RunLog) -> dict[str, list]:
    """Columns as Python lists with NaN/inf as None (JSON has no NaN)."""
    out = {}
    for name in log.columns:
        values = log.column(name)
        finite = np.isfinite(values)
        out[name] = values.tolist() if finite.all() else [v if ok else None for v, ok in zip(values.tolist(), finite)]
    return out


def _per_cylinder(columns: dict, prefix: str, k: int) -> list:
    return [columns[f"{prefix}_{c}"][k] if f"{prefix}_{c}" in columns else None for c in range(1, N + 1)]


def _strokes(columns: dict, k: int, base: dict) -> dict:
    ref, pos = _per_cylinder(columns, "ref", k), _per_cylinder(columns, "pos", k)
    error = [r - p if r is not None and p is not None else None for r, p in zip(ref, pos)]
    return {**base, "ref_m": ref, "pos_m": pos, "error_m": error, "ref_vel_m_per_s": _per_cylinder(columns, "ref_vel", k),
            "s_m_per_s": _per_cylinder(columns, "s", k)}


def _commands(columns: dict, k: int, base: dict) -> dict:
    return {**base, "u_v": _per_cylinder(columns, "u", k), "dac_counts": _per_cylinder(columns, "dac", k),
            "gain_set": _per_cylinder(columns, "dir", k)}


def _poses(log: RunLog, columns: dict) -> dict | None:
    """Desired pose columns and the measured pose (forward kinematics) as (n, 6) arrays, or None without either."""
    names = [f"pose_d_{d}" for d in ("u", "v", "w", "alpha", "beta", "gamma")]
    desired = np.column_stack([log.column(n) for n in names]) if all(log.has(n) for n in names) else None
    measured = _measured_pose(log)
    if desired is None and measured is None:
        return None
    n = log.n_ticks
    return {"desired": desired if desired is not None else np.full((n, 6), np.nan),
            "measured": measured if measured is not None else np.full((n, 6), np.nan)}


def _measured_pose(log: RunLog) -> np.ndarray | None:
    """Pose from the measured strokes by forward kinematics with the log's own rig config (None without one);
    NaN at ticks where it does not converge."""
    from rig.config import config_from_dict
    from rig.errors import UserError
    from rig.kinematics import Geometry, forward

    raw = log.metadata.get("config")
    if not isinstance(raw, dict) or len(log.cylinders) != N:
        return None
    try:
        geom = Geometry.from_config(config_from_dict(raw, str(log.path)))
    except UserError:
        return None
    strokes = np.column_stack([log.pos(c) for c in range(1, N + 1)]) + geom.retracted_length_m
    out = np.full((log.n_ticks, 6), np.nan)
    guess = None
    for k, lengths in enumerate(strokes):
        try:
            guess = forward(geom, lengths, guess, tol_m=1e-9).pose
        except UserError:
            guess = None
            continue
        out[k] = guess
    return out


def _pose_fields(row: np.ndarray) -> dict:
    keys = ("u_m", "v_m", "w_m", "alpha_rad", "beta_rad", "gamma_rad")
    return {key: (float(v) if np.isfinite(v) else None) for key, v in zip(keys, row)}


def _pose_messages(poses: dict, k: int, base: dict, log_time: int):
    yield "/pose", {**base, "desired": _pose_fields(poses["desired"][k]), "measured": _pose_fields(poses["measured"][k])}
    for which in ("desired", "measured"):
        row = poses[which][k]
        if np.isfinite(row).all():
            yield f"/pose/{which}", _pose_in_frame(row, log_time)


def _pose_in_frame(row: np.ndarray, log_time: int) -> dict:
    """foxglove.PoseInFrame of the top plate: translation from home, R = Rx(alpha) Ry(beta) Rz(gamma) as a quaternion."""
    x, y, z = (_axis_quaternion(axis, angle) for axis, angle in zip("xyz", row[3:]))
    w, qx, qy, qz = _product(_product(x, y), z)
    return {"timestamp": {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000}, "frame_id": "home",
            "pose": {"position": {"x": float(row[0]), "y": float(row[1]), "z": float(row[2])},
                     "orientation": {"x": qx, "y": qy, "z": qz, "w": w}}}


def _axis_quaternion(axis: str, angle: float) -> tuple[float, float, float, float]:
    half = 0.5 * float(angle)
    c, s = float(np.cos(half)), float(np.sin(half))
    return (c, s, 0.0, 0.0) if axis == "x" else (c, 0.0, s, 0.0) if axis == "y" else (c, 0.0, 0.0, s)


def _product(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


class _Coded:
    """The coded columns of one log decoded with its value tables: state per tick, faults and log lines on change."""

    def __init__(self, log: RunLog, columns: dict):
        self.tables = tables_of(log.metadata)
        self.columns = columns
        self.has_state = "state" in columns
        self.previous_state: int | None = None
        self.previous_flags = 0

    def _value(self, name: str, k: int, default: int = 0) -> int:
        values = self.columns.get(name)
        return default if values is None or values[k] is None else int(values[k])

    def state(self, k: int, base: dict) -> dict:
        state, segment = self._value("state", k), self._value("segment", k)
        return {**base, "state": state, "state_name": enum_name(self.tables["state"], state), "segment": segment,
                "segment_name": enum_name(self.tables["segment"], segment)}

    def changes(self, k: int, base: dict, log_time: int):
        stamp = {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000}
        if self.has_state:
            state = self._value("state", k)
            if state != self.previous_state:
                old = "start" if self.previous_state is None else enum_name(self.tables["state"], self.previous_state)
                message = f"tick {base['tick']}: {old} -> {enum_name(self.tables['state'], state)}"
                yield "/log", self._log_line(stamp, LOG_INFO, message)
                self.previous_state = state
        flags = self._value("fault_flags", k)
        if flags != self.previous_flags:
            new = bit_names(self.tables["fault_flags"], flags & ~self.previous_flags)
            cause = self.cause(k)
            yield "/faults", {**base, "fault_flags": flags, "flags": bit_names(self.tables["fault_flags"], flags),
                              "new": new, "cause": cause}
            if new:
                yield "/log", self._log_line(stamp, LOG_ERROR, f"tick {base['tick']}: fault {', '.join(new)}: {cause}")
            self.previous_flags = flags

    def cause(self, k: int) -> str:
        """What the boards reported in tick k: link results other than OK, status and input bits set."""
        parts = []
        for b in BOARDS:
            said = []
            link = self._value(f"link_{b}", k)
            if link:
                said.append(f"link {enum_name(self.tables['link'], link)}")
            for name, key in ((f"status_{b}", "status"), (f"dio_in_{b}", "dio_in")):
                bits = bit_names(self.tables[key], self._value(name, k))
                if bits:
                    said.append(f"{key} {'|'.join(bits)}")
            if said:
                parts.append(f"board {b}: {', '.join(said)}")
        return "; ".join(parts) or "no board reported anything (a check of the host's own)"

    @staticmethod
    def _log_line(stamp: dict, level: int, message: str) -> dict:
        return {"timestamp": stamp, "level": level, "message": message, "name": "supervisor", "file": "", "line": 0}
