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
    times = log_times_ns(log).tolist()
    columns = _plain_columns(log)
    cyl = {prefix: _rows(_stacked(log, prefix)) for prefix in ("ref", "pos", "ref_vel", "s", "u", "dac", "dir")}
    cyl["error"] = _rows(_stacked(log, "ref") - _stacked(log, "pos"))
    poses = _poses(log)
    coded = _Coded(log, columns)
    ticks = columns["tick"] if "tick" in columns else range(log.n_ticks)
    for k, (t, tick, log_time) in enumerate(zip(columns["t"], ticks, times)):
        base = {"t_s": t, "tick": int(tick)}
        yield "/strokes", log_time, {**base, "ref_m": cyl["ref"][k], "pos_m": cyl["pos"][k], "error_m": cyl["error"][k],
                                     "ref_vel_m_per_s": cyl["ref_vel"][k], "s_m_per_s": cyl["s"][k]}
        yield "/commands", log_time, {**base, "u_v": cyl["u"][k], "dac_counts": cyl["dac"][k], "gain_set": cyl["dir"][k]}
        if poses is not None:
            for topic, message in poses.messages(k, base, log_time):
                yield topic, log_time, message
        if coded.has_state:
            yield "/state", log_time, coded.state(k, base)
        for topic, message in coded.changes(k, base, log_time):
            yield topic, log_time, message


def _rows(matrix: np.ndarray) -> list:
    """An array as Python lists (a (n, m) one as n lists), NaN/inf as None (JSON has no NaN)."""
    rows = matrix.tolist()
    for index in zip(*np.nonzero(~np.isfinite(matrix))):
        if len(index) == 1:
            rows[index[0]] = None
        else:
            rows[index[0]][index[1]] = None
    return rows


def _plain_columns(log: RunLog) -> dict[str, list]:
    return {name: _rows(log.column(name)) for name in log.columns}


def _stacked(log: RunLog, prefix: str) -> np.ndarray:
    """Columns prefix_1..6 as (n, 6), NaN for a cylinder the log does not have."""
    nan = np.full(log.n_ticks, np.nan)
    return np.column_stack([log.column(f"{prefix}_{c}") if log.has(f"{prefix}_{c}") else nan for c in range(1, N + 1)])


POSE_KEYS = ("u_m", "v_m", "w_m", "alpha_rad", "beta_rad", "gamma_rad")


class _Poses:
    """The desired and measured poses of every tick as /pose fields and foxglove.PoseInFrame messages."""

    def __init__(self, desired: np.ndarray, measured: np.ndarray):
        self.fields = {which: [dict(zip(POSE_KEYS, row)) for row in _rows(pose)]
                       for which, pose in (("desired", desired), ("measured", measured))}
        self.frames = {which: _frames(pose) for which, pose in (("desired", desired), ("measured", measured))}

    def messages(self, k: int, base: dict, log_time: int):
        yield "/pose", {**base, "desired": self.fields["desired"][k], "measured": self.fields["measured"][k]}
        for which, frames in self.frames.items():
            if frames[k] is not None:
                position, orientation = frames[k]
                yield f"/pose/{which}", {"timestamp": _stamp(log_time), "frame_id": "home",
                                         "pose": {"position": position, "orientation": orientation}}


def _poses(log: RunLog) -> _Poses | None:
    """Desired pose columns and the measured pose (forward kinematics), or None without either."""
    names = [f"pose_d_{d}" for d in ("u", "v", "w", "alpha", "beta", "gamma")]
    desired = np.column_stack([log.column(n) for n in names]) if all(log.has(n) for n in names) else None
    measured = _measured_pose(log)
    if desired is None and measured is None:
        return None
    nan = np.full((log.n_ticks, 6), np.nan)
    return _Poses(nan if desired is None else desired, nan if measured is None else measured)


def _frames(pose: np.ndarray) -> list:
    """Per row (position dict, orientation dict) of the top plate from home, None where the pose is not known;
    R = Rx(alpha) Ry(beta) Rz(gamma) as the quaternion qx(alpha) qy(beta) qz(gamma)."""
    half = 0.5 * pose[:, 3:]
    c, s = np.cos(half), np.sin(half)
    (ca, cb, cg), (sa, sb, sg) = c.T, s.T
    w = ca * cb * cg - sa * sb * sg  # qx * qy = (ca cb, sa cb, ca sb, sa sb); then * qz
    x = sa * cb * cg + ca * sb * sg
    y = ca * sb * cg - sa * cb * sg
    z = ca * cb * sg + sa * sb * cg
    known = np.isfinite(pose).all(axis=1).tolist()
    positions, quaternions = pose[:, :3].tolist(), np.column_stack([x, y, z, w]).tolist()
    return [({"x": p[0], "y": p[1], "z": p[2]}, {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}) if ok else None
            for p, q, ok in zip(positions, quaternions, known)]


def _stamp(log_time: int) -> dict:
    return {"sec": log_time // 1_000_000_000, "nsec": log_time % 1_000_000_000}


def _measured_pose(log: RunLog) -> np.ndarray | None:
    """Pose from the measured strokes by forward kinematics with the log's own rig config (None without one);
    NaN at ticks where it does not converge."""
    from rig.config import config_from_dict
    from rig.errors import UserError
    from rig.kinematics import Geometry

    raw = log.metadata.get("config")
    if not isinstance(raw, dict) or len(log.cylinders) != N:
        return None
    try:
        geom = Geometry.from_config(config_from_dict(raw, str(log.path)))
    except UserError:
        return None
    lengths = np.column_stack([log.pos(c) for c in range(1, N + 1)]) + geom.retracted_length_m
    return batch_forward(geom, lengths)


def batch_forward(geom, lengths: np.ndarray, tol_m: float = 1e-9, max_iter: int = 30) -> np.ndarray:
    """Newton-Raphson forward kinematics of every row of `lengths` (n, 6) at once, from home; NaN rows where a row
    does not converge (rig.kinematics.forward does one pose; this is its batch form for whole logs)."""
    from rig.kinematics import inverse, jacobian

    q = np.zeros_like(lengths)
    for _ in range(max_iter):
        residual = inverse(geom, q) - lengths
        if not (np.abs(residual) >= tol_m).any():
            break
        J = jacobian(geom, q)
        try:
            step = np.linalg.solve(J, residual[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a singular row somewhere: least squares for all rows in this step
            step = np.einsum("nij,nj->ni", np.linalg.pinv(J), residual)
        q = np.where(np.abs(q) < 10.0, q - step, np.nan)  # a row running away stays NaN from then on
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(inverse(geom, q) - lengths) < tol_m).all(axis=1)
    q[bad] = np.nan
    return q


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
        stamp = _stamp(log_time)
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
