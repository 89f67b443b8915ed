"""Run the normal loop code path as fast as possible (in-process sim) or in real time: for identify, tests and benches."""
from __future__ import annotations

import numpy as np

from controller.job import RunResult, execute
from controller.trajectory import configured_reference, move_between, reference_from_strokes
from rig.config import RigConfig


def run_offline(cfg: RigConfig, stroke_reference: np.ndarray | None = None, law: str | None = None, *,
                log_dir: str | None = None, metadata: dict | None = None, realtime: bool = False,
                status: bool = False, duration_s: float | None = None, backend_options: dict | None = None) -> RunResult:
    """Run the configured trajectory, or a per-cylinder stroke reference (N, 6) in m at the control rate.

    Returns RunResult(summary, log_path, exit_code). With log_dir the run log goes there instead of
    the config's logging.dir.
    """
    if log_dir is not None:
        from rig.config import config_from_dict, merge_tables

        raw = merge_tables(cfg.raw, {"logging": {"dir": str(log_dir)}})
        cfg = _with_raw(cfg, config_from_dict(raw, cfg.source))
    if stroke_reference is None:
        reference = configured_reference(cfg)
    else:
        reference = reference_from_strokes(cfg, stroke_reference)
    return execute(cfg, reference, law=law, realtime=realtime, metadata=metadata, status=status,
                   duration_s=duration_s, backend_options=backend_options)


def _with_raw(original: RigConfig, new: RigConfig) -> RigConfig:
    new._source = original.source
    return new


def mid_stroke_hold(cfg: RigConfig, seconds: float) -> np.ndarray:
    """A stroke reference holding every cylinder at mid-stroke (a building block for identification signals)."""
    n = int(round(seconds * cfg.controller.rate_hz))
    return np.full((n, 6), 0.5 * cfg.cylinders.stroke_m)


__all__ = ["run_offline", "mid_stroke_hold", "move_between", "RunResult"]
