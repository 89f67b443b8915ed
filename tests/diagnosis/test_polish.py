"""The fits behind a diagnosis's choice: lag forms meet at one lag in the near-tie polish, refine keeps each cylinder's best
fit, and the load bias grid reaches a large load past a refit that mimics it."""
from __future__ import annotations

import numpy as np
import pytest

from identification.diagnosis.engine import default_start
from identification.diagnosis.fit import FitResult, refine, residuals
from identification.diagnosis.model import CANDIDATES, FORMS, N_NOM
from identification.diagnosis.data import LogArrays
from identification.diagnosis.windows import build_windows


@pytest.mark.parametrize("name", ["delay", "valve_dynamics", "compressibility"])
def test_a_lag_form_starts_at_the_lag_it_is_given(name):
    lags = np.array([0.012, 0.025, 0.04])
    params = FORMS[name].with_lag(lags)
    assert params.shape == (3, CANDIDATES[name].k)
    assert np.allclose(FORMS[name].lag_s(params), lags)


@pytest.mark.parametrize("name", ["friction", "deadband", "saturation", "backlash", "load_bias"])
def test_forms_that_do_not_lag_have_no_lag(name):
    params = np.tile(CANDIDATES[name].start_points()[0], (2, 1))
    assert FORMS[name].lag_s(params) is None and FORMS[name].with_lag(np.ones(2)) is None


def spool_log(n=2500, seed=3, wn=45.0, zeta=0.8):
    """Two P-controlled cylinders (0.2 ms steps): the first behind a second-order spool, the second without one."""
    rng = np.random.default_rng(seed)
    a, b, kp, dt = 9.0, 21.0, 25.0, 0.01
    t = np.arange(n) * dt
    ref = 0.15 + 0.01 * np.sin(2 * np.pi * 0.7 * t) + 0.004 * np.sin(2 * np.pi * 2.3 * t + 1)
    x, v, spool, rate, held = np.full(2, 0.15), np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    pos, u = np.empty((2, n)), np.empty((2, n))
    for k in range(n):
        pos[:, k] = x + rng.normal(0, 2e-5, 2)
        u[:, k] = kp * (ref[k] - pos[:, k])
        for _ in range(50):
            rate += 0.0002 * (wn**2 * (held - spool) - 2 * zeta * wn * rate)
            spool += 0.0002 * rate
            drive = np.array([spool[0], held[1]])
            v += 0.0002 * (a * drive - b * v)
            x += 0.0002 * v
        held = u[:, k].copy()
    return LogArrays("spool", 100.0, np.tile(ref, (2, 1)), pos, u, 1, "p", kp, (1, 2))


def test_refine_keeps_per_cylinder_the_best_of_its_starts_and_leaves_other_rows_alone():
    ws = build_windows([spool_log()], 40, 10)
    ws.direction_rule = "motion"
    candidate = CANDIDATES["valve_dynamics"]
    stalled = np.c_[default_start(2)[:, :N_NOM], [[300.0, 2.0], [300.0, 2.0]]]  # far up the valley: a 13 ms lag
    r = residuals(ws, stalled, candidate)
    before = FitResult(candidate, stalled, np.sqrt(np.mean(r**2, axis=1)), r.shape[1])
    at_true_lag = np.c_[stalled[:, :N_NOM], FORMS["valve_dynamics"].with_lag(np.full(2, 2 * 0.8 / 45.0))]
    after = refine(ws, before, 15, rows=np.array([0]), also_from=(at_true_lag,))
    assert after.rms[0] < 0.5 * before.rms[0]
    assert np.isclose(FORMS["valve_dynamics"].lag_s(after.theta[:, N_NOM:])[0], 2 * 0.8 / 45.0, rtol=0.15)
    assert np.array_equal(after.theta[1], stalled[1]) and after.rms[1] == before.rms[1]
    again = refine(ws, after, 3, rows=np.array([0]))
    assert again.rms[0] <= after.rms[0]


def loaded_log(n=3000, seed=5, load=-3.1):
    """Two P-controlled cylinders (a = 9, b = 21): the first pushed by a constant load of `load` m/s^2 (a 295 N load on
    a 95 kg leg), the second free."""
    rng = np.random.default_rng(seed)
    a, b, kp, dt = 9.0, 21.0, 25.0, 0.01
    t = np.arange(n) * dt
    ref = 0.1 + 0.02 * np.sin(2 * np.pi * 0.4 * t) + 0.008 * np.sin(2 * np.pi * 1.7 * t + 1)
    x, v, held = np.full(2, 0.1), np.zeros(2), np.zeros(2)
    pos, u = np.empty((2, n)), np.empty((2, n))
    for k in range(n):
        pos[:, k] = x + rng.normal(0, 2e-5, 2)
        u[:, k] = kp * (ref[k] - pos[:, k])
        for _ in range(20):
            v += 0.0005 * (a * held - b * v + np.array([load, 0.0]))
            x += 0.0005 * v
        held = u[:, k].copy()
    return LogArrays("loaded", 100.0, np.tile(ref, (2, 1)), pos, u, 1, "p", kp, (1, 2))


def test_a_load_bias_three_times_the_grids_old_reach_is_found_past_a_refit_that_mimics_it():
    from identification.diagnosis.engine import HELD_ALWAYS
    from identification.diagnosis.fit import fit

    ws = build_windows([loaded_log()], 40, 20)
    ws.direction_rule = "motion"
    nominal = np.c_[np.tile([9.0, 9.0, 21.0, 21.0], (2, 1)), np.zeros((2, N_NOM - 4))]
    refit = fit(ws, nominal, None, 5, held=HELD_ALWAYS)  # the refit bends a and b (and the null) to mimic the load
    found = fit(ws, nominal, CANDIDATES["load_bias"], 10, held=HELD_ALWAYS, also_from=(refit.theta,))
    assert found.theta[0, N_NOM] == pytest.approx(-3.1, rel=0.1)
    assert found.rms[0] < 0.1 * refit.rms[0]
