"""Marks the tests that run a live loop, a wire or a real-time budget as `realtime`: `make test` runs them one at a time.

The rest runs beside them on every core (pytest-xdist) at nice 19 (scripts/run_tests.sh). A live loop beside a
CPU-bound diagnosis at the same priority on a two-core machine misses its 10 ms ticks and the boards' 30 ms watchdog,
which is a fact about the machine, not about the code under test; at the lowest priority the CPU-bound tests take
only the time the loops leave.
"""
from __future__ import annotations

from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REALTIME = (  # directories and files, relative to tests/
    "hal", "reliability/test_faults_can.py", "reliability/test_faults_serial.py", "reliability/test_faults_sim.py",
    "reliability/test_hil_recipe.py", "reliability/test_host_gone.py", "reliability/test_link_noise.py",
    "reliability/test_soak_short.py", "reliability/test_startup_link.py", "console", "controller",
    "identification/test_ident_hil.py", "runlog/test_runlog_sigkill.py", "runlog/test_writer_slots.py",
)


def _is_realtime(path: Path) -> bool:
    relative = path.resolve().relative_to(TESTS).as_posix()
    return any(relative == entry or relative.startswith(entry + "/") for entry in REALTIME)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if _is_realtime(Path(str(item.path))):
            item.add_marker(pytest.mark.realtime)
