"""The paper's pre-processor: upper part rises as measured then falls as its mirror, lower part likewise."""
import numpy as np

from identification.preprocess import lobes, preprocess


def asymmetric_wave(n=3000):
    """Lobes that rise slowly and fall fast (like a cylinder expanding slower than it retracts)."""
    t = np.arange(n) / 100.0
    phase = 2 * np.pi * 0.4 * t
    return 0.01 * np.sin(phase + 0.6 * np.sin(phase)) + 0.002


def test_parts_are_monotone_where_they_should_be():
    x = asymmetric_wave()
    split = preprocess(x)
    for part, sign, kept in ((split.upper, 1, split.kept_upper), (-split.lower, -1, split.kept_lower)):
        assert np.all(part >= 0)
        checked = 0
        for lo, hi in lobes(part):
            seg, keep = part[lo:hi], kept[lo:hi]
            peak = int(np.argmax(seg))
            if lo == 0 or hi == len(part):
                continue  # lobes cut by the record edge are rolled in by the circular shift
            assert np.all(np.diff(seg[:peak + 1]) >= -1e-15), "kept part rises"
            assert np.all(np.diff(seg[peak:]) <= 1e-15), "recovered part falls"
            assert keep[:peak + 1].all() and not keep[peak + 1:].any()
            checked += 1
        assert checked >= 10


def test_kept_samples_are_the_measured_ones_and_recovered_mirror_them():
    x = asymmetric_wave()
    split = preprocess(x)
    centred = x - split.centre_m
    assert np.allclose(split.upper[split.kept_upper], centred[split.kept_upper])
    assert np.allclose(split.lower[split.kept_lower], centred[split.kept_lower])
    # a recovered fall spans the same values as the rise it mirrors
    lo, hi = lobes(split.upper)[2]
    seg = split.upper[lo:hi]
    peak = int(np.argmax(seg))
    assert seg[peak + 1:].max() <= seg[peak] and seg[-1] <= seg[:peak + 1].min() + 1e-12


def test_upper_and_lower_never_overlap():
    split = preprocess(asymmetric_wave())
    assert not np.any((split.upper != 0) & (split.lower != 0))
