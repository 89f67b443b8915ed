"""The layering as a checked rule: every import-linter contract in pyproject.toml holds (imports inside functions count)."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def lint_imports_command() -> list[str]:
    """The lint-imports console script of this interpreter's environment (the `test` extra installs it)."""
    script = shutil.which("lint-imports", path=str(Path(sys.executable).parent)) or shutil.which("lint-imports")
    if script is None:
        pytest.fail("lint-imports not found: install the test extra (pip install -e '.[test]'), which brings import-linter")
    return [script, "--no-cache"]  # no cache directory written into the tree


def broken_part(report: str) -> str:
    """The report from its 'Broken contracts' section on (the arrows that break each contract), else all of it."""
    head, marker, tail = report.partition("Broken contracts")
    return marker + tail if marker else report


def test_imports_follow_the_layers():
    wide = {**os.environ, "COLUMNS": "200"}  # one line a contract name and an arrow in the report
    run = subprocess.run(lint_imports_command(), cwd=ROOT, env=wide, capture_output=True, text=True, timeout=300)
    if run.returncode != 0:
        pytest.fail("an import runs against the layering (docs/contributing.md); move the code down a layer or the "
                    "import up, never loosen the contract:\n" + broken_part(run.stdout) + run.stderr, pytrace=False)
