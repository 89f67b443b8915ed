"""Reading identification.json (the identification result format shared by gains, the nominal model and diagnosis): the file and its per-cylinder (wn, zeta)."""
from __future__ import annotations

import json
from pathlib import Path

from rig.errors import UserError


class IdentificationFileError(UserError):
    """identification.json cannot be read or is not in the identification result format."""


def load_identification(source, error: type[UserError] = IdentificationFileError) -> tuple[dict, str]:
    """(result, where) from a path or an already parsed dict; `error` is the UserError subclass to raise."""
    where = "identification result"
    if not isinstance(source, dict):
        where = str(source)
        try:
            source = json.loads(Path(source).read_text(encoding="utf-8"))
        except OSError as exc:
            raise error(f"{where}: cannot read identification result: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise error(f"{where}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}") from None
    if not isinstance(source, dict) or not isinstance(source.get("cylinders"), list):
        raise error(f"{where}: expected an object with a 'cylinders' list (identification.json format)")
    return source, where


def cylinder_number(entry, index: int, where: str, error: type[UserError]) -> int:
    """The 1-6 number of cylinders[index] (default: its position)."""
    number = entry.get("cylinder", index + 1) if isinstance(entry, dict) else None
    if not isinstance(number, int) or not 1 <= number <= 6:
        raise error(f"{where}: cylinders[{index}].cylinder must be 1-6, got {number!r}")
    return number


def direction_wn_zeta(entry: dict, index: int, direction: str, where: str, error: type[UserError]) -> tuple[float, float]:
    """(wn, zeta) of one direction of cylinders[index], both positive numbers."""
    est = entry.get(direction)
    values = []
    for key in ("wn", "zeta"):
        value = est.get(key) if isinstance(est, dict) else None
        if not isinstance(value, (int, float)) or not value > 0:
            raise error(f"{where}: cylinders[{index}].{direction}.{key}: expected a positive number, got {value!r}")
        values.append(float(value))
    return values[0], values[1]


def wn_zeta_by_cylinder(doc: dict, where: str, error: type[UserError]) -> dict[int, tuple[float, float, float, float]]:
    """{cylinder number: (wn_e, zeta_e, wn_r, zeta_r)} of every listed cylinder."""
    out = {}
    for index, entry in enumerate(doc["cylinders"]):
        number = cylinder_number(entry, index, where, error)
        out[number] = direction_wn_zeta(entry, index, "expansion", where, error) + direction_wn_zeta(entry, index, "retraction", where, error)
    return out


def result_kp(doc: dict, default: float | None, where: str, error: type[UserError]) -> float:
    """kp_v_per_m of the result (default when it states none and a default is given), a positive number."""
    kp = doc.get("kp_v_per_m", default)
    if not isinstance(kp, (int, float)) or not kp > 0:
        raise error(f"{where}: kp_v_per_m: expected a positive number, got {kp!r}")
    return float(kp)
