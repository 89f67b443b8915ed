"""The friction candidate's 1-DOF step: stiction and breakaway, the Stribeck drop after it, creep, Coulomb slip."""
import numpy as np

from identification.diagnosis.forms.friction import friction_step

B = 20.0  # 1/s
DS = 0.005


def run(drive, steps, v0=0.0, coulomb=3.0, ratio=1.0, stribeck_v=0.01, creep_v=0.0):
    """Speeds and positions over `steps` substeps under a constant drive (m/s^2), one rod."""
    x, v = np.zeros((1, 1)), np.full((1, 1), v0)
    decay = np.exp(-B * DS)
    xs, vs = [], []
    for _ in range(steps):
        x, v = friction_step(x, v, np.full((1, 1), drive), B, decay, DS, coulomb, ratio, stribeck_v, creep_v)
        xs.append(float(x[0, 0]))
        vs.append(float(v[0, 0]))
    return np.array(xs), np.array(vs)


def test_a_rod_at_rest_sticks_below_breakaway_and_slips_above_it():
    x, v = run(drive=4.0, steps=200, coulomb=3.0, ratio=1.5)  # breakaway 4.5
    assert np.all(x == 0.0) and np.all(v == 0.0)
    x, v = run(drive=4.6, steps=400, coulomb=3.0, ratio=1.5)
    assert x[-1] > 0 and np.isclose(v[-1], (4.6 - 3.0) / B, rtol=1e-3)  # slipping: Coulomb well above v_s


def test_after_breakaway_the_friction_drops_from_the_static_to_the_coulomb_level():
    """Stribeck: the speed grows faster than Coulomb friction at the static level would allow."""
    _, v = run(drive=4.6, steps=40, coulomb=3.0, ratio=1.5, stribeck_v=0.01)
    _, static_only = run(drive=4.6, steps=40, coulomb=4.5, ratio=1.0)
    assert v[-1] > 3 * static_only[-1] > 0


def test_a_moving_rod_stops_and_stays_where_friction_holds_it():
    _, v = run(drive=1.0, steps=400, v0=0.05, coulomb=3.0)
    stop = int(np.argmax(v == 0.0))
    assert stop > 0 and np.all(v[stop:] == 0.0) and np.all(v[:stop] > 0)


def test_below_the_level_a_creeping_rod_settles_at_the_creep_speed():
    """Inside |v| < v_c the friction is Fc v / v_c: steady drive = (b + Fc / v_c) v."""
    _, v = run(drive=1.5, steps=400, coulomb=3.0, creep_v=0.004)
    assert np.isclose(v[-1], 1.5 / (B + 3.0 / 0.004), rtol=1e-6)
    _, stuck = run(drive=1.5, steps=400, coulomb=3.0, creep_v=0.0)
    assert np.all(stuck == 0.0)


def test_without_friction_the_step_is_the_nominal_one():
    x, v = run(drive=2.0, steps=100, coulomb=0.0, ratio=2.0, creep_v=0.004)
    t = DS * np.arange(1, 101)
    assert np.allclose(v, 2.0 / B * (1 - np.exp(-B * t)), rtol=1e-9)
