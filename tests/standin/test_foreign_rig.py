"""The rig stand-in itself: its timing conventions, its hold at rest, its independent legs' Table 3 loop and its
rigid platform's energy."""
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import foreign_rig as fr  # noqa: E402


def step_reference(seconds=3.0, leg=0, size_m=0.01):
    ref = np.full((int(seconds * fr.RATE_HZ), 6), fr.MID_M)
    ref[50:, leg] += size_m
    return ref


@pytest.mark.parametrize("coupled", [False, True])
def test_convention_one_is_convention_zero_one_tick_later(coupled):
    ref = step_reference()
    late = fr.StandIn(convention=1, coupled=coupled, noise_m=0.0).run(ref)
    delayed = fr.Effects(transport_delay_s=np.full(6, 1.0 / fr.RATE_HZ))
    same = fr.StandIn(convention=0, coupled=coupled, noise_m=0.0, effects=delayed).run(ref)
    now = fr.StandIn(convention=0, coupled=coupled, noise_m=0.0).run(ref)
    np.testing.assert_allclose(late["pos"], same["pos"], atol=1e-12)
    assert np.abs(late["pos"] - now["pos"]).max() > 1e-4  # the convention is visible in the data


@pytest.mark.parametrize("coupled", [False, True])
def test_a_rig_at_rest_stays_at_mid_stroke(coupled):
    out = fr.StandIn(coupled=coupled, noise_m=0.0).run(np.full((300, 6), fr.MID_M))
    assert np.abs(out["pos"] - fr.MID_M).max() < 1e-4 and np.abs(out["u"]).max() < 5e-3


def test_independent_legs_follow_the_table3_loop():
    """Small steps up under P control: the continuous second-order loop of Table 3 (convention 0, 0.5 ms Euler)."""
    out = fr.StandIn(convention=0, noise_m=0.0, adc_bits=24).run(step_reference(size_m=0.002))
    wn, zeta, _ = fr.TABLE3[0][0]
    t = np.arange(len(out["t"]) - 50) / fr.RATE_HZ
    wd = wn * np.sqrt(1 - zeta ** 2)
    expected = fr.MID_M + 0.002 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t)))
    # the sampled P loop (zero-order hold of u) lags the continuous one a little
    assert np.abs(out["pos"][50:, 0] - expected).max() < 0.15 * 0.002


def platform_energy(state, platform):
    """Kinetic energy of the body and the rods plus the body's potential energy, J."""
    base, top = platform.joints()
    mass, com, inertia = platform.body()
    q, qd = state[:6], state[6:12]
    _, jac, r = fr._legs(q, base, top, platform.height_m)
    euler = fr._euler_rates(q)
    nu = euler @ qd
    body = fr._body_mass(mass, r @ com, r @ inertia @ r.T)
    rods = jac @ euler @ qd
    return 0.5 * nu @ body @ nu + 0.5 * platform.leg_mass_kg * rods @ rods + mass * fr.G * (q[2] + (r @ com)[2])


def test_the_free_platform_keeps_its_energy():
    """No leg forces: the body and its rods tumble and fall under gravity alone, and their energy stays (RK4 at
    0.5 ms over 0.3 s). Without the speed terms (omega' = E q'' + E' q', centripetal, gyroscopic, the rods' A' q')
    it drifts by percent."""
    platform = fr.Platform()
    base, top = platform.joints()
    mass, com, inertia = platform.body()
    state = np.zeros(36)
    state[6:12] = (0.05, -0.04, 0.03, 0.6, -0.5, 0.8)  # pose rates: m/s and rad/s
    zeros = np.zeros((6, 2))
    effects = np.zeros((16, 6))
    effects[7] = fr.U_MAX_V
    args = (np.zeros(6), zeros, zeros, np.ones((6, 2)), effects, True, base, top, platform.height_m, mass, com,
            inertia, platform.leg_mass_kg, np.zeros(6), np.ones(6), np.zeros(6, np.bool_))
    start = platform_energy(state, platform)
    dt = 5e-4
    for _ in range(600):
        k1 = fr._derivative(state, *args)
        k2 = fr._derivative(state + 0.5 * dt * k1, *args)
        k3 = fr._derivative(state + 0.5 * dt * k2, *args)
        k4 = fr._derivative(state + dt * k3, *args)
        state = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    kinetic_start = start - mass * fr.G * com[2]  # the start pose is level at q = 0
    assert abs(platform_energy(state, platform) - start) < 1e-4 * kinetic_start
