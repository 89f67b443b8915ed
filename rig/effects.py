"""The registry of unmodelled effects: one descriptor per effect, the single list every other list derives from.

A descriptor holds the data of an effect that every layer shares: its [sim.effects.<name>] schema, the
plant parameter rows its config fields fill, the diagnosis candidate (parameters, bounds, start grid,
equation), how a fitted candidate maps back onto the schema (the patch) and the scenario sampler of
the stand-in rig, and its point of action (`hook`). The physics attaches by name in the layers that own
it: the sim pieces of its hook in sim_backend/effects/<name>.py, the candidate's 1-DOF form in
identification/diagnosis/forms/<name>.py, the patch conversions in identification/diagnosis/patch.py. docs/sim.md, "Adding an effect", has the steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Callable, Union

import numpy as np
from pydantic import BeforeValidator, Field, model_validator

from rig.base import Section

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


@dataclass(frozen=True)
class CandidateSpec:
    """The diagnosis candidate's data: parameter names (SI), bounds, start grid per parameter, equation shown."""

    params: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    grid: tuple[tuple[float, ...], ...]
    form: str
    one_sided: bool = False  # two-sided limits: try each side alone (the other open) and both alike, not all pairs


@dataclass(frozen=True)
class PatchKey:
    """One [sim.effects.<name>] key of the patch: from candidate parameter `param` by the named conversion.

    Conversions (identification/diagnosis/patch.py): 'as_is'; 'times_mass' (an acceleration times the
    moving mass, N); 'times:<key>' (a ratio times a key written before); 'bulk_modulus' / 'dead_volume'
    (a chamber time constant as the schema's pair).
    """

    key: str
    param: int
    conversion: str = "as_is"


# The points of action an effect can plug into (sim_backend/effects/hooks.py has their signatures). Within a
# hook the effects act in registry order. A new name here is new state or a new place in the kernel: a kernel change.
HOOKS: tuple[str, ...] = (
    "spool_dynamics",  # the spool's own state between the valve input and the opening (at most one effect)
    "spool_opening",  # the spool opening the flow equation sees, chained x -> x_eff
    "input_delay",  # the DAC-to-valve input history (at most one effect)
    "chamber",  # the chamber pressure states and the hydraulic force (at most one effect)
    "leg_force",  # an extra force on the rod, summed
    "stick_slip",  # friction with the stuck/slipping state (at most one effect)
    "sensor",  # what the LVDT reads of the rod's stroke, chained
)


@dataclass(frozen=True)
class EffectSpec:
    """One effect of the sim-to-real vocabulary, as every layer sees it (see the module docstring)."""

    name: str
    config: type[Effect]
    plant_rows: dict[str, str]  # config field -> per-cylinder plant parameter row (sim_backend.params)
    on_row: str | None  # the row set to 1 on the listed cylinders; None when the parameters alone act
    derived_rows: tuple[str, ...]  # rows the effect's sim file fills from the others (no config field)
    candidate: CandidateSpec
    patch: tuple[PatchKey, ...]
    sample: Callable[[np.random.Generator], dict]  # realistic sim-schema parameters for a stand-in rig
    all_cylinders_share: float = 0.0  # how often the stand-in rig puts the effect on all six legs
    # the point of action (one of HOOKS): which fixed-signature pieces the sim file implements and where the
    # kernel calls them, and where the diagnosis form changes the 1-DOF model
    hook: str = field(kw_only=True)

    def __post_init__(self):
        if self.hook not in HOOKS:
            raise ValueError(f"effect {self.name!r}: hook {self.hook!r} is not one of {list(HOOKS)}")

    @property
    def rows(self) -> tuple[str, ...]:
        """Every plant parameter row of this effect, the on-row first."""
        return ((self.on_row,) if self.on_row else ()) + tuple(self.plant_rows.values()) + self.derived_rows


def _friction_sample(rng):
    coulomb = rng.uniform(120, 260)
    return {"coulomb_n": coulomb, "static_n": coulomb * rng.uniform(1.2, 1.8),
            "stribeck_velocity_m_per_s": rng.uniform(0.004, 0.02)}


def _one_side_sample(rng):
    side = "expansion_v" if rng.random() < 0.5 else "retraction_v"
    return {side: rng.uniform(0.15, 0.3)}


def _uniform(**ranges):
    """Sampler drawing each key uniformly from its (low, high), in the order given."""
    return lambda rng: {key: rng.uniform(lo, hi) for key, (lo, hi) in ranges.items()}


EFFECTS: dict[str, EffectSpec] = {spec.name: spec for spec in (
    EffectSpec(
        "friction", FrictionEffect,
        {"coulomb_n": "FR_FC", "static_n": "FR_FS", "stribeck_velocity_m_per_s": "FR_VS", "viscous_n_s_per_m": "FR_CV"},
        "FR_ON", (),
        # the creep velocity v_c spans true stiction (0) to the smooth zero crossing of a regularised or bristle-like law
        CandidateSpec(("coulomb_m_per_s2", "static_over_coulomb", "stribeck_velocity_m_per_s", "creep_velocity_m_per_s"),
                      (0.0, 1.0, 0.001, 0.0), (30.0, 3.0, 0.1, 0.02),
                      ((0.3, 1.0, 2.5, 5.0), (1.0, 1.5), (0.01,), (0.0, 0.005)),
                      "l'' = a u - b l' - F, |F| <= Fc [1 + (r - 1) exp(-(l'/v_s)^2)] against the motion; below it the rod "
                      "sticks, or creeps with F rising linearly to the level over |l'| < v_c (viscous part refit in b)"),
        (PatchKey("coulomb_n", 0, "times_mass"), PatchKey("static_n", 1, "times:coulomb_n"),
         PatchKey("stribeck_velocity_m_per_s", 2)),
        _friction_sample,
        hook="stick_slip"),
    EffectSpec(
        "deadband", DeadbandEffect, {"positive_v": "DB_POS", "negative_v": "DB_NEG"}, "DB_ON", (),
        CandidateSpec(("width_expansion_v", "width_retraction_v"), (0.0, 0.0), (3.0, 3.0),
                      ((0.02, 0.06, 0.12, 0.2, 0.3), (0.02, 0.06, 0.12, 0.2, 0.3)),
                      "u_eff = u - w_e for u > w_e, u + w_r for u < -w_r, else 0"),
        (PatchKey("positive_v", 0), PatchKey("negative_v", 1)),
        _uniform(positive_v=(0.06, 0.3), negative_v=(0.06, 0.3)),
        hook="spool_opening"),
    EffectSpec(
        "valve_dynamics", ValveDynamicsEffect, {"natural_frequency_rad_s": "VD_WN", "damping_ratio": "VD_Z"}, "VD_ON", (),
        CandidateSpec(("natural_frequency_rad_s", "damping_ratio"), (30.0, 0.3), (3000.0, 2.0),
                      ((40.0, 60.0, 120.0, 300.0), (0.6, 1.2)),
                      "u_eff'' + 2 zeta wn u_eff' + wn^2 u_eff = wn^2 u (second-order spool)"),
        (PatchKey("natural_frequency_rad_s", 0), PatchKey("damping_ratio", 1)),
        lambda rng: {"natural_frequency_rad_s": 2 * np.pi * rng.uniform(6, 15), "damping_ratio": rng.uniform(0.5, 0.9)},
        hook="spool_dynamics"),
    EffectSpec(
        "delay", DelayEffect, {"delay_s": "DL_S"}, None, (),
        CandidateSpec(("delay_s",), (0.0,), (0.1,), ((0.004, 0.01, 0.02),),
                      "u_eff(t) = u(t - T), fractional ticks by interpolation"),
        (PatchKey("delay_s", 0),),
        _uniform(delay_s=(0.004, 0.02)), all_cylinders_share=0.5,
        hook="input_delay"),
    EffectSpec(
        "compressibility", CompressibilityEffect, {"bulk_modulus_pa": "CP_BETA", "dead_volume_m3": "CP_V01"}, "CP_ON",
        ("CP_V02",),
        CandidateSpec(("time_constant_s", "oil_damping_share"), (0.0005, 0.0), (0.06, 1.0),
                      ((0.003, 0.008, 0.02), (0.6, 1.0)),
                      "tau w' + w = a u - s b l', l'' = w - (1 - s) b l' (oil lags the valve force and orifice damping, not the rod's seals)"),
        (PatchKey("bulk_modulus_pa", 0, "bulk_modulus"), PatchKey("dead_volume_m3", 0, "dead_volume")),
        _uniform(bulk_modulus_pa=(2e7, 5e7), dead_volume_m3=(2e-4, 4e-4)),
        hook="chamber"),
    EffectSpec(
        "saturation", SaturationEffect, {"expansion_v": "SAT_E", "retraction_v": "SAT_R"}, "SAT_ON", (),
        CandidateSpec(("limit_expansion_v", "limit_retraction_v"), (0.05, 0.05), (10.0, 10.0),
                      ((0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6, 10.0), (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6, 10.0)),
                      "u_eff = clip(u, -s_r, s_e)", one_sided=True),
        (PatchKey("expansion_v", 0), PatchKey("retraction_v", 1)),
        _one_side_sample,
        hook="spool_opening"),
    EffectSpec(
        "backlash", BacklashEffect, {"width_m": "BL_W"}, "BL_ON", (),
        CandidateSpec(("width_m",), (0.0,), (0.01,), ((0.0002, 0.0006, 0.0015),),
                      "measured position follows l with play of total width w"),
        (PatchKey("width_m", 0),),
        _uniform(width_m=(0.0004, 0.0012)),
        hook="sensor"),
    EffectSpec(
        "load_bias", LoadBiasEffect, {"force_n": "LB_F"}, None, (),
        CandidateSpec(("acceleration_m_per_s2",), (-20.0,), (20.0,), ((-3.0, -2.0, -1.0, -0.3, 0.3, 1.0, 2.0, 3.0),),
                      "l'' = a u - b l' + g (constant load force / moving mass)"),
        (PatchKey("force_n", 0, "times_mass"),),
        lambda rng: {"force_n": float(rng.choice([-1, 1]) * rng.uniform(60, 200))},
        hook="leg_force"),
)}
NAMES: tuple[str, ...] = tuple(EFFECTS)
