"""The paper's pre-processor (section 2.2, Fig. 3 steps 4-5): split the response at its centre line and fold.

Step 4: the centre line (datum) is the mean of the response over the analysed period; the response
minus it is split into the upper part (above) and the lower part (below). Step 5, upper part: each
lobe between two centre-line crossings rises (expansion) to its peak and then falls (retraction);
the falling part is removed and recovered by folding the rising part about the vertical axis
through the peak (its mirror image, stretched in time to the removed part's length), so only
expansion dynamics remain. Lower part likewise with the roles swapped: only retraction remains.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SplitResponse:
    """Pre-processor output over one period (about the centre line, m)."""

    centre_m: float
    upper: np.ndarray  # expansion-only signal, >= 0
    lower: np.ndarray  # retraction-only signal, <= 0
    kept_upper: np.ndarray  # bool: samples of `upper` that are measured (not recovered)
    kept_lower: np.ndarray


def lobes(x: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index ranges of the runs where x > 0."""
    inside = np.concatenate([[False], x > 0, [False]])
    edges = np.flatnonzero(np.diff(inside.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2]))


def fold_lobe(segment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the rise to the peak, replace the fall by the time-mirrored rise; returns (signal, kept mask)."""
    peak = int(np.argmax(segment))
    rise = segment[:peak + 1]
    fall_len = len(segment) - peak - 1
    out = segment.astype(float).copy()
    kept = np.ones(len(segment), bool)
    if fall_len > 0:
        # mirrored rise starts at the peak and ends where the rise began (the centre line side)
        mirrored = rise[::-1]
        src = np.linspace(0.0, len(mirrored), fall_len + 1)[1:]
        out[peak + 1:] = np.interp(src, np.arange(len(mirrored) + 1), np.append(mirrored, 0.0))
        kept[peak + 1:] = False
    return out, kept


def fold_part(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Apply fold_lobe to every positive lobe of x; zero elsewhere."""
    out = np.zeros(len(x))
    kept = np.zeros(len(x), bool)
    for lo, hi in lobes(x):
        out[lo:hi], kept[lo:hi] = fold_lobe(x[lo:hi])
    return out, kept


def preprocess(response: np.ndarray, centre: float | None = None) -> SplitResponse:
    """Split one period of the measured response into its expansion-only and retraction-only parts."""
    response = np.asarray(response, float)
    centre = float(np.mean(response)) if centre is None else float(centre)
    x = response - centre
    # the period is circular: start it at a centre-line crossing so no lobe is cut at the edges
    shift = first_crossing(x)
    x = np.roll(x, -shift)
    upper, kept_upper = fold_part(x)
    lower_neg, kept_lower = fold_part(-x)
    back = [np.roll(a, shift) for a in (upper, -lower_neg, kept_upper, kept_lower)]
    return SplitResponse(centre, *back)


def first_crossing(x: np.ndarray) -> int:
    """Index of the first sample after a sign change of x (0 if it never changes sign)."""
    change = np.flatnonzero(np.diff(np.sign(x)) != 0)
    return int(change[0]) + 1 if len(change) else 0
