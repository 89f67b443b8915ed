"""Unmodelled effects: one module per effect of the registry (rig.effects), named after it (see docs/sim.md).

Each module holds the effect's sim physics: the compiled pieces of its hook (the point of action named in
its descriptor; sim_backend/effects/hooks.py lists each hook's pieces and composes them for the kernel),
and optionally complete_rows(cp), which fills the effect's derived parameter rows once its config rows are written.
"""
from __future__ import annotations

import importlib

from rig.effects import NAMES


def module(name: str):
    """The sim physics module of an effect of the registry."""
    return importlib.import_module(f"{__name__}.{name}")


def complete_rows(cp) -> None:
    """Let every effect fill its derived parameter rows (e.g. the second chamber's dead volume)."""
    for name in NAMES:
        complete = getattr(module(name), "complete_rows", None)
        if complete is not None:
            complete(cp)
