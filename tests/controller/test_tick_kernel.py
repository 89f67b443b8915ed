"""The tick's compiled kernels: the same bits as the forms they replaced, nothing compiles once a core is built."""
import copy
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import MockBackend  # noqa: E402

from controller import laws, safety, tick  # noqa: E402
from controller.safety import State  # noqa: E402
from controller.tick import ControlCore  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from hal.backend import Command  # noqa: E402
from rig import calibration  # noqa: E402
from rig.calibration import Calibration  # noqa: E402
from rig.config import parse_config  # noqa: E402


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.uint64)  # NaN payloads and -0.0 included


@pytest.mark.parametrize("n", [1, 6, 8])
def test_volts_to_counts_into_matches_volts_to_counts(n):
    cal = Calibration(parse_config("").cylinders)
    halfway = cal.v_at_zero + (np.arange(-3, cal.dac_full_scale + 4) + 0.5) * cal.v_per_count  # ties go to even
    special = np.array([0.0, -0.0, 1e-300, -1e-300, np.inf, -np.inf, np.nan, 1e300, -1e300])
    volts = np.concatenate([np.linspace(-12, 12, 20011), halfway, np.nextafter(halfway, np.inf), special])
    volts = np.concatenate([volts, np.zeros(-len(volts) % n)])
    for chunk in volts.reshape(-1, n):
        out = np.full(n, 7.0)
        with np.errstate(invalid="ignore"):
            cal.volts_to_counts_into(chunk, out)
            expected = cal.volts_to_counts(chunk).astype(float)
        assert np.array_equal(bits(out), bits(expected)), chunk


def compiled_kernels() -> dict:
    kernels = (*laws.KERNELS, *safety.KERNELS, *calibration.KERNELS, *tick.KERNELS)
    return {k.py_func.__qualname__: len(k.signatures) for k in kernels}


@pytest.mark.parametrize("law, extra", [("smc", ""), ("smc", "[controller.smc]\nfriction_comp_v = 0.2\n"), ("p", ""), ("pid", "")])
def test_nothing_compiles_once_the_core_is_built(law, extra):
    """Every kernel a tick calls is loaded by ControlCore() with the types a tick passes, whatever the backend's dtypes."""
    cfg = parse_config("[trajectory]\nduration_s = 2\n" + extra)
    core = ControlCore(cfg, configured_reference(cfg), law)
    before = compiled_kernels()
    backend, pending = MockBackend(cfg), Command.safe()
    for k in range(400):
        fb = backend.exchange(pending)
        if k % 2:  # the other dtypes a backend may use (uint8 or int64 bits and codes)
            fb.dio_in, fb.status, fb.link = (a.astype(np.int64 if a.dtype == np.uint8 else np.uint8)
                                            for a in (fb.dio_in, fb.status, fb.link))
        if k == 200:
            fb.adc_counts[2] = 0  # an ADC at the rail: a fault, its message, FAULT ticks, a reset and a restart
        if k == 250:
            assert core.state == State.FAULT and core.reset_fault(k, fb)
        pending = core.step(k, fb)
    assert core.state in (State.RUNNING, State.STOPPING, State.SAFE) and compiled_kernels() == before


def test_a_deep_copied_core_steps_as_the_original():
    """platformd replay probes a copy of the core one tick ahead (controller/commands/replay.py)."""
    cfg = parse_config("[trajectory]\nduration_s = 2\n")
    core = ControlCore(cfg, configured_reference(cfg), "smc")
    backend, pending = MockBackend(cfg), Command.safe()
    for k in range(150):
        pending = core.step(k, backend.exchange(pending))
    probe = copy.deepcopy(core)
    for k in range(150, 160):
        fb = backend.exchange(pending)
        pending, other = core.step(k, copy.deepcopy(fb)), probe.step(k, copy.deepcopy(fb))
        assert np.array_equal(bits(core.row), bits(probe.row)) and np.array_equal(pending.valve_v, other.valve_v)
