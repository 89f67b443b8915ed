"""The identify-run test signal a rig config asks for: its SignalSpec and the reference played about mid-stroke."""
from __future__ import annotations

import numpy as np

from identification.signals import IdentifyReference, SignalError, SignalSpec, identify_reference
from rig.config import RigConfig


def signal_spec(cfg: RigConfig) -> SignalSpec:
    ident = cfg.identification
    return SignalSpec(rate_hz=cfg.controller.rate_hz, length_samples=ident.length_samples, sweep_samples=ident.sweep_length,
                      band_hz=tuple(ident.band_hz), amplitude_m=ident.amplitude_m,
                      velocity_limit_m_per_s=cfg.safety.velocity_limit_m_per_s,
                      acceleration_limit_m_per_s2=cfg.safety.acceleration_limit_m_per_s2,
                      limit_margin=ident.limit_margin, kind=ident.signal, seed=ident.seed)


def build_reference(cfg: RigConfig, cylinders: tuple[int, ...]) -> IdentifyReference:
    """Mid-stroke hold, the periods on the selected cylinders (others held), a final hold; the loop's approach move gets there."""
    mid = 0.5 * cfg.cylinders.stroke_m
    spec = signal_spec(cfg)
    room = min(mid - cfg.safety.stroke_margin_m, cfg.cylinders.stroke_m - cfg.safety.stroke_margin_m - mid)
    if cfg.identification.amplitude_m >= room:
        raise SignalError(f"identification.amplitude_m = {cfg.identification.amplitude_m} m does not fit the stroke about "
                          f"mid-stroke inside the safety margins (at most {room:.4f} m)")
    return identify_reference(spec, np.full(6, mid), mid, cylinders, cfg.identification.periods,
                              cfg.identification.lead_in_s, cfg.safety.home_speed_m_per_s)
