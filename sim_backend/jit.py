"""numba's njit with the sim kernel's defaults: cached, and fast math without finite-math assumptions."""
from __future__ import annotations

from numba import njit as _njit

# Reassociation and contraction but no finite-math assumptions: models use +-inf bounds.
FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}


def njit(fn=None, **kwargs):
    """numba.njit with cache=True and fastmath=FAST unless given."""
    kwargs.setdefault("cache", True)
    kwargs.setdefault("fastmath", FAST)
    if fn is None:
        return lambda f: _njit(**kwargs)(f)
    return _njit(**kwargs)(fn)
