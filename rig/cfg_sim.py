"""Config schema of the [sim] section: plant physics, sensors, unmodelled effects, faults (owned by sim_backend)."""
from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import BeforeValidator, Field, model_validator

from rig.base import Section

Six = tuple[float, float, float, float, float, float]
NonNeg = Annotated[float, Field(ge=0)]
NonNegSix = tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg]
PerCylinder = Union[float, tuple[float, ...]]  # typing.Union: config_doc names it "Union"


def _per_cylinder(ge: float | None = None, gt: float | None = None, le: float | None = None):
    """One value for all listed cylinders, or a list with one per listed cylinder; the limits apply to each."""

    def check(value):
        items = list(value) if isinstance(value, (list, tuple)) else [value]
        for v in items:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"expected a number or a list of numbers, got {v!r}")
            if ge is not None and v < ge:
                raise ValueError(f"{v} is below the smallest allowed value {ge}")
            if gt is not None and v <= gt:
                raise ValueError(f"{v} must be greater than {gt}")
            if le is not None and v > le:
                raise ValueError(f"{v} is above the largest allowed value {le}")
        return tuple(float(v) for v in items) if isinstance(value, (list, tuple)) else float(value)

    return Annotated[PerCylinder, BeforeValidator(check)]


AnyPC = _per_cylinder()
NonNegPC = _per_cylinder(ge=0)
PositivePC = _per_cylinder(gt=0)
DelayPC = _per_cylinder(ge=0, le=0.5)
PlayPC = _per_cylinder(ge=0, le=0.05)


class HydraulicsSection(Section):
    """Servo-valve and single-rod cylinder of Table 2 and Eqs. (5)-(15); the linearisation resistance R0 is ours."""

    servo_amp_gain_ma_per_v: float = Field(10.0, gt=0, description="k_a, mA/V")
    torque_motor_gain_m_per_ma: float = Field(4.064e-6, gt=0, description="k_t, spool m per mA")
    area_a1_m2: float = Field(0.0013, gt=0, description="piston side area A1, m^2")
    area_a2_m2: float = Field(0.000641, gt=0, description="rod side area A2, m^2")
    flow_coeff_expansion: float = Field(0.8811, gt=0, description="K1e")
    flow_coeff_retraction: float = Field(0.7462, gt=0, description="K1r")
    pressure_coeff_expansion: float = Field(0.4494, gt=0, description="K2e")
    pressure_coeff_retraction: float = Field(0.3806, gt=0, description="K2r")
    flow_gain: float = Field(23.44, gt=0, description="k_i, (m^3/s) per m of spool")
    resistance_r0: float = Field(8.10e8, gt=0, description="R0 of Eqs. (5)-(8), Pa s/m^3; 8.10e8 gives K*Ksv = 878.8 N/V expanding")
    supply_pressure_pa: float = Field(14e6, gt=0, description="supply pressure Ps, Pa")
    tank_pressure_pa: float = Field(0.0, ge=0, description="tank pressure Pt, Pa")
    rod_mass_kg: NonNegSix = Field((31.2, 36.3, 36.9, 31.8, 30.8, 39.9), description="moving mass of each rod + oil column (M_A), kg")
    rod_damping_expansion_n_s_per_m: NonNegSix = Field((667.4, 666.0, 654.5, 650.4, 618.7, 630.4), description="C_A expanding per cylinder, N s/m")
    rod_damping_retraction_n_s_per_m: NonNegSix = Field((775.8, 786.6, 735.1, 724.7, 736.1, 751.3), description="C_A retracting per cylinder, N s/m")
    direction_rule: Literal["spool", "motion"] = Field("spool", description="coefficient set by the spool sign, or by the motion direction while faster than the hysteresis (spool sign when slower)")
    direction_hysteresis_m_per_s: float = Field(0.001, ge=0, description="with the spool exactly at null, a speed beyond this selects the coefficient set by motion direction, m/s")
    end_stop_stiffness_n_per_m: float = Field(1.0e7, gt=0, description="end stop contact stiffness, N/m")
    end_stop_damping_n_s_per_m: float = Field(2.0e4, ge=0, description="end stop contact damping, N s/m")

    @model_validator(mode="after")
    def _supply_above_tank(self):
        if self.supply_pressure_pa <= self.tank_pressure_pa:
            raise ValueError("supply_pressure_pa must exceed tank_pressure_pa")
        return self


class SensorSection(Section):
    """LVDT as the ADC sees it (resolution and range live in [cylinders])."""

    noise_std_m: float = Field(0.0, ge=0, le=0.01, description="white Gaussian LVDT noise, standard deviation, m")


class Effect(Section):
    """An unmodelled effect: on for the listed cylinders (1-based), off when the list is empty.

    Every numeric parameter is either one value for all listed cylinders or a list with one value per
    listed cylinder (same order as `cylinders`).
    """

    cylinders: tuple[int, ...] = Field((), description="cylinders (1-6) this effect acts on; empty = off")

    @model_validator(mode="after")
    def _check_cylinders_and_lists(self):
        for c in self.cylinders:
            if not 1 <= c <= 6:
                raise ValueError(f"cylinders: {c} is not a cylinder number 1-6")
        if len(set(self.cylinders)) != len(self.cylinders):
            raise ValueError(f"cylinders: {list(self.cylinders)} lists a cylinder twice")
        for name in type(self).model_fields:
            value = getattr(self, name)
            if name != "cylinders" and isinstance(value, tuple) and len(value) != len(self.cylinders):
                raise ValueError(f"{name}: {len(value)} values for {len(self.cylinders)} cylinders {list(self.cylinders)}")
        return self

    def per_cylinder(self, name: str) -> dict[int, float]:
        """{cylinder index 0-5: value} of one parameter for the listed cylinders."""
        value = getattr(self, name)
        values = value if isinstance(value, tuple) else (value,) * len(self.cylinders)
        return {c - 1: float(v) for c, v in zip(self.cylinders, values)}


class FrictionEffect(Effect):
    """Seal friction: Coulomb + viscous + Stribeck, with stiction (sticks until the static force is exceeded)."""

    coulomb_n: NonNegPC = Field(150.0, description="kinetic (Coulomb) friction force F_c, N")
    static_n: NonNegPC = Field(250.0, description="breakaway (static) friction force F_s >= F_c, N")
    stribeck_velocity_m_per_s: PositivePC = Field(0.01, description="Stribeck velocity v_s, m/s")
    viscous_n_s_per_m: NonNegPC = Field(0.0, description="extra viscous friction, N s/m")


class DeadbandEffect(Effect):
    """Valve dead-band (spool overlap), asymmetric: no flow while -negative_v < spool < positive_v."""

    positive_v: NonNegPC = Field(0.2, description="overlap on the expanding side, volt equivalent of spool travel, V")
    negative_v: NonNegPC = Field(0.2, description="overlap on the retracting side, V")


class ValveDynamicsEffect(Effect):
    """Second-order servo-valve spool dynamics between the valve voltage and the spool."""

    natural_frequency_rad_s: PositivePC = Field(628.0, description="spool natural frequency, rad/s (100 Hz valve)")
    damping_ratio: PositivePC = Field(0.7, description="spool damping ratio")


class DelayEffect(Effect):
    """Transport delay between the DAC and the valve (fractional ticks allowed)."""

    delay_s: DelayPC = Field(0.005, description="delay, s")


class CompressibilityEffect(Effect):
    """Oil compressibility: chamber pressures follow Eq. (5) instead of the algebraic Eq. (7)."""

    bulk_modulus_pa: PositivePC = Field(2.0e8, description="effective bulk modulus beta_e (aerated oil + hoses), Pa")
    dead_volume_m3: PositivePC = Field(5.0e-4, description="oil volume of each chamber at its own stroke end, incl. hoses, m^3")


class SaturationEffect(Effect):
    """Spool travel / flow saturation, per direction, as the largest effective valve input."""

    expansion_v: PositivePC = Field(5.0, description="largest effective spool opening expanding, V equivalent")
    retraction_v: PositivePC = Field(5.0, description="largest effective spool opening retracting, V equivalent")


class BacklashEffect(Effect):
    """Play in the LVDT linkage: the sensor core follows the rod only after the play is taken up."""

    width_m: PlayPC = Field(0.0005, description="total play, m")


class LoadBiasEffect(Effect):
    """Unmodelled constant force on the rod (e.g. payload offset); positive pushes towards expansion."""

    force_n: AnyPC = Field(-100.0, description="constant force along the leg, N")


class EffectsSection(Section):
    """The sim-to-real vocabulary: every effect off unless its `cylinders` list is non-empty."""

    friction: FrictionEffect = FrictionEffect()
    deadband: DeadbandEffect = DeadbandEffect()
    valve_dynamics: ValveDynamicsEffect = ValveDynamicsEffect()
    delay: DelayEffect = DelayEffect()
    compressibility: CompressibilityEffect = CompressibilityEffect()
    saturation: SaturationEffect = SaturationEffect()
    backlash: BacklashEffect = BacklashEffect()
    load_bias: LoadBiasEffect = LoadBiasEffect()

    def enabled(self) -> list[str]:
        return [name for name in type(self).model_fields if getattr(self, name).cylinders]


class FaultEntry(Section):
    """A fault the sim backend injects at a given time (issue 9)."""

    kind: Literal["estop", "wire_break", "frozen_sensor"] = Field(description="estop press, LVDT wire break, frozen LVDT reading")
    at_s: float = Field(ge=0, description="sim time the fault starts, s")
    duration_s: float = Field(0.0, ge=0, description="how long it lasts, s; 0 = until the end")
    cylinder: int = Field(1, ge=1, le=6, description="affected cylinder (wire_break, frozen_sensor)")


class NominalSection(Section):
    """The paper's per-cylinder model (Eqs. 16/19) for sim_backend.nominal: Table 3 (wn, zeta) per direction."""

    expansion_wn_rad_s: Six = Field((15.4, 15.2, 15.2, 15.4, 15.6, 15.2), description="closed-loop wn expanding (Kp of [controller]), rad/s")
    expansion_zeta: Six = Field((0.7,) * 6, description="closed-loop damping ratio expanding")
    retraction_wn_rad_s: Six = Field((13.2, 13.0, 13.2, 13.4, 13.4, 13.0), description="closed-loop wn retracting, rad/s")
    retraction_zeta: Six = Field((0.8,) * 6, description="closed-loop damping ratio retracting")

    @model_validator(mode="after")
    def _positive(self):
        for name in type(self).model_fields:
            if any(v <= 0 for v in getattr(self, name)):
                raise ValueError(f"{name}: every value must be > 0")
        return self


class SimSection(Section):
    """Simulated plant: integration step, seed, hydraulics, sensors, effects and injected faults."""

    seed: int = Field(0, description="random seed; runs are deterministic for a given seed")
    dt_s: float = Field(0.001, gt=0, le=0.01, description="integration step, s (stiff effects may subdivide it)")
    hydraulics: HydraulicsSection = HydraulicsSection()
    sensor: SensorSection = SensorSection()
    effects: EffectsSection = EffectsSection()
    nominal: NominalSection = NominalSection()
    faults: tuple[FaultEntry, ...] = Field((), description="[[sim.faults]] entries")
