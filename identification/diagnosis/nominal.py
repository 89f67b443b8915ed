"""Nominal model rows (a_e, a_r, b_e, b_r) per cylinder: from an identification result, a sim config or the ident log."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from identification.diagnosis.data import DiagnosisInputError, LogArrays
from rig.ident_result import load_identification

# Table 3 of the paper: (M_TL kg, C_TL kg/s) per cylinder, expansion then retraction
TABLE3_MASS_DAMPING = [((92.6, 1997.2), (90.4, 1909.9)), ((95.1, 2032.5), (93.2, 1939.3)), ((95.1, 2032.5), (90.4, 1909.9)),
                       ((92.6, 1997.2), (87.8, 1881.4)), ((90.2, 1971.6), (87.8, 1881.4)), ((95.1, 2032.5), (93.2, 1939.3))]


def rows_from_wn_zeta(pairs, kp: float) -> np.ndarray:
    """[(wn_e, zeta_e, wn_r, zeta_r)] of the P loop -> rows a = wn^2 / Kp, b = 2 zeta wn."""
    return np.array([[we**2 / kp, wr**2 / kp, 2 * ze * we, 2 * zr * wr] for we, ze, wr, zr in pairs])


def from_identification_json(path: str | Path, cylinders: tuple[int, ...]) -> np.ndarray:
    """identification.json (issue #7 layout) -> rows for the given cylinders."""
    path = Path(path)
    doc, _ = load_identification(path, DiagnosisInputError)
    try:
        kp = float(doc["kp_v_per_m"])
        by_cyl = {int(c["cylinder"]): c for c in doc["cylinders"]}
    except (ValueError, KeyError, TypeError) as exc:
        raise DiagnosisInputError(f"{path}: not an identification result (need kp_v_per_m and cylinders[].expansion/"
                                  f"retraction.wn/zeta): {exc}") from None
    missing = [c for c in cylinders if c not in by_cyl]
    if missing:
        raise DiagnosisInputError(f"{path}: no entry for cylinder(s) {missing}")
    try:
        pairs = [(by_cyl[c]["expansion"]["wn"], by_cyl[c]["expansion"]["zeta"], by_cyl[c]["retraction"]["wn"],
                  by_cyl[c]["retraction"]["zeta"]) for c in cylinders]
    except KeyError as exc:
        raise DiagnosisInputError(f"{path}: cylinders[]: missing key {exc}") from None
    return rows_from_wn_zeta(pairs, kp)


def from_config(cfg, cylinders: tuple[int, ...]) -> np.ndarray:
    """Nominal of a sim config: its [sim.nominal] (wn, zeta) at [controller] kp_v_per_m, else K Ksv over Table 3."""
    nominal = getattr(getattr(cfg, "sim", None), "nominal", None)
    if nominal is not None:
        pairs = [(nominal.expansion_wn_rad_s[c - 1], nominal.expansion_zeta[c - 1], nominal.retraction_wn_rad_s[c - 1],
                  nominal.retraction_zeta[c - 1]) for c in cylinders]
        return rows_from_wn_zeta(pairs, cfg.controller.kp_v_per_m)
    kksv = (cfg.cylinders.k_ksv_expansion_n_per_v, cfg.cylinders.k_ksv_retraction_n_per_v)
    rows = []
    for c in cylinders:
        (me, ce), (mr, cr) = TABLE3_MASS_DAMPING[c - 1]
        rows.append([kksv[0] / me, kksv[1] / mr, ce / me, cr / mr])
    return np.array(rows)


def from_ident_log(ident: LogArrays) -> tuple[np.ndarray | None, str]:
    """The default estimator (identification.estimate, method 'oe') on the ident log, or None and why not."""
    if not ident.kp_v_per_m:
        return None, f"{ident.name} states no kp_v_per_m: nominal fitted by the diagnosis itself"
    try:
        from identification.estimate import identify_record
    except ImportError as exc:
        return None, f"identification.estimate unavailable ({exc}): nominal fitted by the diagnosis itself"
    t = np.arange(ident.n) * ident.dt
    try:
        estimates = identify_record(t, ident.ref.T, ident.pos.T, ident.u.T, ident.kp_v_per_m, ident.command_delay_ticks,
                                    "oe", list(ident.cylinders))
    except Exception as exc:  # the estimator refuses records it cannot use; the refit still works without it
        return None, f"default estimator failed on {ident.name} ({exc}): nominal fitted by the diagnosis itself"
    pairs = [(e.expansion.wn, e.expansion.zeta, e.retraction.wn, e.retraction.zeta) for e in estimates]
    return rows_from_wn_zeta(pairs, ident.kp_v_per_m), f"nominal identified from {ident.name} (method oe)"
