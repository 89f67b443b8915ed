"""Config schema of the [identification] section: SCM test signal and estimation (owned by identification)."""
from pydantic import Field

from rig.base import Section


class IdentificationSection(Section):
    """SCM test signal played as the position reference under P control."""

    amplitude_m: float = Field(0.02, gt=0, le=0.1, description="peak reference amplitude about mid-stroke, m")
    band_hz: tuple[float, float] = Field((0.1, 10.0), description="excited band, Hz")
    length_samples: int = Field(4096, ge=256, description="test signal period N, samples at the control rate")
    periods: int = Field(2, ge=2, description="periods played; the first is discarded")
    lead_in_s: float = Field(1.0, ge=0, description="hold at mid-stroke before the signal, s")
