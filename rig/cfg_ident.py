"""Config schema of the [identification] section: SCM test signal and estimation (owned by identification)."""
from typing import Literal

from pydantic import Field, model_validator

from rig.base import Section


class IdentificationSection(Section):
    """SCM test signal played as the position reference under P control, and the default estimator."""

    amplitude_m: float = Field(0.02, gt=0, le=0.1, description="peak reference amplitude about mid-stroke, m")
    band_hz: tuple[float, float] = Field((0.1, 10.0), description="excited band, Hz")
    length_samples: int = Field(4096, ge=256, description="test signal period N, samples at the control rate")
    sweep_samples: int = Field(0, ge=0, description="TSP sweep length within the period, samples; 0 = 3/4 of length_samples")
    periods: int = Field(2, ge=2, description="periods played; the first is discarded")
    lead_in_s: float = Field(1.0, ge=0, description="hold at mid-stroke before the signal, s")
    signal: Literal["tsp", "multisine"] = Field("tsp", description="test signal: time-stretched pulse (paper) or odd random-phase multisine")
    limit_margin: float = Field(0.7, gt=0, le=1, description="fraction of the safety velocity/acceleration limits the signal may use")
    seed: int = Field(1, description="multisine phases")
    method: Literal["oe", "paper", "scm"] = Field("oe", description="estimator: switched output-error fit (default), the paper's pipeline, or plain SCM")
    window_s: float = Field(7.0, gt=0, description="rectangular time window of the pulse response (paper: 0-7 s), s")

    @model_validator(mode="after")
    def _sweep_fits(self):
        if self.sweep_samples > self.length_samples:
            raise ValueError("sweep_samples must not exceed length_samples")
        if not 0 < self.band_hz[0] < self.band_hz[1]:
            raise ValueError("band_hz must be (low, high) with 0 < low < high")
        return self

    @property
    def sweep_length(self) -> int:
        return self.sweep_samples or (3 * self.length_samples) // 4
