"""Independent fits side by side: one forked process per core, each fitting whole jobs, results as in line."""
from __future__ import annotations

import multiprocessing
import os
from typing import Callable

# The job of the forked workers: set before the pool forks, so the window sets reach them without pickling.
_JOB: Callable[[str], object] | None = None


def _run(name: str):
    return name, _JOB(name)


def worker_count() -> int:
    """Cores this process may use (the diagnosis' fits are independent); PLATFORMD_DIAGNOSE_WORKERS=1 runs in line."""
    wanted = os.environ.get("PLATFORMD_DIAGNOSE_WORKERS")
    available = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, int(wanted)) if wanted and wanted.isdigit() else available


def map_fits(job: Callable[[str], object], names: list, done: Callable[[str], None] | None = None) -> dict:
    """{name: job(name)} for every name, in forked worker processes where there is more than one core.

    Each fit is the same computation in a worker as in line (the worker is a copy of this process), so the
    results do not depend on the number of workers. done(name) is called as each finishes."""
    global _JOB
    done = done or (lambda name: None)
    workers = min(worker_count(), len(names))
    if workers <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        out = {}
        for name in names:
            out[name] = job(name)
            done(name)
        return out
    _JOB = job
    try:
        with multiprocessing.get_context("fork").Pool(workers) as pool:
            out = {}
            for name, result in pool.imap_unordered(_run, names):
                out[name] = result
                done(name)
    finally:
        _JOB = None
    return {name: out[name] for name in names}
