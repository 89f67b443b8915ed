"""sim_patch.toml: the chosen effect with its fitted parameters in the [sim.effects.<name>] schema of the sim config."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.model import N_NOM
from rig.effects import EFFECTS

DEFAULT_K_KSV = (878.8, 630.3)  # N/V expanding, retracting: rig.toml [cylinders] defaults (Eq. 16)
R0_PA_S_PER_M3 = 8.10e8


def bulk_modulus_for(time_constant_s: float, r0: float = R0_PA_S_PER_M3) -> tuple[float, float]:
    """(bulk modulus, dead volume) giving the piston chamber (which carries ~90 % of the force) the fitted lag.

    The chamber relaxes with tau = V1 K1 R0 / beta at mid-stroke (sim_backend.effects.compressibility), V1 =
    dead volume + A1 stroke / 2, taken at the sim schema's default hydraulics and dead volume.
    """
    from rig.cfg_sim import HydraulicsSection
    from rig.config import CylindersSection
    from rig.effects import CompressibilityEffect

    hyd, dead = HydraulicsSection(), CompressibilityEffect().dead_volume_m3
    dead = float(dead[0] if isinstance(dead, (list, tuple)) else dead)
    volume = dead + hyd.area_a1_m2 * CylindersSection().stroke_m / 2
    return volume * hyd.flow_coeff_expansion * r0 / time_constant_s, dead


def moving_mass_kg(theta_row: np.ndarray, k_ksv: tuple[float, float]) -> float:
    """M_TL of Eq. 16 from the fitted drive gains: a_d = K Ksv_d / M_TL (mean of both directions)."""
    return float(np.mean([k_ksv[0] / theta_row[0], k_ksv[1] / theta_row[1]]))


def effect_table(effect: str, cylinders: list[int], rows: np.ndarray, k_ksv: tuple[float, float],
                 r0: float = R0_PA_S_PER_M3) -> dict:
    """Sim-schema parameters per listed cylinder from fitted rows (a_e, a_r, b_e, b_r, effect...), by the
    registry's patch keys (rig.effects)."""
    masses = [moving_mass_kg(r, k_ksv) for r in rows]
    p = rows[:, N_NOM:]
    table: dict = {"cylinders": list(cylinders)}
    for key in EFFECTS[effect].patch:
        table[key.key] = convert(key.conversion, p[:, key.param], masses, table, r0)
    return table


def convert(conversion: str, values: np.ndarray, masses: list[float], table: dict, r0: float) -> list[float]:
    """One patch key's values per cylinder from a fitted candidate parameter (conversions: rig.effects.PatchKey)."""
    if conversion == "as_is":
        return values.tolist()
    if conversion == "times_mass":
        return [float(m * v) for m, v in zip(masses, values)]
    if conversion.startswith("times:"):
        return [f * r for f, r in zip(table[conversion.removeprefix("times:")], values)]
    if conversion in ("bulk_modulus", "dead_volume"):
        return [bulk_modulus_for(tau, r0)[0 if conversion == "bulk_modulus" else 1] for tau in values]
    raise ValueError(f"unknown patch conversion {conversion!r}")


def patch_dict(effect: str, cylinders: list[int], rows: np.ndarray, k_ksv=DEFAULT_K_KSV) -> dict:
    """{'sim': {'effects': {effect: table}}}, ready for rig.config.merge_tables; empty for none/unexplained."""
    if not cylinders or effect in ("none", "unexplained"):
        return {}
    return {"sim": {"effects": {effect: effect_table(effect, cylinders, rows, k_ksv)}}}


def to_toml(patch: dict, header: str) -> str:
    """TOML text of a patch (tables of scalars and lists only)."""
    lines = [f"# {line}" for line in header.splitlines()]
    for name, table in patch.get("sim", {}).get("effects", {}).items():
        lines.append(f"\n[sim.effects.{name}]")
        for key, value in table.items():
            lines.append(f"{key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"


def toml_value(value) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(float(value))
