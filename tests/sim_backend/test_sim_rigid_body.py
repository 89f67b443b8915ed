"""Rigid-body physics of the full plant: energy of a free undamped motion, static leg forces under gravity."""
import numpy as np
import pytest

from rig.config import RigConfig
from rig.kinematics import Geometry, jacobian, rotation
from sim_backend.plant import GRAVITY_M_S2, Plant

OFFSET_COM = {"payload": {"com_height_m": 0.3, "inertia_kg_m2": (45.0, 70.0, 90.0)}}


def free_plant(dt_s: float) -> Plant:
    cfg = RigConfig.model_validate({**OFFSET_COM, "sim": {"dt_s": dt_s}})
    plant = Plant(cfg, hydraulics=False)
    pose = np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.1])
    velocity = np.array([0.05, -0.03, 0.08, 0.6, -0.4, 0.9])  # v_o (m/s) and omega (rad/s), base frame
    plant.set_body_state(pose, velocity)
    return plant


def energy_drift(dt_s: float, seconds: float = 0.5) -> float:
    plant = free_plant(dt_s)
    e0 = plant.energy_j()
    drift = 0.0
    for _ in range(int(round(seconds / 0.01))):
        plant.advance(0.01)
        drift = max(drift, abs(plant.energy_j() - e0))
    return drift


def potential_energy(cfg: RigConfig, geom: Geometry, pose: np.ndarray) -> float:
    R = rotation(pose[3], pose[4], pose[5])
    return cfg.payload.mass_kg * GRAVITY_M_S2 * (pose[2] + geom.home_height_m + R[2, 2] * cfg.payload.com_height_m)


def test_free_motion_conserves_energy_within_integration_error():
    plant = free_plant(0.001)
    geom = Geometry.from_config(plant.cfg)
    total0, pe0 = plant.energy_j(), potential_energy(plant.cfg, geom, plant.pose)
    plant.advance(0.5)
    exchanged = abs(potential_energy(plant.cfg, geom, plant.pose) - pe0)
    assert exchanged > 100.0  # it falls and tumbles: energy moves between potential and kinetic
    assert abs(plant.energy_j() - total0) < 1e-6 * exchanged
    coarse, fine = energy_drift(0.002), energy_drift(0.001)
    # an integration error, not a modelling one: it shrinks like h^4 (RK4), at least 8x for h/2
    assert fine < coarse / 8


def generalized_gravity(cfg: RigConfig, geom: Geometry, pose: np.ndarray) -> np.ndarray:
    """dV/dq of V = m g z_com(q), by central differences (independent of the plant's Newton-Euler code)."""
    m, h = cfg.payload.mass_kg, cfg.payload.com_height_m

    def potential(q):
        R = rotation(q[3], q[4], q[5])
        return m * GRAVITY_M_S2 * (q[2] + geom.home_height_m + R[2, 2] * h)

    grad = np.zeros(6)
    for k in range(6):
        step = np.zeros(6)
        step[k] = 1e-6
        grad[k] = (potential(pose + step) - potential(pose - step)) / 2e-6
    return grad


@pytest.mark.parametrize("stroke", [None, (0.10, 0.20, 0.13, 0.18, 0.16, 0.09)])
def test_static_leg_forces_equal_inverse_jacobian_transpose_of_gravity(stroke):
    cfg = RigConfig.model_validate(OFFSET_COM)
    plant = Plant(cfg)
    plant.reset(stroke)
    geom = Geometry.from_config(cfg)
    J = jacobian(geom, plant.pose)
    expected = np.linalg.solve(J.T, generalized_gravity(cfg, geom, plant.pose))
    np.testing.assert_allclose(plant.static_leg_forces_n(), expected, rtol=1e-6, atol=1e-3)
    assert np.all(expected > 100)  # the legs carry the weight


def test_reset_is_static_equilibrium_under_gravity():
    cfg = RigConfig.model_validate(OFFSET_COM)
    plant = Plant(cfg)
    stroke = np.array([0.10, 0.20, 0.13, 0.18, 0.16, 0.09])
    plant.reset(stroke)
    np.testing.assert_allclose(plant.true_stroke_m(), stroke, atol=1e-9)
    plant.advance(1.0)  # holding inputs, no command change
    np.testing.assert_allclose(plant.true_stroke_m(), stroke, atol=1e-6)
    # without the holding input the same plant moves: the equilibrium is not trivial
    plant.reset(stroke)
    plant.set_valve_volts(np.zeros(6))
    plant.advance(0.2)
    assert np.max(np.abs(plant.true_stroke_m() - stroke)) > 1e-4


def test_full_valve_against_the_end_stops_and_random_drive_stay_finite():
    from sim_backend.effects import NAMES

    plant = Plant(RigConfig.model_validate({"sim": {"effects": {n: {"cylinders": [1, 2, 3, 4, 5, 6]} for n in NAMES}}}))
    stroke = plant.geom.stroke_m
    for volts in (10.0, -10.0):
        plant.set_valve_volts(np.full(6, volts))
        plant.advance(0.6)
        s = plant.true_stroke_m()
        assert np.all(np.isfinite(s)) and np.all(s > -0.005) and np.all(s < stroke + 0.005)
        assert np.all(np.abs(s - (stroke if volts > 0 else 0.0)) < 0.005)  # resting on the stop
    rng = np.random.default_rng(2)
    for _ in range(100):
        plant.set_dac_counts(rng.integers(0, 4096, 6))
        plant.advance(0.01)
        assert np.all(np.isfinite(plant.y)) and np.all(np.abs(plant.stroke_speed_m_per_s()) < 10.0)


POSES = [np.zeros(6), np.array([0.01, -0.02, 0.03, 0.05, -0.04, 0.1]), np.array([-0.03, 0.02, -0.04, -0.06, 0.03, -0.2])]


@pytest.mark.parametrize("pose", POSES)
def test_diagnosis_coupling_and_kernel_share_one_rigid_body(pose):
    """The leg-space mass matrix and static leg forces of rig.rigid_body (the diagnosis' coupling) are the kernel's."""
    from identification.diagnosis.coupling import leg_space_mass
    from rig import rigid_body
    from sim_backend import kernel as K

    cfg = RigConfig.model_validate(OFFSET_COM)
    plant = Plant(cfg)
    geom = Geometry.from_config(cfg)
    R, n, r, _, _, _ = K.legs(pose, np.zeros(6), plant.gp, plant.base, plant.top)
    M, _, _ = K.body_matrices(R, np.zeros(6), plant.gp)
    A_inv = np.linalg.inv(K.wrench_matrix(n, r))
    kernel_leg_mass = A_inv.T @ M @ A_inv + np.diag(plant.cp[K.M_A])
    rig_leg_mass = rigid_body.leg_space_mass(geom, cfg.payload, cfg.sim.hydraulics.rod_mass_kg, pose)
    np.testing.assert_allclose(rig_leg_mass, kernel_leg_mass, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rigid_body.static_leg_forces(geom, cfg.payload, pose),
                               K.static_leg_forces(pose, plant.gp, plant.base, plant.top), rtol=1e-9, atol=1e-9)
    if not pose.any():
        np.testing.assert_allclose(leg_space_mass(cfg), kernel_leg_mass, rtol=1e-9, atol=1e-9)
