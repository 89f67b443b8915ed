"""The tick's compiled kernels: the fused SMC tick gives the step-by-step path's bits, nothing compiles once a core is built."""
import copy
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from mock_backend import MockBackend  # noqa: E402

from controller import laws, safety, tick  # noqa: E402
from controller.safety import FaultFlag, State  # noqa: E402
from controller.tick import ControlCore  # noqa: E402
from controller.trajectory import configured_reference  # noqa: E402
from hal.backend import Command, DioIn, LinkError  # noqa: E402
from rig import calibration  # noqa: E402
from rig.calibration import Calibration  # noqa: E402
from rig.config import parse_config  # noqa: E402

# velocity and soft-limit cuts (the clamp's rare branches) and a missed board now and then (a coasting estimate)
CUTS = ("[safety]\nvelocity_limit_m_per_s = 0.05\nstroke_margin_m = 0.12\n"
        "[trajectory]\nkind = 'sine'\namplitude = [0.02, 0, 0.08, 0, 0, 0]\nduration_s = 4\n")


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=float).view(np.uint64)  # NaN payloads and -0.0 included


def drive(cfg_text: str, hook=None, ticks=range(1200), start_stroke=None):
    """A fused and a step-by-step SMC core on the same feedback (the fused one's commands drive the plant)."""
    cfg = parse_config(cfg_text)
    fast, slow = ControlCore(cfg, configured_reference(cfg), "smc"), ControlCore(cfg, configured_reference(cfg), "smc")
    assert fast.fused
    slow.fused = False
    backend, pending, states = MockBackend(cfg, start_stroke), Command.safe(), set()
    for k in ticks:
        fb = backend.exchange(pending)
        if hook:
            hook(k, fb)
        pending, other = fast.step(k, copy.deepcopy(fb)), slow.step(k, copy.deepcopy(fb))
        assert np.array_equal(bits(fast.row), bits(slow.row)), f"tick {k}: rows differ"
        assert np.array_equal(bits(pending.valve_v), bits(other.valve_v)) and np.array_equal(pending.dio_out, other.dio_out)
        states.add(fast.state)
        if fast.state in (State.SAFE, State.FAULT):
            break
    assert fast.supervisor.transitions == slow.supervisor.transitions
    assert fast.supervisor.flags == slow.supervisor.flags
    assert fast.supervisor.stroke_violations == slow.supervisor.stroke_violations
    assert np.array_equal(bits(fast.error_sq), bits(slow.error_sq)) and fast.error_n == slow.error_n
    return fast, states


def test_the_fused_smc_tick_gives_the_step_by_step_bits():
    def miss(k, fb):
        if k % 37 == 0:
            fb.link[k % 3] = LinkError.MISS
    core, states = drive(CUTS, miss)
    assert core.supervisor.flags & FaultFlag.VELOCITY_LIMIT and core.supervisor.flags & FaultFlag.SOFT_LIMIT
    assert core.supervisor.stroke_violations > 0 and {State.RUNNING, State.STOPPING, State.SAFE} <= states


def test_ticks_before_the_segment_start_give_the_step_by_step_bits():
    """bench/loop_timing.py steps a core round the reference again: tick numbers that go back before the segment began."""
    core, _ = drive("", ticks=[*range(300), *range(100, 150)], start_stroke=np.full(6, 0.1))
    assert core.segment_name == "main" and core.segment_start > 150 and not core.row[tick.SPAN["u"]].any()


FAULTS = {  # from tick 300 on, in the main segment (each found by the compiled checks inside the fused tick)
    FaultFlag.ESTOP: lambda fb: fb.dio_in.__setitem__(2, fb.dio_in[2] | DioIn.ESTOP),
    FaultFlag.LVDT_RAIL: lambda fb: fb.adc_counts.__setitem__(4, 0),
    FaultFlag.LVDT_JUMP: lambda fb: fb.position_m.__setitem__(0, fb.position_m[0] + 0.05),
    FaultFlag.COMMS: lambda fb: fb.link.__setitem__(1, LinkError.MISS),
}


@pytest.mark.parametrize("flag", list(FAULTS))
def test_the_fused_smc_tick_gives_the_step_by_step_bits_up_to_a_fault(flag):
    def inject(k, fb):
        if k >= 300:
            FAULTS[flag](fb)
    core, _ = drive("", inject)
    assert core.state == State.FAULT and core.supervisor.faults[0].flag == flag and core.supervisor.faults[0].tick >= 300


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
    assert core.fused == (law == "smc" and not extra)  # friction feedforward: the law's own compute, step by step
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


def test_the_fused_smc_tick_is_cached_per_version_of_the_kernels_it_calls():
    """numba's cache stamps tick.py alone: a change in laws.py, safety.py or rig/calibration.py must not load stale code."""
    assert [c.cell_contents for c in tick._usual.py_func.__closure__] == [tick._sources_key(*tick.CALLED)]
    assert {m.__name__ for m in tick.CALLED} == {"controller.laws", "controller.safety", "rig.calibration"}
