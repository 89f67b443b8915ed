"""Loop-level faults on the in-process sim (e-stop, LVDT wire break, frozen LVDT): safe envelope, FAULT, log, exit 1, recovery."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from fault_checks import (  # noqa: E402
    assert_complete_log,
    assert_envelope,
    assert_valves_zero_from,
    columns,
    first_tick_where,
    soft_limits,
    toml_value,
    with_settings,
)

from controller.cli import main  # noqa: E402
from controller.tick import ControlCore  # noqa: E402
from controller.job import run_offline  # noqa: E402
from controller.safety import State  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from hal.backend import BoardStatus, Command, DioIn  # noqa: E402
from rig.config import parse_config  # noqa: E402
from sim_backend.backend import SimBackend  # noqa: E402
from runlog.schema import COLUMN_INDEX  # noqa: E402
from sim_backend.plant import Plant  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SIM_TOML = ROOT / "config" / "sim.toml"
# A frozen reading can only be told from a still rod after a while; the default (200 ticks) lets the
# demo's cylinder reach its end stop first (docs/safety.md), so these runs use a tighter setting.
FROZEN_TICKS = 20
REF_COLUMNS = [COLUMN_INDEX[f"ref_{i}"] for i in range(1, 7)]
FAULTS = {
    "estop": ({"kind": "estop", "at_s": 1.0}, "ESTOP"),
    "wire_break": ({"kind": "wire_break", "at_s": 1.0, "cylinder": 3}, "LVDT_RAIL"),
    "frozen_sensor": ({"kind": "frozen_sensor", "at_s": 1.5, "cylinder": 2}, "LVDT_FROZEN"),
}


class TracedPlant(Plant):
    """The sim plant, recording the true stroke of every cylinder after each control period."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.true_trace: list[np.ndarray] = []

    def advance(self, seconds: float) -> None:
        super().advance(seconds)
        self.true_trace.append(self.true_stroke_m().copy())


def sim_config(fault: dict, extra: dict | None = None):
    table = {"sim": {"faults": [fault]}, "safety": {"lvdt_frozen_ticks": FROZEN_TICKS}, "controller": {"realtime": False}}
    for key, value in (extra or {}).items():
        table.setdefault(key, {}).update(value)
    return parse_config(SIM_TOML.read_text(), str(SIM_TOML), table)


def onset_tick(log, kind: str, cylinder: int) -> int:
    """First tick whose feedback shows the injected fault (frozen: the first identical reading)."""
    if kind == "estop":
        dio = columns(log, "dio_in", 3).astype(int)
        status = columns(log, "status", 3).astype(int)
        return first_tick_where(log, np.any((dio & DioIn.ESTOP) | (status & BoardStatus.ESTOP_LATCHED), axis=1))
    adc = log.column(f"adc_{cylinder}")
    if kind == "wire_break":
        return first_tick_where(log, adc <= 0)
    same = np.r_[False, adc[1:] == adc[:-1]]
    frozen_until_end = np.flip(np.cumprod(np.flip(same))).astype(bool)  # identical to the end of the run
    return first_tick_where(log, frozen_until_end) - 1


@pytest.mark.parametrize("name", list(FAULTS))
def test_sim_fault_latches_and_stays_in_the_envelope(name, tmp_path):
    fault, flag = FAULTS[name]
    cfg = sim_config(fault)
    plant = TracedPlant(cfg, seed=cfg.sim.seed)
    result = run_offline(cfg, log_dir=str(tmp_path), backend_options={"plant": plant})
    summary = result.summary
    assert result.exit_code == 1 and summary["final_state"] == "FAULT"
    assert [f["fault"] for f in summary["faults"]] == [flag], summary["faults"]
    fault_tick = summary["faults"][0]["tick"]
    log = assert_complete_log(result.log_path, summary)
    onset = onset_tick(log, fault["kind"], fault.get("cylinder", 1))
    if name == "frozen_sensor":  # told from a still rod only after FROZEN_TICKS hard-commanded ticks
        assert onset < fault_tick <= onset + 3 * FROZEN_TICKS, (onset, fault_tick)
    else:
        assert fault_tick == onset, "not detected in the tick its feedback showed it"
    assert_valves_zero_from(log, fault_tick)
    assert_envelope(log, cfg)
    lo, hi = soft_limits(cfg)
    true = np.array(plant.true_trace)
    assert true.min() >= lo and true.max() <= hi, f"true stroke {true.min():.4f}..{true.max():.4f} m beyond the soft limits"


@pytest.mark.parametrize("name", list(FAULTS))
def test_cli_exits_1_and_lists_the_fault_with_its_tick(name, tmp_path, capsys):
    fault, flag = FAULTS[name]
    if name == "frozen_sensor":
        fault = dict(fault, at_s=0.5)
    else:
        fault = dict(fault, at_s=0.4)
    entry = "\n".join(f"{k} = {toml_value(v)}" for k, v in fault.items())
    text = with_settings(SIM_TOML.read_text(), {"logging": {"dir": str(tmp_path)}, "controller": {"realtime": False},
                                                "safety": {"lvdt_frozen_ticks": FROZEN_TICKS}})
    config = tmp_path / "rig.toml"
    config.write_text(text + f"\n[[sim.faults]]\n{entry}\n")
    summary_path = tmp_path / "s.json"
    code = main(["--config", str(config), "--duration", "4", "--summary-json", str(summary_path)])
    err = capsys.readouterr().err
    assert code == 1, err[-2000:]
    assert "Traceback" not in err
    summary = json.loads(summary_path.read_text())
    assert [f["fault"] for f in summary["faults"]] == [flag]
    tick = summary["faults"][0]["tick"]
    assert "supervisor.fault" in err and f"tick={tick}" in err and f"fault={flag}" in err  # the structlog event
    assert_complete_log(summary["log_path"], summary)


def drive(backend, core, pending, ticks):
    """The loop's own order of calls (exchange, step) for `ticks` ticks; returns the next command and the last feedback."""
    fb = None
    for tick in ticks:
        fb = backend.exchange(pending)
        pending = core.step(tick, fb)
    return pending, fb


def test_estop_recovery_only_after_release_and_bumpless():
    cfg = sim_config({"kind": "estop", "at_s": 1.0, "duration_s": 0.5})
    backend = SimBackend(cfg)
    backend.open()
    core = ControlCore(cfg, configured_reference(cfg))
    pending, _ = drive(backend, core, Command.safe(), range(0, 101))
    assert core.state == State.FAULT and core.supervisor.faults[0].tick == 100
    # still pressed: neither the board nor the host lets go
    pending, fb = drive(backend, core, Command.safe(), range(101, 120))
    backend.clear_faults()
    fb = backend.exchange(Command.safe())
    assert not core.reset_fault(120, fb) and core.state == State.FAULT
    # released at 1.5 s, but the board's latch is not cleared yet: still refused
    pending, fb = drive(backend, core, Command.safe(), range(121, 160))
    assert not np.any(fb.dio_in & DioIn.ESTOP)
    assert not core.reset_fault(160, fb)
    backend.clear_faults()
    fb = backend.exchange(Command.safe())
    assert core.reset_fault(161, fb) and core.state == State.READY
    measured = fb.position_m.copy()
    fb = backend.exchange(Command.safe())
    pending = core.step(162, fb)
    first_ref = np.array([core.row[i] for i in REF_COLUMNS])
    assert np.max(np.abs(first_ref - measured)) < 0.001, "the restart does not start from the measured positions"
    assert np.max(np.abs(pending.valve_v)) < 1.0, f"bump at the restart: {pending.valve_v}"
    assert core.state == State.RUNNING
    pending, fb = drive(backend, core, pending, range(163, 163 + 2000))
    backend.close()
    assert core.state == State.SAFE, core.supervisor.faults
    np.testing.assert_allclose(fb.position_m, 0.5 * cfg.cylinders.stroke_m, atol=0.003)  # moved home from where it was
