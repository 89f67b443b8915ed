"""Unmodelled effects: one module per effect name of the sim-to-real vocabulary (see docs/sim.md)."""

NAMES = ("friction", "deadband", "valve_dynamics", "delay", "compressibility", "saturation", "backlash", "load_bias")
