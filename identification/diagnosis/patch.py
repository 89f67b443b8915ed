"""sim_patch.toml: the chosen effect with its fitted parameters in the [sim.effects.<name>] schema of the sim config."""
from __future__ import annotations

import numpy as np

from identification.diagnosis.model import N_NOM

DEFAULT_K_KSV = (878.8, 630.3)  # N/V expanding, retracting: rig.toml [cylinders] defaults (Eq. 16)
R0_PA_S_PER_M3 = 8.10e8


def bulk_modulus_for(time_constant_s: float, r0: float = R0_PA_S_PER_M3) -> tuple[float, float]:
    """(bulk modulus, dead volume) giving the piston chamber (which carries ~90 % of the force) the fitted lag.

    The chamber relaxes with tau = V1 K1 R0 / beta at mid-stroke (sim_backend.effects.compressibility), V1 =
    dead volume + A1 stroke / 2, taken at the sim schema's default hydraulics and dead volume.
    """
    from rig.cfg_sim import CompressibilityEffect, HydraulicsSection
    from rig.config import CylindersSection

    hyd, dead = HydraulicsSection(), CompressibilityEffect().dead_volume_m3
    dead = float(dead[0] if isinstance(dead, (list, tuple)) else dead)
    volume = dead + hyd.area_a1_m2 * CylindersSection().stroke_m / 2
    return volume * hyd.flow_coeff_expansion * r0 / time_constant_s, dead


def moving_mass_kg(theta_row: np.ndarray, k_ksv: tuple[float, float]) -> float:
    """M_TL of Eq. 16 from the fitted drive gains: a_d = K Ksv_d / M_TL (mean of both directions)."""
    return float(np.mean([k_ksv[0] / theta_row[0], k_ksv[1] / theta_row[1]]))


def effect_table(effect: str, cylinders: list[int], rows: np.ndarray, k_ksv: tuple[float, float],
                 r0: float = R0_PA_S_PER_M3) -> dict:
    """Sim-schema parameters per listed cylinder from fitted rows (a_e, a_r, b_e, b_r, effect...)."""
    masses = [moving_mass_kg(r, k_ksv) for r in rows]
    p = rows[:, N_NOM:]
    table: dict = {"cylinders": list(cylinders)}
    if effect == "friction":
        force = [float(m * fc) for m, fc in zip(masses, p[:, 0])]
        table.update(coulomb_n=force, static_n=[f * r for f, r in zip(force, p[:, 1])])
    elif effect == "deadband":
        table.update(positive_v=p[:, 0].tolist(), negative_v=p[:, 1].tolist())
    elif effect == "valve_dynamics":
        table.update(natural_frequency_rad_s=p[:, 0].tolist(), damping_ratio=p[:, 1].tolist())
    elif effect == "delay":
        table.update(delay_s=p[:, 0].tolist())
    elif effect == "compressibility":
        moduli = [bulk_modulus_for(tau, r0) for tau in p[:, 0]]
        table.update(bulk_modulus_pa=[m for m, _ in moduli], dead_volume_m3=[v for _, v in moduli])
    elif effect == "saturation":
        table.update(expansion_v=p[:, 0].tolist(), retraction_v=p[:, 1].tolist())
    elif effect == "backlash":
        table.update(width_m=p[:, 0].tolist())
    elif effect == "load_bias":
        table.update(force_n=[float(m * g) for m, g in zip(masses, p[:, 0])])
    return table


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
