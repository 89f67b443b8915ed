"""The simulated rig behind the HAL: full plant, nominal model, effects, sim backend (see docs/sim.md)."""
