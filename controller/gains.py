"""Switching-gain design of the paper's section 4: M_TL, C_TL (Eq. 21) and the limits of Eq. (25) per cylinder and direction."""
from __future__ import annotations

import math
from pathlib import Path

from rig.config import RigConfig
from rig.ident_result import load_identification
from rig.errors import UserError


class GainsError(UserError):
    """The identification result cannot be read or lacks a value."""


def equivalent_mass_damping(wn: float, zeta: float, kp: float, k_ksv: float) -> tuple[float, float]:
    """Eq. (21): M_TL = Kp K Ksv / wn^2, C_TL = 2 zeta sqrt(Kp K Ksv M_TL)."""
    m = kp * k_ksv / wn**2
    return m, 2 * zeta * math.sqrt(kp * k_ksv * m)


def limits(m: float, c_damp: float, k_ksv: float, c: float) -> dict:
    """Eq. (25) boundaries for slope c: alpha_1 < alpha_limit < alpha_2, and likewise beta and gamma."""
    return {
        "c_max": c_damp / m,
        "alpha_limit": (m * c**2 - c_damp * c) / k_ksv,
        "beta_limit": c_damp / k_ksv,
        "gamma_limit": m / k_ksv,
    }


def violations(lim: dict, c: float, gains) -> list[str]:
    out = []
    if not c < lim["c_max"]:
        out.append(f"c = {float(c)!r} must be < {lim['c_max']:.4g}")
    for name in ("alpha", "beta", "gamma"):
        low, high = getattr(gains, name)
        bound = lim[f"{name}_limit"]
        if not low < bound:
            out.append(f"{name}_1 = {float(low)!r} must be < {bound:.5g}")
        if not high > bound:
            out.append(f"{name}_2 = {float(high)!r} must be > {bound:.5g}")
    return out


def read_identification(path: str | Path) -> dict:
    return load_identification(path, GainsError)[0]


def design(ident: dict, cfg: RigConfig, origin: str = "identification") -> dict:
    """Per cylinder and direction: M_TL, C_TL, c_max, the alpha/beta/gamma limits and the configured gains' violations."""
    kp = float(ident.get("kp_v_per_m", cfg.controller.kp_v_per_m))
    k_ksv = {"expansion": cfg.cylinders.k_ksv_expansion_n_per_v, "retraction": cfg.cylinders.k_ksv_retraction_n_per_v}
    out = []
    for index, entry in enumerate(ident["cylinders"]):
        number = entry.get("cylinder", index + 1)
        if not isinstance(number, int) or not 1 <= number <= 6:
            raise GainsError(f"{origin}: cylinders[{index}].cylinder must be 1-6, got {number!r}")
        smc = cfg.controller.smc.cylinder[number - 1]
        row = {"cylinder": number}
        for direction in ("expansion", "retraction"):
            est = entry.get(direction)
            where = f"{origin}: cylinders[{index}].{direction}"
            if not isinstance(est, dict):
                raise GainsError(f"{where}: missing")
            m, c_damp = _mass_damping(est, kp, k_ksv[direction], where)
            lim = limits(m, c_damp, k_ksv[direction], smc.c_per_s)
            row[direction] = {"M_TL": round(m, 4), "C_TL": round(c_damp, 4), **{k: round(v, 6) for k, v in lim.items()},
                              "violations": violations(lim, smc.c_per_s, getattr(smc, direction))}
        out.append(row)
    return {"cylinders": out}


def _mass_damping(est: dict, kp: float, k_ksv: float, where: str) -> tuple[float, float]:
    if "M_TL" in est and "C_TL" in est:
        values = (est["M_TL"], est["C_TL"])
    else:
        for key in ("wn", "zeta"):
            if not isinstance(est.get(key), (int, float)) or est[key] <= 0:
                raise GainsError(f"{where}.{key}: expected a positive number, got {est.get(key)!r}")
        values = equivalent_mass_damping(float(est["wn"]), float(est["zeta"]), kp, k_ksv)
    if not all(isinstance(v, (int, float)) and v > 0 for v in values):
        raise GainsError(f"{where}: M_TL and C_TL must be positive numbers, got {values!r}")
    return float(values[0]), float(values[1])
