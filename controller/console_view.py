"""What the console page is sent: the status JSON and the platform's joint positions (rig kinematics) for its drawing."""
from __future__ import annotations

import math
import time

import numpy as np

from rig.kinematics import Geometry, KinematicsError, forward, rotation_one

POSE_NAMES = ("u", "v", "w", "alpha", "beta", "gamma")


def clean(value):
    """JSON-safe numbers: NaN and infinities become None (JSON has no NaN), numpy scalars plain Python."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def rows_json(rows: np.ndarray) -> list:
    """Rows as lists of numbers rounded to 7 decimals (0.1 um, 0.1 uV), non-finite -> None."""
    rounded = np.round(rows, 7)
    out = rounded.tolist()
    if not np.isfinite(rounded).all():
        bad = ~np.isfinite(rounded)
        for i, j in zip(*np.nonzero(bad)):
            out[i][j] = None
    return out


def _job_part(view) -> dict:
    job = view.job
    status = view.status
    return {
        "tick": status.get("tick"),
        "faults": view.faults,
        "link": status.get("link", {}),
        "transitions": view.transitions,
        "dropped_rows": view.rows_missed,  # rows this console did not get (the job itself never drops one)
        "wake_lateness_us": status.get("wake_lateness_us"),
        "compute_us": status.get("compute_us"),
        "exchange_us": status.get("exchange_us"),
        "control_us": status.get("control_us"),
        "overruns": status.get("overruns"),
        "rows_received": view.rows_received,
        "row_age_s": round(time.time() - view.last_row_time, 3) if view.last_row_time else None,
        "job": {key: job.get(key) for key in ("pid", "config", "dt_s", "boards", "started_utc")},
    }


def build_status(feed, runner, config_path: str) -> dict:
    """GET /api/status: the attached job's state (or NO_JOB), its link, timing, transitions and faults."""
    view, ring, generation = feed.snapshot()
    out = {"state": "NO_JOB", "tick": None, "faults": [], "link": {}, "transitions": [], "config": config_path,
           "generation": generation, "job": None,
           "feed_errors": feed.errors, "feed_last_error": feed.last_error, "last_job": None, "runner": runner.describe() if runner else None}
    if view is not None:
        out.update(_job_part(view))
        latest = ring.latest() if ring is not None else None
        row_state = view.state_of_row(latest)
        out["state"] = row_state or view.status.get("state") or "INIT"
        if latest is not None and "tick" in view.index:
            out["tick"] = int(latest[view.index["tick"]])
    last = feed.last_view
    if last is not None:
        final_row = last.final_row
        part = _job_part(last)
        part["final_state"] = last.state_of_row(final_row) or last.status.get("state") or "UNKNOWN"
        if final_row is not None and "tick" in last.index:
            part["tick"] = int(final_row[last.index["tick"]])
        out["last_job"] = part
        if view is None:  # nothing runs: the last job's faults and transitions still explain what happened
            out["faults"], out["transitions"] = last.faults, last.transitions
    return clean(out)


class PlatformDrawing:
    """Joint positions for the page's top and side views: base joints, the top joints of the desired pose
    (pose_d columns) and of the measured pose (forward kinematics of the measured strokes)."""

    def __init__(self, geometry: Geometry):
        self.geometry = geometry
        self.guess = np.zeros(6)

    def describe(self) -> dict:
        g = self.geometry
        return clean({"base_joints": g.base_joints.tolist(), "top_joints_local": g.top_joints.tolist(),
                      "home_height_m": g.home_height_m, "retracted_length_m": g.retracted_length_m,
                      "stroke_m": g.stroke_m})

    def top_joints(self, pose: np.ndarray) -> list:
        g = self.geometry
        d = np.asarray(pose[:3], float) + (0.0, 0.0, g.home_height_m)
        return (g.top_joints @ rotation_one(*pose[3:6]).T + d).tolist()

    def of_row(self, row: np.ndarray, index: dict) -> dict | None:
        """The drawing of one row: poses and joints, desired and measured; a part whose columns are missing or
        not finite (no reference during the move home) is None, the whole None when neither is there."""
        try:
            desired = np.array([row[index[f"pose_d_{n}"]] for n in POSE_NAMES])
            strokes = np.array([row[index[f"pos_{i}"]] for i in range(1, 7)])
        except KeyError:
            return None
        out = {"pose_desired": None, "top_desired": None, "pose_measured": None, "top_measured": None}
        if np.isfinite(desired).all():
            out["pose_desired"], out["top_desired"] = desired.tolist(), self.top_joints(desired)
        if np.isfinite(strokes).all():
            self._measured(strokes, out)
        return clean(out) if out["top_desired"] or out["top_measured"] else None

    def _measured(self, strokes: np.ndarray, out: dict) -> None:
        try:
            result = forward(self.geometry, strokes + self.geometry.retracted_length_m, guess=self.guess, tol_m=1e-7)
        except KinematicsError:
            self.guess = np.zeros(6)
            return
        self.guess = result.pose
        out["pose_measured"], out["top_measured"] = result.pose.tolist(), self.top_joints(result.pose)
