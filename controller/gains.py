"""Switching-gain design of the paper's section 4: M_TL, C_TL (Eq. 21) and the limits of Eq. (25) per cylinder and direction."""
from __future__ import annotations

from pathlib import Path

from rig import cylinder
from rig.config import RigConfig
from rig.errors import UserError
from rig.ident_result import cylinder_number, direction_wn_zeta, load_identification


class GainsError(UserError):
    """The identification result cannot be read or lacks a value."""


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


MARGIN = 0.2  # a suggested gain lies this fraction of its bound's size beyond the bound (bound x 1.2 or x 0.8)
GAIN_NAMES = ("alpha", "beta", "gamma")


def design(ident: dict, cfg: RigConfig, origin: str = "identification") -> dict:
    """Per cylinder and direction: M_TL, C_TL, c_max, the alpha/beta/gamma limits, the configured gains' violations,
    whether they pass Eq. (25), and a gain set that passes (the configured one with each violated value moved
    beyond its bound); "pass" on top when every checked direction passes."""
    kp = float(ident.get("kp_v_per_m", cfg.controller.kp_v_per_m))
    k_ksv = {"expansion": cfg.cylinders.k_ksv_expansion_n_per_v, "retraction": cfg.cylinders.k_ksv_retraction_n_per_v}
    out = []
    for index, entry in enumerate(ident["cylinders"]):
        number = cylinder_number(entry, index, origin, GainsError)
        smc = cfg.controller.smc.cylinder[number - 1]
        plant = {}
        for direction in ("expansion", "retraction"):
            if not isinstance(entry.get(direction), dict):
                raise GainsError(f"{origin}: cylinders[{index}].{direction}: missing")
            plant[direction] = _mass_damping(entry, index, direction, kp, k_ksv[direction], origin)
        c_ok = suggested_slope(smc.c_per_s, [c_damp / m for m, c_damp in plant.values()])
        row = {"cylinder": number}
        for direction, (m, c_damp) in plant.items():
            lim = limits(m, c_damp, k_ksv[direction], smc.c_per_s)
            found = violations(lim, smc.c_per_s, getattr(smc, direction))
            row[direction] = {"M_TL": round(m, 4), "C_TL": round(c_damp, 4), **{k: round(v, 6) for k, v in lim.items()},
                              "violations": found, "pass": not found,
                              "suggested": suggested_gains(limits(m, c_damp, k_ksv[direction], c_ok), c_ok,
                                                           getattr(smc, direction))}
        out.append(row)
    return {"cylinders": out, "pass": all(r[d]["pass"] for r in out for d in ("expansion", "retraction"))}


def beyond(bound: float, side: int) -> float:
    """A value below (side -1) or above (side +1) `bound` by MARGIN of its size (at least 1e-3), to 4 digits."""
    return float(f"{bound + side * max(abs(bound) * MARGIN, 1e-3):.4g}")


def suggested_slope(c: float, c_max: list[float]) -> float:
    """The configured slope c when it is below every direction's c_max, else c_max's smallest less MARGIN of it."""
    low = min(c_max)
    return float(c) if c < low else float(f"{low * (1 - MARGIN):.4g}")


def suggested_gains(lim: dict, c: float, gains) -> dict:
    """{"c_per_s", "alpha", "beta", "gamma"} that pass Eq. (25) for limits `lim` (computed with slope c): each
    configured value kept where it passes, else moved beyond its bound by `beyond`."""
    out = {"c_per_s": c}
    for name in GAIN_NAMES:
        low, high = getattr(gains, name)
        bound = lim[f"{name}_limit"]
        out[name] = [float(low) if low < bound else beyond(bound, -1), float(high) if high > bound else beyond(bound, +1)]
    return out


def _mass_damping(entry: dict, index: int, direction: str, kp: float, k_ksv: float, origin: str) -> tuple[float, float]:
    """M_TL, C_TL of one direction: as stated, else by Eq. (21) from its (wn, zeta)."""
    est = entry[direction]
    if "M_TL" in est and "C_TL" in est:
        values = (est["M_TL"], est["C_TL"])
    else:
        wn, zeta = direction_wn_zeta(entry, index, direction, origin, GainsError)
        values = tuple(float(v) for v in cylinder.eq21(wn, zeta, kp, k_ksv))
    if not all(isinstance(v, (int, float)) and v > 0 for v in values):
        raise GainsError(f"{origin}: cylinders[{index}].{direction}: M_TL and C_TL must be positive numbers, got {values!r}")
    return float(values[0]), float(values[1])
