"""numba's njit when numba is installed, else a no-op decorator (same results, much slower)."""
from __future__ import annotations

try:
    from numba import njit as _njit

    # Reassociation and contraction but no finite-math assumptions: the nominal model uses +-inf bounds.
    FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}

    def njit(fn=None, **kwargs):
        kwargs.setdefault("cache", True)
        kwargs.setdefault("fastmath", FAST)
        if fn is None:
            return lambda f: _njit(**kwargs)(f)
        return _njit(**kwargs)(fn)

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only without numba

    def njit(fn=None, **kwargs):
        if fn is None:
            return lambda f: f
        return fn

    HAVE_NUMBA = False
