"""The full simulated plant: 6-DOF platform + six servo-valve single-rod cylinders + effects + LVDT/ADC + DAC.

    plant = Plant(cfg, seed=1)
    plant.set_dac_counts(counts)   # (6,) valve DAC counts, held (zero-order hold)
    plant.advance(0.01)            # integrate with the inputs held
    plant.adc_counts()             # (6,) LVDT ADC counts at plant.t_s

Physics and parameters: docs/sim.md. The integrator is sim_backend.kernel (numba, RK4).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import structlog

from hal.backend import N_BOARDS, DioIn
from rig.calibration import Calibration
from rig.config import RigConfig
from rig.kinematics import Geometry, forward
from rig.rigid_body import GRAVITY_M_S2
from sim_backend import kernel as K
from sim_backend.convert import FastIO
from sim_backend.effects import complete_rows
from sim_backend.effects import hooks as H
from sim_backend.params import fill_effect_rows

log = structlog.get_logger("sim_backend.plant")
UNANNOUNCED_COMPILE_S = 2.0  # a warm-up from numba's cache takes tens of ms; longer means it compiled
STEP_STABILITY = 1.0  # largest omega * h of the RK4 sub-step (well inside RK4's oscillatory limit 2.8)


def derived_hydraulics(hyd) -> dict:
    """K*Ksv (N/V) and hydraulic damping C (N s/m) per direction (Eqs. 10-15), null pressures and force limits."""
    ksv = hyd.torque_motor_gain_m_per_ma * hyd.servo_amp_gain_ma_per_v
    a1, a2, r0, ki = hyd.area_a1_m2, hyd.area_a2_m2, hyd.resistance_r0, hyd.flow_gain
    out = {"ksv_m_per_v": ksv}
    for name, k1, k2 in (("expansion", hyd.flow_coeff_expansion, hyd.pressure_coeff_expansion),
                         ("retraction", hyd.flow_coeff_retraction, hyd.pressure_coeff_retraction)):
        out[f"k_ksv_{name}_n_per_v"] = (k1**2 * a1 + k2**2 * a2) * r0 * ki * ksv
        out[f"c_{name}_n_s_per_m"] = (k1 * a1**2 + k2 * a2**2) * r0
    return out


def null_point(hyd, null_force_n: np.ndarray) -> dict:
    """Chamber pressures at the valve null holding `null_force_n`, pressure-deviation ranges and force limits."""
    ps, pt, a1, a2 = hyd.supply_pressure_pa, hyd.tank_pressure_pa, hyd.area_a1_m2, hyd.area_a2_m2
    p2n = np.full(6, 0.5 * (ps + pt))
    p1n = (null_force_n + p2n * a2) / a1
    return {"p1_null_pa": p1n, "p2_null_pa": p2n, "p1_range": (pt - p1n, ps - p1n), "p2_range": (pt - p2n, ps - p2n),
            "force_max_expansion_n": (ps - p1n) * a1 - (pt - p2n) * a2,
            "force_max_retraction_n": (ps - p2n) * a2 - (pt - p1n) * a1}


class Plant:
    """Full plant with the Plant interface (see module docstring); deterministic for a seed."""

    def __init__(self, cfg: RigConfig, seed: int | None = None, hydraulics: bool = True):
        self.cfg = cfg
        self.cal = Calibration(cfg.cylinders)
        self.io = FastIO(self.cal, cfg.cylinders.valve_limit_v)
        self.geom = Geometry.from_config(cfg)
        self.seed = cfg.sim.seed if seed is None else seed
        self.hydraulics = derived_hydraulics(cfg.sim.hydraulics)
        self.cp, self.gp = self._parameters(hydraulics)
        self.base = np.ascontiguousarray(self.geom.base_joints, float)
        self.top = np.ascontiguousarray(self.geom.top_joints, float)
        self.substeps, self.h = self._substep()
        self.board_cylinders = [tuple(c - 1 for c in b.cylinders) for b in cfg.boards.board]
        self.estop = False
        self.reset()

    # ---- configuration -------------------------------------------------------------------
    def _parameters(self, hydraulics_on: bool) -> tuple[np.ndarray, np.ndarray]:
        cfg, hyd, eff, d = self.cfg, self.cfg.sim.hydraulics, self.cfg.sim.effects, self.hydraulics
        cp = np.zeros((K.NPARAM, 6))
        cp[K.K_E], cp[K.K_R] = d["k_ksv_expansion_n_per_v"], d["k_ksv_retraction_n_per_v"]
        cp[K.C_E], cp[K.C_R] = d["c_expansion_n_s_per_m"], d["c_retraction_n_s_per_m"]
        cp[K.CA_E], cp[K.CA_R] = hyd.rod_damping_expansion_n_s_per_m, hyd.rod_damping_retraction_n_s_per_m
        cp[K.M_A] = hyd.rod_mass_kg
        fill_effect_rows(cp, eff)
        complete_rows(cp)
        gp = np.zeros(K.NGLOBAL)
        pay = cfg.payload
        gp[K.G_MASS], (gp[K.G_IX], gp[K.G_IY], gp[K.G_IZ]) = pay.mass_kg, pay.inertia_kg_m2
        gp[K.G_COM], gp[K.G_GRAV], gp[K.G_HOME] = pay.com_height_m, GRAVITY_M_S2, self.geom.home_height_m
        gp[K.G_LMIN], gp[K.G_LMAX] = self.geom.min_length_m, self.geom.max_length_m
        gp[K.G_KSV], gp[K.G_A1], gp[K.G_A2] = d["ksv_m_per_v"], hyd.area_a1_m2, hyd.area_a2_m2
        gp[K.G_K1E], gp[K.G_K2E] = hyd.flow_coeff_expansion, hyd.pressure_coeff_expansion
        gp[K.G_K1R], gp[K.G_K2R] = hyd.flow_coeff_retraction, hyd.pressure_coeff_retraction
        gp[K.G_KI], gp[K.G_R0], gp[K.G_HYST] = hyd.flow_gain, hyd.resistance_r0, hyd.direction_hysteresis_m_per_s
        gp[K.G_KSTOP], gp[K.G_CSTOP] = hyd.end_stop_stiffness_n_per_m, hyd.end_stop_damping_n_s_per_m
        gp[K.G_HYD_ON] = 1.0 if hydraulics_on else 0.0
        gp[K.G_MOTION_RULE] = 1.0 if hyd.direction_rule == "motion" else 0.0
        # The valve null is linearised about the loaded operating point: at null the chamber pressures
        # hold the platform's weight at home (see docs/sim.md); pose-dependent changes remain.
        if hydraulics_on:
            cp[K.F_NULL] = K.static_leg_forces(np.zeros(6), gp, self.geom.base_joints.astype(float), self.geom.top_joints.astype(float))
        null = null_point(hyd, cp[K.F_NULL])
        self.null = null
        cp[K.F_MAX_E], cp[K.F_MAX_R] = null["force_max_expansion_n"], null["force_max_retraction_n"]
        cp[K.P1_LO], cp[K.P1_HI] = null["p1_range"]
        cp[K.P2_LO], cp[K.P2_HI] = null["p2_range"]
        self.delay_s = np.array([H.input_delay_s(cp, i) for i in range(6)], float)
        return cp, gp

    def _substep(self) -> tuple[int, float]:
        """Sub-steps per configured dt so the fastest mode (the end stop's, an effect's) stays resolved by RK4."""
        dt = self.cfg.sim.dt_s
        light_kg = 50.0  # lower bound of the leg-space mass seen by one rod
        hyd = self.cfg.sim.hydraulics
        omegas = [math.sqrt(hyd.end_stop_stiffness_n_per_m / light_kg)]
        omegas += [H.fastest_mode(self.cp, i) for i in range(6)]
        n = max(1, math.ceil(dt * max(omegas) / STEP_STABILITY))
        return n, dt / n

    # ---- state -----------------------------------------------------------------------------
    def reset(self, stroke_m=None) -> None:
        """At rest at the given stroke positions (default mid-stroke), in static equilibrium under gravity."""
        stroke = np.full(6, 0.5 * self.geom.stroke_m) if stroke_m is None else np.asarray(stroke_m, float).reshape(6)
        pose = forward(self.geom, self.geom.min_length_m + stroke).pose
        self.rng = np.random.default_rng(self.seed)
        self.t = 0.0
        self.y = np.zeros(K.NSTATE)
        self.y[0:6] = pose
        self.direction = np.ones(6)
        self.slip_sign = np.ones(6)
        self.stuck = np.array([H.starts_stuck(self.cp, i) for i in range(6)], np.int64)
        self.sensor = stroke.copy()
        hold = self.holding_volts()
        self.y[12:18] = hold
        self._set_equilibrium_pressures(hold)
        self.direction = np.where(hold >= 0, 1.0, -1.0)
        self.u = hold.copy()
        self.dac = self.cal.volts_to_counts(hold)
        self.delay_steps = self.delay_s / self.h
        self.hist, self.head = H.input_history(self.delay_steps, hold)
        self._sample_t = None
        self._sample = None

    def static_leg_forces_n(self) -> np.ndarray:
        """Leg forces (6,) that hold the platform at rest at its current pose under gravity."""
        return K.static_leg_forces(self.y[0:6].copy(), self.gp, self.base, self.top)

    def holding_volts(self) -> np.ndarray:
        """Valve inputs (V) that hold the platform at rest at the current pose (stick-slip holding forces aside).

        The valve's force makes up the static leg force less the extra leg forces at rest (leg_force hook);
        the spool opening giving it is inverted through the spool_opening hook (its effects in reverse order).
        """
        force = self.static_leg_forces_n() - K.rest_leg_forces(self.cp) - self.cp[K.F_NULL]
        gain = np.where(force >= 0, self.cp[K.K_E], self.cp[K.K_R])
        opening = force / gain
        return np.array([H.hold_input(opening[i], self.cp, i) for i in range(6)], float)

    def _set_equilibrium_pressures(self, hold: np.ndarray) -> None:
        g, cp = self.gp, self.cp
        for i in range(6):
            xe = K.effective_spool(float(hold[i]), cp, i)
            expanding = xe >= 0
            k1 = g[K.G_K1E] if expanding else g[K.G_K1R]
            k2 = g[K.G_K2E] if expanding else g[K.G_K2R]
            x_sv = g[K.G_KSV] * xe
            self.y[24 + i] = k1**2 * g[K.G_R0] * g[K.G_KI] * x_sv
            self.y[30 + i] = -(k2**2) * g[K.G_R0] * g[K.G_KI] * x_sv

    @property
    def t_s(self) -> float:
        return self.t

    @property
    def pose(self) -> np.ndarray:
        return self.y[0:6].copy()

    def true_stroke_m(self) -> np.ndarray:
        return K.leg_state(self.y, self.gp, self.base, self.top)[0]

    def stroke_speed_m_per_s(self) -> np.ndarray:
        return K.leg_state(self.y, self.gp, self.base, self.top)[1]

    def spool_v(self) -> np.ndarray:
        """Spool positions in volt equivalents (the spool_dynamics hook's state, else the valve input itself)."""
        return np.array([H.spool_position(self.y, self.u, self.cp, i) for i in range(6)], float)

    def pressures_pa(self) -> tuple[np.ndarray, np.ndarray]:
        """Chamber pressure deviations from the null point, P1 and P2 (the chamber hook's states)."""
        return self.y[24:30].copy(), self.y[30:36].copy()

    def energy_j(self) -> float:
        return float(K.mechanical_energy(self.y, self.cp, self.gp, self.base, self.top))

    def set_body_state(self, pose, body_velocity) -> None:
        """Put the body at a pose (from home) with velocity (v_o, omega) in the base frame (for tests)."""
        self.y[0:6] = pose
        self.y[6:12] = body_velocity
        self.stuck[:] = 0

    def warm_up(self) -> None:
        """Load the compiled kernels now (tens of ms from numba's cache), leaving the state unchanged.

        Without a cache (the first run, or after kernel.py changed) numba compiles for some seconds: said before and after.
        """
        compiling = not kernel_cached()
        if compiling:
            log.info("compiling the sim kernel (first run only, cached afterwards) ...")
        start = time.perf_counter()
        K.advance(self.y, self.direction, self.slip_sign, self.stuck, self.sensor, self.u, 0, self.h,
                  self.hist, self.head, self.delay_steps, self.cp, self.gp, self.base, self.top)
        self.io.warm_up()
        self.true_stroke_m()
        seconds = time.perf_counter() - start
        if compiling:
            log.info(f"compiled in {seconds:.1f} s", seconds=round(seconds, 2))
        elif seconds > UNANNOUNCED_COMPILE_S:  # an index was there but did not match (an effect or the kernel changed)
            log.info(f"compiled the sim kernel in {seconds:.1f} s (numba's cache did not match this code; cached now)",
                     seconds=round(seconds, 2))

    # ---- inputs and sensors ----------------------------------------------------------------
    def set_dac_counts(self, counts) -> None:
        self.dac = counts
        self.u = np.empty(6)
        self.io.volts(counts, self.u)

    def set_valve_volts(self, volts) -> None:
        """Valve inputs in volts without DAC quantisation (model studies)."""
        limit = self.cfg.cylinders.valve_limit_v
        self.u = np.clip(np.asarray(volts, float).reshape(6), -limit, limit)

    def advance(self, seconds: float) -> None:
        """Integrate `seconds` with the inputs held, in RK4 steps of h (a remainder uses one shorter step)."""
        n = int(math.floor(seconds / self.h + 1e-9))
        if n > 0:
            K.advance(self.y, self.direction, self.slip_sign, self.stuck, self.sensor, self.u, n, self.h,
                      self.hist, self.head, self.delay_steps, self.cp, self.gp, self.base, self.top)
        rest = seconds - n * self.h
        if rest > 1e-12:  # the input history counts it as a whole step
            K.advance(self.y, self.direction, self.slip_sign, self.stuck, self.sensor, self.u, 1, rest,
                      self.hist, self.head, self.delay_steps, self.cp, self.gp, self.base, self.top)
        self.t += seconds

    def measured_stroke_m(self) -> np.ndarray:
        """What the LVDT reports now (the sensor hook's reading + noise), before the ADC; one draw per instant."""
        if self._sample_t != self.t:
            noise = self.cfg.sim.sensor.noise_std_m
            self._sample = self.sensor + self.rng.normal(0.0, noise, 6) if noise > 0 else self.sensor.copy()
            self._sample_t = self.t
        return self._sample

    def adc_counts(self) -> np.ndarray:
        return self.io.counts(self.measured_stroke_m())

    def dio_in(self) -> np.ndarray:
        stroke = self.true_stroke_m()
        return board_inputs((stroke <= 0.0) | (stroke >= self.geom.stroke_m), self.board_cylinders, self.estop)


def kernel_index_path() -> Path | None:
    """numba's cache index for the sim kernel's entry point (sim_backend/__pycache__/kernel.advance-*.nbi)."""
    try:
        return Path(K.advance._cache._cache_file._index_path)  # where numba itself will look
    except AttributeError:  # another numba version's internals: the in-tree cache's usual place
        found = sorted((Path(K.__file__).parent / "__pycache__").glob("kernel.*advance-*.nbi"))
        return found[0] if found else None


def kernel_cached(index: Path | None = None, source: Path | None = None) -> bool:
    """True when numba's cache index for the kernel exists and is not older than kernel.py (else the first call compiles)."""
    index = index if index is not None else kernel_index_path()
    source = source if source is not None else Path(K.__file__)
    try:
        return index is not None and index.stat().st_mtime >= source.stat().st_mtime
    except OSError:
        return False


def board_inputs(at_end: np.ndarray, board_cylinders, estop: bool) -> np.ndarray:
    """DIO inputs per board: valve power ok, the limit switch of a cylinder at an end stop, the e-stop."""
    ends = at_end.tolist()  # plain bools: the emulator asks once per integration step, numpy scalars cost more
    common = int(DioIn.VALVE_POWER_OK) | (int(DioIn.ESTOP) if estop else 0)
    limit = int(DioIn.LIMIT_SWITCH)
    return np.array([common | (limit if any(ends[c] for c in cylinders) else 0)
                     for cylinders in board_cylinders[:N_BOARDS]], dtype=np.uint8)
