"""Sliding mode law of Eq. (24): switching rules, direction gain sets with hysteresis, boundary layer."""
import numpy as np
import pytest

from controller.laws import Proportional, SlidingMode, direction_with_hysteresis
from rig.config import parse_config

ONE = "[[controller.smc.cylinder]]\nc_per_s = 20.0\nm1_v = -0.01\nm2_v_per_m = -2.0\n" \
      "expansion = { alpha = [-25.0, 17.0], beta = [-1.5, 3.0], gamma = [-0.2, 0.2] }\n" \
      "retraction = { alpha = [-40.0, 30.0], beta = [-1.0, 4.0], gamma = [-0.3, 0.3] }\n"


def law(extra=""):
    return SlidingMode(parse_config("[controller.smc]\n" + extra + ONE * 6))


def test_switching_rules_of_eq24():
    smc = law()
    z = np.zeros(6)
    # e > 0, e' = 0 -> s = c e > 0: s e > 0 -> alpha_1; s l_d' > 0 -> beta_1; s l_d'' > 0 -> gamma_1; psi_f = M1 + M2|e|
    e, ld, ldd = 0.002, 0.05, 1.0
    u, s, direction = smc.compute(z + e, z + ld, z, z + ld, z + ldd)
    assert s == pytest.approx(np.full(6, 20 * e + 0.0))
    assert direction.tolist() == [1.0] * 6
    expected = -25 * e + (-0.01 - 2 * e) + (-1.5) * ld + (-0.2) * ldd
    np.testing.assert_allclose(u, expected)
    # e > 0 but approaching fast (s < 0): alpha_2, beta_2 (s l_d' < 0), gamma_2, psi_f = -(M1 + M2|e|)
    u, s, _ = smc.compute(z + e, z + ld - 0.1, z, z + ld, z + ldd)
    assert np.all(s < 0)
    np.testing.assert_allclose(u, 17 * e + (0.01 + 2 * e) + 3.0 * ld + 0.2 * ldd)


def test_retraction_gain_set_follows_desired_velocity():
    smc = law()
    z = np.zeros(6)
    u, s, direction = smc.compute(z + 0.002, z - 0.05, z, z - 0.05, z)
    assert direction.tolist() == [-1.0] * 6
    # s = e' + c e = 0 + 0.04 > 0: alpha_1 of the retraction set; s l_d' < 0 -> beta_2 of the retraction set
    np.testing.assert_allclose(u, -40 * 0.002 + (-0.01 - 2 * 0.002) + 4.0 * -0.05)


def test_direction_keeps_previous_set_inside_hysteresis_band():
    prev = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    v = np.array([0.001, 0.001, -0.001, 0.01, -0.01, 0.0])
    assert direction_with_hysteresis(prev, v, 0.002).tolist() == [1, -1, 1, 1, -1, -1]


def test_boundary_layer_makes_switching_term_continuous():
    smc = law("boundary_layer_m_per_s = 0.1\n")
    z = np.zeros(6)
    e = 1e-4
    u_small, s, _ = smc.compute(z + e, z, z, z, z)
    # |s| = c e = 0.002 < phi: sat(s / phi) = 0.02 replaces sign(s) in every switching term
    k = 20 * e / 0.1
    np.testing.assert_allclose(u_small, 0.5 * (-25 + 17) * e + 0.5 * (-25 - 17) * e * k + (-0.01 - 2 * e) * k)
    u_out, _, _ = smc.compute(z + 0.01, z, z, z, z)  # outside the layer: Eq. (24) exactly
    np.testing.assert_allclose(u_out, -25 * 0.01 + (-0.01 - 2 * 0.01))


def test_p_law_is_eq19():
    p = Proportional(parse_config(""))
    u, _, _ = p.compute(np.full(6, 0.15), np.zeros(6), np.full(6, 0.16), np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(u, 25.0 * 0.01)
