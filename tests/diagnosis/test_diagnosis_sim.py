"""The diagnosis on rig data made by the project's full simulation with a hidden effect it is not told about.

Short logs (an SCM identify run of two 20 s periods under P, 20 s multisine and 20 s waypoint six-DOF runs under SMC)
keep the folder fast. Each case asserts effect, cylinders and held-out shrink.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from identification.diagnosis.coupling import for_logs
from identification.diagnosis.engine import Settings, diagnose
from identification.diagnosis.nominal_rows import from_ident_log
from identification.diagnosis.report import ambiguity, write_outputs
from controller.scenarios import Scenario, generate

ROOT = Path(__file__).resolve().parents[2]
SHORT = (2048, 20.0, 20.0)

CASES = {
    "none": Scenario("none", (), {}, 21),
    "friction": Scenario("friction", (2, 5), {"coulomb_n": 180.0, "static_n": 260.0, "stribeck_velocity_m_per_s": 0.01}, 22),
    "deadband": Scenario("deadband", (3,), {"positive_v": 0.22, "negative_v": 0.1}, 23),
    "delay": Scenario("delay", (1, 2, 3, 4, 5, 6), {"delay_s": 0.0135}, 24),
    "saturation": Scenario("saturation", (4,), {"expansion_v": 0.2}, 25),
    "load_bias": Scenario("load_bias", (1, 6), {"force_n": -150.0}, 26),
    "backlash": Scenario("backlash", (5,), {"width_m": 0.001}, 27),
    "valve_dynamics": Scenario("valve_dynamics", (1, 2, 3, 4, 5, 6), {"natural_frequency_rad_s": 55.0, "damping_ratio": 0.6}, 28),
    "compressibility": Scenario("compressibility", (2,), {"bulk_modulus_pa": 3e7, "dead_volume_m3": 3e-4}, 29),
}
NEAR_EQUIVALENT = {"valve_dynamics": "delay"}


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    cache = {}

    def get(name):
        if name not in cache:
            ident, run, hold, cfg = generate(CASES[name], *SHORT, keep_logs_in=tmp_path_factory.mktemp(name))
            cache[name] = (diagnose(ident, [run], hold, nominal=from_ident_log(ident)[0], settings=Settings(progress=False),
                     coupling=for_logs(ident)), (ident, run, hold, cfg))
        return cache[name]
    return get


def test_clean_sim_answers_none(diagnosed):
    diag, _ = diagnosed("none")
    assert diag.summary["effect"] == "none"
    assert diag.summary["location"]["cylinders"] == []
    assert diag.summary["shrink_pct"] == 0.0


@pytest.mark.parametrize("name", [n for n in CASES if n != "none"])
def test_hidden_effect_named_located_and_shrinks_held_out(diagnosed, name):
    diag, _ = diagnosed(name)
    s = diag.summary
    if name in NEAR_EQUIVALENT and s["effect"] == NEAR_EQUIVALENT[name]:
        # a second-order spool well above the loop's band is a delay at 100 Hz: the report must say it is ambiguous
        assert (ambiguity(diag) or {}).get("with") == name, s["ranking"][:2]
    else:
        assert s["effect"] == name, s["ranking"][:3]
    assert sorted(s["location"]["cylinders"]) == sorted(CASES[name].cylinders)
    assert s["shrink_pct"] >= 30.0
    assert s["gap_after_rms_m"] < s["gap_before_rms_m"]


def test_outputs_have_the_issue_keys_and_the_patch_reproduces_the_rig(diagnosed, tmp_path):
    diag, (ident, run, hold, cfg) = diagnosed("load_bias")
    paths = write_outputs(diag, tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert set(doc) == {"effect", "location", "gap_before_rms_m", "gap_after_rms_m", "shrink_pct", "noise_floor_rms_m",
                        "holdout", "ranking", "per_cylinder"}
    assert set(doc["location"]) == {"cylinders", "direction", "band_hz", "regime"}
    assert set(doc["ranking"][0]) == {"effect", "cylinders", "params", "holdout_gap_after_rms_m", "shrink_pct", "weight"}
    assert len(doc["per_cylinder"]) == 6 and {"cylinder", "gap_rms_m", "expansion_rms_m", "retraction_rms_m"} <= set(doc["per_cylinder"][0])
    for png in ("residual_by_cylinder.png", "spectra.png", "holdout_overlay.png", "ranking.png"):
        assert (tmp_path / png).stat().st_size > 1000
    assert "<table>" in paths["html"].read_text()
    # the clean sim with the patch merged must track like the rig did on the held-out trajectory
    import tomllib

    from controller.job import run_offline
    from identification.diagnosis.data import from_runlog
    from controller.scenarios import quiet_stdout
    from rig.config import merge_tables, parse_config
    from runlog.reader import read_log

    patch = tomllib.loads(paths["patch"].read_text())
    clean_raw = merge_tables(cfg.raw, {"sim": {"effects": {"load_bias": {"cylinders": []}}}})
    errors = {}
    for label, raw in (("clean", clean_raw), ("patched", merge_tables(clean_raw, patch))):
        with quiet_stdout(True):
            result = run_offline(parse_config("", "patched", raw), stroke_reference=hold.metadata["stroke_reference"],
                                 law="smc", log_dir=str(tmp_path / label))
        replay = from_runlog(read_log(result.log_path), label)
        errors[label] = replay.pos[:, replay.metadata["main_rows"]] - hold.pos[:, hold.metadata["main_rows"]]
    cols = [c - 1 for c in doc["location"]["cylinders"]]
    rms = {k: float(np.sqrt(np.mean(v[cols] ** 2))) for k, v in errors.items()}
    assert rms["patched"] < 0.5 * rms["clean"], rms


def test_command_on_csv_from_another_tool_and_on_its_own_run_logs(diagnosed, tmp_path):
    _, (ident, run, hold, _) = diagnosed("delay")
    paths = []
    for log in (ident, run, hold):  # a minimal CSV as another tool writes it: no metadata, t and three columns per cylinder
        path = tmp_path / log.name.replace(".arrows", ".csv")
        header = ["t"] + [f"{p}_{c}" for c in range(1, 7) for p in ("ref", "pos", "u")]
        columns = [np.arange(log.n) / log.rate_hz] + [getattr(log, p)[c - 1] for c in range(1, 7) for p in ("ref", "pos", "u")]
        np.savetxt(path, np.column_stack(columns), delimiter=",", header=",".join(header), comments="", fmt="%.9g")
        paths.append(path)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "controller.cli", "diagnose", "--ident", str(paths[0]), "--real", str(paths[1]),
           "--out", str(out), "--quiet"]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    doc = json.loads((out / "diagnosis.json").read_text())
    assert doc["effect"] == "delay"
    assert "time split" in doc["holdout"]
    own = subprocess.run([sys.executable, "-m", "controller.cli", "diagnose", "--ident", ident.metadata["path"], "--real",
                          run.metadata["path"], "--holdout", hold.metadata["path"], "--out", str(tmp_path / "own"), "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert own.returncode == 0, own.stderr
    own_doc = json.loads((tmp_path / "own" / "diagnosis.json").read_text())
    assert own_doc["effect"] == "delay" and own_doc["holdout"] == Path(hold.metadata["path"]).name
    bad = subprocess.run([sys.executable, "-m", "controller.cli", "diagnose", "--ident", str(tmp_path / "missing.csv"),
                          "--real", str(paths[1]), "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "missing.csv" in bad.stderr and "Traceback" not in bad.stderr
