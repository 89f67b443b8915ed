"""Config schema of the [sim] section: plant physics, sensors, unmodelled effects (owned by sim_backend)."""
from pydantic import Field

from rig.base import Section


class SimSection(Section):
    """Simulated plant: integration step, seed; physics and effects extend this model."""

    seed: int = Field(0, description="random seed; runs are deterministic for a given seed")
    dt_s: float = Field(0.001, gt=0, le=0.01, description="integration step, s")
