"""Run-log column schema shared by the writer (controller) and the readers (identification, replay)."""
from __future__ import annotations

N = 6


def _per_cylinder(prefix: str) -> list[str]:
    return [f"{prefix}_{i}" for i in range(1, N + 1)]


# Per tick, in this order; every value is stored as float64 (integers are exact up to 2**53).
# Positions ("ref", "pos") are cylinder stroke positions (m from full retraction), as the LVDT reads them.
TICK_COLUMNS: list[str] = (
    ["t", "tick", "state", "fault_flags", "wake_lateness_us", "compute_us"]
    + ["pose_d_u", "pose_d_v", "pose_d_w", "pose_d_alpha", "pose_d_beta", "pose_d_gamma"]
    + _per_cylinder("ref")  # desired stroke position l_d - l_min, m
    + _per_cylinder("ref_vel")  # desired l', m/s
    + _per_cylinder("ref_acc")  # desired l'', m/s^2
    + _per_cylinder("pos")  # measured stroke position, m
    + _per_cylinder("adc")  # raw LVDT counts
    + _per_cylinder("u")  # valve command, V
    + _per_cylinder("dac")  # DAC counts
    + _per_cylinder("dir")  # +1 expansion gain set, -1 retraction
    + _per_cylinder("s")  # sliding surface, m/s
    + ["link_1", "link_2", "link_3", "dio_in_1", "dio_in_2", "dio_in_3", "status_1", "status_2", "status_3"]
    + ["segment"]  # which part of the run the reference row belongs to: SEGMENTS code, 0 = none (not moving)
)
COLUMN_INDEX = {name: i for i, name in enumerate(TICK_COLUMNS)}

# Codes of the "segment" column: the approach move to the reference start, the reference itself, the move home.
SEGMENTS = {"approach": 1, "main": 2, "home": 3}

UNITS = {
    "t": "s", "tick": "1", "state": "enum SupervisorState", "fault_flags": "bits", "wake_lateness_us": "us",
    "compute_us": "us", **{f"pose_d_{d}": "m" for d in "uvw"}, **{f"pose_d_{d}": "rad" for d in ("alpha", "beta", "gamma")},
}
for _prefix, _unit in (("ref", "m"), ("ref_vel", "m/s"), ("ref_acc", "m/s^2"), ("pos", "m"), ("adc", "counts"),
                       ("u", "V"), ("dac", "counts"), ("dir", "+1 expansion / -1 retraction"), ("s", "m/s")):
    for _name in _per_cylinder(_prefix):
        UNITS[_name] = _unit
for _i in (1, 2, 3):
    UNITS[f"link_{_i}"] = "enum LinkError"
    UNITS[f"dio_in_{_i}"] = "bits DioIn"
    UNITS[f"status_{_i}"] = "bits BoardStatus"
UNITS["segment"] = "enum runlog.schema.SEGMENTS (0 none, 1 approach, 2 main, 3 home)"
