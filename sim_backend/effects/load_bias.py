"""load_bias: an unmodelled constant force F_b along the leg (payload offset, spring, hose pull); + pushes outwards."""
from __future__ import annotations


def force_per_cylinder(effect) -> dict[int, float]:
    """{cylinder index: force N} from a [sim.effects.load_bias] table."""
    return effect.per_cylinder("force_n")
