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


def keyed(key: int):
    """Decorator of a factory `make(key) -> njit function` whose function reads `key` in its body.

    numba's cache key holds a function's bytecode and its closure's cell contents, not the functions it
    calls: a function closing over `key` gets one cached build per key (the effects' hook composition,
    sim_backend.effects.hooks.KEY) instead of stale code after the composition changed. The functions it
    calls must stay module globals: a closure over a compiled function never hits the cache.
    """
    return lambda make: make(key)
