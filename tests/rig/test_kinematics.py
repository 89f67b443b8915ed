"""Kinematics: rotation definition, IK/FK round trip over the workspace, Jacobian and leg motion vs finite differences."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rig.config import parse_config
from rig import kinematics as kin

GEOM = kin.Geometry.from_config(parse_config(""))


def rx(a):
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def ry(b):
    return np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])


def rz(g):
    return np.array([[np.cos(g), -np.sin(g), 0], [np.sin(g), np.cos(g), 0], [0, 0, 1]])


angles = st.floats(-0.25, 0.25)
offsets = st.floats(-0.05, 0.05)


@given(angles, angles, angles)
def test_rotation_is_rx_ry_rz(a, b, g):
    R = kin.rotation(a, b, g)
    np.testing.assert_allclose(R, rx(a) @ ry(b) @ rz(g), atol=1e-12)
    assert R[0, 2] == pytest.approx(np.sin(b))  # the paper prints cos(beta) here


def test_home_puts_every_leg_at_mid_stroke():
    np.testing.assert_allclose(kin.inverse(GEOM, np.zeros(6)), 1.25, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(offsets, offsets, offsets, st.floats(-0.12, 0.12), st.floats(-0.12, 0.12), st.floats(-0.2, 0.2))
def test_ik_fk_round_trip(u, v, w, a, b, g):
    pose = np.array([u, v, w, a, b, g])
    lengths = kin.inverse(GEOM, pose)
    result = kin.forward(GEOM, lengths)
    assert result.residual_m < 1e-9
    np.testing.assert_allclose(result.pose, pose, atol=1e-8)


def test_ik_is_vectorised():
    poses = np.random.default_rng(0).uniform(-0.05, 0.05, size=(7, 6))
    batch = kin.inverse(GEOM, poses)
    assert batch.shape == (7, 6)
    np.testing.assert_allclose(batch[3], kin.inverse(GEOM, poses[3]))


@settings(max_examples=50, deadline=None)
@given(offsets, offsets, offsets, angles, angles, angles)
def test_jacobian_matches_finite_differences(u, v, w, a, b, g):
    pose = np.array([u, v, w, a, b, g])
    J = kin.jacobian(GEOM, pose)
    h = 1e-6
    numeric = np.stack([(kin.inverse(GEOM, pose + h * e) - kin.inverse(GEOM, pose - h * e)) / (2 * h) for e in np.eye(6)], axis=1)
    np.testing.assert_allclose(J, numeric, atol=1e-7)


def test_leg_velocity_and_acceleration_are_analytic_derivatives():
    t = np.linspace(0, 2, 2001)
    omega = 2 * np.pi * 0.7
    amp = np.array([0.02, -0.01, 0.03, 0.05, -0.04, 0.06])
    pose = amp * np.sin(omega * t)[:, None]
    pose_d = amp * omega * np.cos(omega * t)[:, None]
    pose_dd = -amp * omega**2 * np.sin(omega * t)[:, None]
    length, vel, acc = kin.leg_motion(GEOM, pose, pose_d, pose_dd)
    dt = t[1] - t[0]
    np.testing.assert_allclose(vel[1:-1], (length[2:] - length[:-2]) / (2 * dt), atol=1e-5)
    np.testing.assert_allclose(acc[1:-1], (vel[2:] - vel[:-2]) / (2 * dt), atol=2e-4)
    np.testing.assert_allclose(vel, np.einsum("nij,nj->ni", kin.jacobian(GEOM, pose), pose_d), atol=1e-12)


def test_stroke_violations_name_the_leg():
    lengths = kin.inverse(GEOM, np.array([0, 0, 0.2, 0, 0, 0]))
    violations = kin.check_lengths(GEOM, lengths, margin_m=0.01)
    assert len(violations) == 6 and violations[0].startswith("leg 1:") and "above" in violations[0]
    assert kin.check_lengths(GEOM, kin.inverse(GEOM, np.zeros(6)), 0.01) == []


def test_forward_reports_non_convergence():
    with pytest.raises(kin.KinematicsError, match="did not converge|singular"):
        kin.forward(GEOM, np.full(6, 0.01))
