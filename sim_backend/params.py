"""Parameter layout of the compiled plant: per-cylinder rows of `cp`, global entries of `gp`, state offsets.

The cylinder's own rows come first, then each effect's rows in the order of the registry (rig.effects):
an effect added at the end of the registry shifts no existing row. The kernel and every effect's sim
file read their rows by name from ROW (numba freezes them as constants at compile time).
"""
from __future__ import annotations

from rig.effects import EFFECTS

CYLINDER_ROWS = ("K_E", "K_R", "C_E", "C_R", "CA_E", "CA_R", "M_A", "F_MAX_E", "F_MAX_R",
                 "P1_LO", "P1_HI", "P2_LO", "P2_HI", "F_NULL")


def parameter_rows() -> dict[str, int]:
    """{row name: index} of cp: the cylinder's rows, then every effect's (on-row, config rows, derived rows)."""
    names = list(CYLINDER_ROWS)
    for spec in EFFECTS.values():
        names += spec.rows
    if len(set(names)) != len(names):
        raise ValueError(f"parameter rows named twice: {sorted(n for n in names if names.count(n) > 1)}")
    return {name: index for index, name in enumerate(names)}


ROW = parameter_rows()
NPARAM = len(ROW)

# global parameters of gp
G_MASS, G_IX, G_IY, G_IZ, G_COM, G_GRAV, G_HOME, G_LMIN, G_LMAX = 0, 1, 2, 3, 4, 5, 6, 7, 8
G_KSV, G_A1, G_A2, G_K1E, G_K2E, G_K1R, G_K2R, G_KI, G_R0 = 9, 10, 11, 12, 13, 14, 15, 16, 17
G_HYST, G_KSTOP, G_CSTOP, G_HYD_ON, G_H, G_MOTION_RULE = 18, 19, 20, 21, 22, 23
NGLOBAL = 24

# state vector y: pose, body velocity, spool position and rate, chamber pressure deviations (6 each)
Y_POSE, Y_NU, Y_SPOOL, Y_SPOOL_RATE, Y_P1, Y_P2 = 0, 6, 12, 18, 24, 30
NSTATE = 36


def fill_effect_rows(cp, effects) -> None:
    """Write every effect's config fields into its rows of cp (6 columns), its on-row 1 on the listed cylinders."""
    for name, spec in EFFECTS.items():
        effect = getattr(effects, name)
        for config_field, row in spec.plant_rows.items():
            for i, value in effect.per_cylinder(config_field).items():
                cp[ROW[row], i] = value
                if spec.on_row is not None:
                    cp[ROW[spec.on_row], i] = 1.0
