"""Config schema of the [sim] section: plant physics, sensors, unmodelled effects, faults (owned by sim_backend)."""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, create_model, model_validator

from rig.base import Section
from rig.cylinder import table3_column
from rig.effects import EFFECTS

Six = tuple[float, float, float, float, float, float]
NonNeg = Annotated[float, Field(ge=0)]
NonNegSix = tuple[NonNeg, NonNeg, NonNeg, NonNeg, NonNeg, NonNeg]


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


class EffectsBase(Section):
    """The sim-to-real vocabulary: every effect off unless its `cylinders` list is non-empty."""

    def enabled(self) -> list[str]:
        return [name for name in type(self).model_fields if getattr(self, name).cylinders]


# one table per effect of the registry (rig.effects), in its order
EffectsSection = create_model("EffectsSection", __base__=EffectsBase, __doc__=EffectsBase.__doc__,
                              **{name: (spec.config, spec.config()) for name, spec in EFFECTS.items()})


class FaultEntry(Section):
    """A fault the sim backend injects at a given time (issue 9)."""

    kind: Literal["estop", "wire_break", "frozen_sensor"] = Field(description="estop press, LVDT wire break, frozen LVDT reading")
    at_s: float = Field(ge=0, description="sim time the fault starts, s")
    duration_s: float = Field(0.0, ge=0, description="how long it lasts, s; 0 = until the end")
    cylinder: int = Field(1, ge=1, le=6, description="affected cylinder (wire_break, frozen_sensor)")


class NominalSection(Section):
    """The paper's per-cylinder model (Eqs. 16/19) for sim_backend.nominal_plant: Table 3 (wn, zeta) per direction."""

    expansion_wn_rad_s: Six = Field(table3_column("expansion", 0), description="closed-loop wn expanding (Kp of [controller]), rad/s")
    expansion_zeta: Six = Field(table3_column("expansion", 1), description="closed-loop damping ratio expanding")
    retraction_wn_rad_s: Six = Field(table3_column("retraction", 0), description="closed-loop wn retracting, rad/s")
    retraction_zeta: Six = Field(table3_column("retraction", 1), description="closed-loop damping ratio retracting")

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
