"""Rig stand-in data for tests and the bench: the project's full simulation with one hidden effect, three logs.

The hidden effects use the sim's own forms (Stribeck friction with stiction, second-order spool, fractional
delay, asymmetric dead-band, one-sided saturation, chamber pressure dynamics, sensor play, constant force),
which differ from the diagnosis candidates' simple forms.
"""
from __future__ import annotations

import contextlib
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.job import run_offline
from identification.diagnosis.data import LogArrays, from_runlog
from identification.rig_signal import build_reference
from rig.config import load_config, merge_tables, parse_config
from rig.effects import EFFECTS as REGISTRY
from runlog.reader import read_log

EFFECTS = tuple(REGISTRY)
BASE_CONFIG = Path(__file__).resolve().parents[1] / "config" / "sim.toml"


@dataclass
class Scenario:
    """One hidden effect (or none) on some cylinders, with its sim-schema parameters."""

    effect: str  # or "none"
    cylinders: tuple[int, ...]
    params: dict
    seed: int

    def overrides(self) -> dict:
        sim = {"seed": self.seed, "sensor": {"noise_std_m": 2e-5}}
        # a clean rig underneath: config/sim.toml's own effects (its mild seal friction) are switched off
        sim["effects"] = {name: {"cylinders": []} for name in EFFECTS}
        if self.effect != "none":
            sim["effects"][self.effect] = {"cylinders": list(self.cylinders), **self.params}
        # a leg held by stiction while the SMC winds its command up implies travel the LVDT does not show; a rig
        # with seals this sticky is configured with a wider frozen-LVDT travel margin than the 20 mm default
        return {"sim": sim, "safety": {"lvdt_frozen_travel_m": 0.06}}


def random_scenario(effect: str, rng: np.random.Generator, seed: int) -> Scenario:
    """Realistic magnitudes (the registry's samplers) on 1-3 random cylinders (some effects, e.g. a delay, sit on
    all six for a share of the cases)."""
    count = int(rng.integers(1, 4))
    cylinders = tuple(sorted(int(c) for c in rng.choice(np.arange(1, 7), count, replace=False)))
    share = REGISTRY[effect].all_cylinders_share if effect in REGISTRY else 0.0
    if share > 0 and rng.random() < share:
        cylinders = (1, 2, 3, 4, 5, 6)
    params = random_params(effect, rng)
    return Scenario(effect, cylinders if effect != "none" else (), params, seed)


def random_params(effect: str, rng: np.random.Generator) -> dict:
    """Sim-schema parameters of the effect from its sampler in the registry; none for 'none'."""
    return REGISTRY[effect].sample(rng) if effect in REGISTRY else {}


def multisine(n: int, rate_hz: float, rng, amplitude_m: float, top_hz: float) -> np.ndarray:
    t = np.arange(n) / rate_hz
    freqs = np.linspace(0.1, top_hz, 7)
    signal = sum(np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) / (1 + f) for f in freqs)
    fade = np.clip(t / 1.0, 0, 1) * np.clip((t[-1] - t) / 1.0, 0, 1)
    return amplitude_m * fade * signal / np.max(np.abs(signal))


def waypoints(n: int, rate_hz: float, rng, amplitude_m: float, dwell_s: float = 2.0, move_s: float = 0.6) -> np.ndarray:
    t = np.arange(n) / rate_hz
    levels = np.r_[0.0, rng.uniform(-amplitude_m, amplitude_m, int(t[-1] // dwell_s) + 2)]
    k = (t // dwell_s).astype(int)
    s = np.clip((t % dwell_s) / move_s, 0, 1)
    return levels[k] + (levels[k + 1] - levels[k]) * s * s * (3 - 2 * s)


def generate(scenario: Scenario, ident_periods_samples: int = 4096, run_s: float = 60.0, holdout_s: float = 60.0,
             keep_logs_in: str | Path | None = None, quiet: bool = True) -> tuple[LogArrays, LogArrays, LogArrays, object]:
    """(ident, run, holdout, cfg): an SCM identify run under P control, a multisine and a waypoint run under SMC.

    With keep_logs_in the run logs stay there (ident/, run/, holdout/) and metadata['path'] names each.
    """
    base = load_config(BASE_CONFIG)
    raw = merge_tables(base.raw, scenario.overrides())
    raw = merge_tables(raw, {"identification": {"length_samples": ident_periods_samples}})
    cfg = parse_config("", str(BASE_CONFIG), raw)
    rng = np.random.default_rng(scenario.seed + 1000)
    rate = cfg.controller.rate_hz
    mid = 0.5 * cfg.cylinders.stroke_m
    ident_ref = build_reference(cfg, (1, 2, 3, 4, 5, 6)).stroke_m
    n_run, n_hold = int(run_s * rate), int(holdout_s * rate)
    # six-DOF motion: a common heave part plus one of each leg's own (any stroke set near home is a pose), so
    # the legs move apart and the platform tilts, shifts and yaws as it does on the rig
    amplitude = rng.uniform(0.012, 0.02)
    run_ref = mid + multisine(n_run, rate, rng, amplitude, 1.2)[:, None] + np.stack(
        [multisine(n_run, rate, rng, 0.5 * amplitude, 1.2) for _ in range(6)], axis=1)
    hold_ref = mid + waypoints(n_hold, rate, rng, 0.02)[:, None] + np.stack(
        [waypoints(n_hold, rate, rng, 0.008) for _ in range(6)], axis=1)
    out = []
    with tempfile.TemporaryDirectory() as tmp, quiet_stdout(quiet):
        root = Path(keep_logs_in) if keep_logs_in is not None else Path(tmp)
        for name, ref, law in (("ident", ident_ref, "p"), ("run", run_ref, "smc"), ("holdout", hold_ref, "smc")):
            result = run_offline(cfg, stroke_reference=ref, law=law, log_dir=str(root / name))
            if result.exit_code != 0:
                raise RuntimeError(f"scenario {scenario}: the {name} run ended in {result.summary.get('final_state')}: "
                                   f"{result.summary.get('faults')}")
            arrays = from_runlog(read_log(result.log_path), f"{name}.arrows")
            arrays.metadata.update(stroke_reference=ref, path=str(result.log_path))
            out.append(arrays)
    return out[0], out[1], out[2], cfg


@contextlib.contextmanager
def quiet_stdout(quiet: bool):
    """Silence the loop's console status and info events while generating (warnings still show)."""
    if not quiet:
        yield
        return
    import logging
    import os

    import structlog

    previous = structlog.get_config()
    structlog.configure(wrapper_class=structlog.make_filtering_bound_logger(logging.WARNING))
    try:
        with open(os.devnull, "w") as sink, contextlib.redirect_stdout(sink):
            yield
    finally:
        structlog.configure(**previous)
