"""identification.parallel.map_fits: forked workers give the in-line results, in the names' order, each reported done."""
import numpy as np

from identification import parallel


def _fit_like(name: str) -> np.ndarray:
    rng = np.random.default_rng(len(name))
    a = rng.normal(size=(40, 5))
    return np.linalg.lstsq(a, a @ np.arange(5.0) + rng.normal(size=40), rcond=None)[0]


def test_forked_fits_equal_the_in_line_ones(monkeypatch):
    names = ["friction", "deadband", "delay", "load_bias", "saturation"]
    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "1")
    in_line_done = []
    in_line = parallel.map_fits(_fit_like, names, in_line_done.append)
    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "2")
    forked_done = []
    forked = parallel.map_fits(_fit_like, names, forked_done.append)
    assert list(forked) == names == list(in_line)
    assert sorted(forked_done) == sorted(names) and in_line_done == names
    for name in names:
        assert np.array_equal(forked[name], in_line[name])


def test_a_job_that_needs_this_process_state_sees_it_in_the_workers(monkeypatch):
    """The job is a closure over data the workers inherit by the fork (no pickling of the window sets)."""
    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "2")
    big = np.arange(1_000_000, dtype=float)
    out = parallel.map_fits(lambda k: float(big[::k].sum()), [1, 2, 3], lambda k: None)
    assert out == {k: float(big[::k].sum()) for k in (1, 2, 3)}


def test_worker_count_follows_the_environment(monkeypatch):
    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "3")
    assert parallel.worker_count() == 3
    monkeypatch.setenv("PLATFORMD_DIAGNOSE_WORKERS", "x")
    assert parallel.worker_count() >= 1
