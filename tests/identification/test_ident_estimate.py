"""Estimates of a known direction-dependent model: the default OE within tolerance, paper/SCM of the paper's order."""
import numpy as np
import pytest

from identification.estimate import EstimateError, identify_arrays, identify_record
from identification.signals import SignalSpec, identify_reference
from identification.synthetic import simulate_nominal_rig
from rig.cylinder import eq21, simulate_p_loop as simulate_p_loop_fast

KP = 25.0
SPEC = SignalSpec(length_samples=2048, sweep_samples=1536)
EXPANSION, RETRACTION = (16.5, 0.65), (14.0, 0.72)  # Table 1 model 3


@pytest.fixture(scope="module")
def record():
    ref = identify_reference(SPEC, np.full(6, 0.15), 0.15, (1,), 2, 1.0, 0.05).stroke_m[:, :1]
    pos, u = simulate_nominal_rig(ref, EXPANSION, RETRACTION, KP, noise_m=5e-5, seed=3)
    t = np.arange(len(ref)) / SPEC.rate_hz
    return t, ref[:, 0], pos[:, 0], u[:, 0]


def test_oe_recovers_both_directions(record):
    est = identify_arrays(*record, kp=KP, command_delay_ticks=1, method="oe")
    for got, (wn, zeta) in ((est.expansion, EXPANSION), (est.retraction, RETRACTION)):
        assert abs(got.wn - wn) / wn < 0.005
        assert abs(got.zeta - zeta) / zeta < 0.01
        # stated uncertainty is honest: the error is within a few standard deviations (or 0.1 %)
        assert abs(got.wn - wn) < max(5 * got.wn_std, 1e-3 * wn)
        assert 0 < got.wn_std < 0.05 and 0 < got.zeta_std < 0.005
    assert est.fit_rms_m < 1e-4  # noise (50 um) + ADC quantisation, nothing more


def test_paper_method_separates_the_directions_and_plain_scm_does_not(record):
    paper = identify_arrays(*record, kp=KP, command_delay_ticks=1, method="paper")
    scm = identify_arrays(*record, kp=KP, command_delay_ticks=1, method="scm")
    assert paper.expansion.wn > paper.retraction.wn
    assert scm.expansion == scm.retraction
    for est in (paper, scm):  # biased (ignores sampling and delay) but in the right region
        assert 0.75 < est.expansion.wn / EXPANSION[0] < 1.1
        assert 0.6 < est.retraction.zeta / RETRACTION[1] < 1.1
        assert est.expansion.wn_std is None
    # the OE model reproduces the record far better than the paper's
    oe = identify_arrays(*record, kp=KP, command_delay_ticks=1)
    assert oe.fit_rms_m < 0.2 * paper.fit_rms_m


def test_several_cylinders_at_once_match_one_at_a_time(record):
    t, ref, pos, u = record
    both = identify_record(t, np.column_stack([ref, ref]), np.column_stack([pos, pos]), np.column_stack([u, u]), KP, 1, "oe", [2, 5])
    one = identify_arrays(t, ref, pos, u, KP, 1)
    assert [e.cylinder for e in both] == [2, 5]
    assert both[1].expansion.wn == pytest.approx(one.expansion.wn, rel=1e-9)


def test_batched_loop_rows_are_independent():
    rng = np.random.default_rng(1)
    ref = 0.15 + 0.01 * np.sin(np.arange(1500) * 0.05) + 0.002 * rng.standard_normal(1500)
    params = np.array([[15.0, 0.6, 13.0, 0.7, 0.0, 0.0], [16.0, 0.65, 12.0, 0.8, 0.5, 0.5], [14.0, 0.6, 14.0, 0.6, 0.4, -0.3]])
    y0 = np.full(3, 0.149)
    batch = simulate_p_loop_fast(ref, params, KP, 0.01, 1, y0)
    for row, p in zip(batch, params):
        assert np.array_equal(row, simulate_p_loop_fast(ref, p, KP, 0.01, 1, y0[:1])[0])


def test_loop_model_is_the_sampled_closed_loop_of_eq19():
    """Same parameters both ways: the loop model equals the ZOH discretisation of l'' = a u - b l' with u delayed one tick."""
    from scipy import signal

    wn, zeta, dt = 15.0, 0.6, 0.01
    a, b = wn**2 / KP, 2 * zeta * wn
    plant = signal.cont2discrete(([a], [1.0, b, 0.0]), dt, method="zoh")
    num, den = np.ravel(plant[0]), plant[1]
    n = 600
    ref = 0.15 + 0.01 * (np.arange(n) >= 50)
    y = np.full(n, 0.15)
    u = np.zeros(n)
    for k in range(n):  # difference equation of the plant driven by u[k-1]
        if k >= 2:
            y[k] = -den[1] * y[k - 1] - den[2] * y[k - 2] + num[1] * u[k - 2] + num[2] * u[k - 3] if k >= 3 else y[k - 1]
        u[k] = KP * (ref[k] - y[k])
    model = simulate_p_loop_fast(ref, [[wn, zeta, wn, zeta, 0.0, 0.0]], KP, dt, 1, [0.15])[0]
    assert np.max(np.abs(model[5:] - y[5:])) < 2e-4 * 0.01 + 1e-9


def test_eq21_reproduces_table3():
    mass, damping = eq21(15.4, 0.7, 25.0, 878.8)
    assert mass == pytest.approx(92.6, abs=0.1) and damping == pytest.approx(1997.2, abs=1.0)
    mass, damping = eq21(13.2, 0.8, 25.0, 630.3)
    assert mass == pytest.approx(90.4, abs=0.1) and damping == pytest.approx(1909.9, abs=1.0)


def test_bad_arrays_are_user_errors(record):
    t, ref, pos, u = record
    bad = pos.copy()
    bad[100] = np.nan
    with pytest.raises(EstimateError, match="NaN"):
        identify_arrays(t, ref, bad, u, KP)
    with pytest.raises(EstimateError, match="method"):
        identify_arrays(t, ref, pos, u, KP, method="magic")
    with pytest.raises(EstimateError, match="same length"):
        identify_arrays(t, ref[:-1], pos, u, KP)


def test_rows_of_skipped_ticks_are_handled(record):
    """A real-time run that skipped ticks logs fewer rows; the command of a row is then held longer."""
    t, ref, pos, u = record
    rng = np.random.default_rng(4)
    keep = np.ones(len(t), bool)
    keep[rng.choice(np.arange(100, len(t) - 100), 40, replace=False)] = False
    rows = np.flatnonzero(keep)
    steps = np.append(np.diff(t[rows]), 0.01)
    truth = [16.5, 0.65, 14.0, 0.72, 0.0, 0.0]
    model = simulate_p_loop_fast(ref[rows], [truth], KP, steps, 1, [ref[0]])[0]
    measured = model + 3e-5 * rng.standard_normal(len(rows))
    est = identify_arrays(t[rows], ref[rows], measured, None, KP, 1, period_samples=2048)
    assert est.expansion.wn == pytest.approx(16.5, rel=2e-3) and est.retraction.zeta == pytest.approx(0.72, rel=5e-3)
    with pytest.raises(EstimateError, match="tick grid"):
        identify_arrays(np.sort(rng.uniform(0, 40, len(t))), ref, pos, u, KP)


def test_coulomb_friction_lands_in_the_direction_biases():
    """Friction opposing the motion (rod sticking at rest) is the per-direction constant of Eq. 16: wn, zeta stay right."""
    ref = identify_reference(SPEC, np.full(6, 0.15), 0.15, (1,), 2, 1.0, 0.05).stroke_m[:, :1]
    pos, u = simulate_nominal_rig(ref, EXPANSION, RETRACTION, KP, noise_m=5e-5, seed=8, coulomb_m_per_s2=0.7)
    est = identify_arrays(np.arange(len(ref)) / SPEC.rate_hz, ref[:, 0], pos[:, 0], u[:, 0], KP)
    assert est.expansion.wn == pytest.approx(EXPANSION[0], rel=0.005) and est.retraction.wn == pytest.approx(RETRACTION[0], rel=0.005)
    assert est.expansion.zeta == pytest.approx(EXPANSION[1], rel=0.01) and est.retraction.zeta == pytest.approx(RETRACTION[1], rel=0.01)
    g_e, g_r = est.bias_m_per_s2
    assert g_e == pytest.approx(0.7, abs=0.05) and g_r == pytest.approx(-0.7, abs=0.05)
