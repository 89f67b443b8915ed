"""Nominal model rows (a_e, a_r, b_e, b_r) per cylinder: from an identification result, a sim config or the ident log."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from identification.diagnosis.data import DiagnosisInputError, LogArrays
from identification.estimate import identify_record
from rig import cylinder
from rig.ident_result import load_identification, result_kp, wn_zeta_by_cylinder


def rows_from_wn_zeta(pairs, kp: float) -> np.ndarray:
    """[(wn_e, zeta_e, wn_r, zeta_r)] of the P loop -> rows (a_e, a_r, b_e, b_r) of rig.cylinder.coefficients."""
    rows = []
    for we, ze, wr, zr in pairs:
        (a_e, b_e), (a_r, b_r) = cylinder.coefficients(we, ze, kp), cylinder.coefficients(wr, zr, kp)
        rows.append([a_e, a_r, b_e, b_r])
    return np.array(rows)


def from_identification_json(path: str | Path, cylinders: tuple[int, ...]) -> np.ndarray:
    """identification.json (issue #7 layout) -> rows for the given cylinders."""
    path = Path(path)
    doc, where = load_identification(path, DiagnosisInputError)
    kp = result_kp(doc, None, where, DiagnosisInputError)
    by_cyl = wn_zeta_by_cylinder(doc, where, DiagnosisInputError)
    missing = [c for c in cylinders if c not in by_cyl]
    if missing:
        raise DiagnosisInputError(f"{path}: no entry for cylinder(s) {missing}")
    return rows_from_wn_zeta([by_cyl[c] for c in cylinders], kp)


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
        (_, _, me, ce), (_, _, mr, cr) = cylinder.TABLE3[c - 1]
        (a_e, b_e), (a_r, b_r) = cylinder.coefficients_from_mass(me, ce, kksv[0]), cylinder.coefficients_from_mass(mr, cr, kksv[1])
        rows.append([a_e, a_r, b_e, b_r])
    return np.array(rows)


def from_ident_log(ident: LogArrays) -> tuple[np.ndarray | None, str]:
    """The default estimator (identification.estimate, method 'oe') on the ident log, or None and why not."""
    if not ident.kp_v_per_m:
        return None, f"{ident.name} states no kp_v_per_m: nominal fitted by the diagnosis itself"
    t = np.arange(ident.n) * ident.dt
    try:
        estimates = identify_record(t, ident.ref.T, ident.pos.T, ident.u.T, ident.kp_v_per_m, ident.command_delay_ticks,
                                    "oe", list(ident.cylinders))
    except Exception as exc:  # the estimator refuses records it cannot use; the refit still works without it
        return None, f"default estimator failed on {ident.name} ({exc}): nominal fitted by the diagnosis itself"
    pairs = [(e.expansion.wn, e.expansion.zeta, e.retraction.wn, e.retraction.zeta) for e in estimates]
    return rows_from_wn_zeta(pairs, ident.kp_v_per_m), f"nominal identified from {ident.name} (method oe)"
