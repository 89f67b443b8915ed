"""The diagnosis candidates' 1-DOF forms: one module per effect of the registry (rig.effects), named after it.

Each module holds FORM, an instance of a base.Form subclass that overrides the points of the window
simulation (identification/diagnosis/model.simulate) where its effect acts: base.POINTS lists which
points go with the effect's hook.
"""
from __future__ import annotations

import importlib

from rig.effects import NAMES


def module(name: str):
    """The diagnosis form module of an effect of the registry."""
    return importlib.import_module(f"{__name__}.{name}")


def forms() -> dict:
    """{effect name: its Form}, in registry order."""
    return {name: module(name).FORM for name in NAMES}
