"""The README's HIL recipe for CAN, run as written (sim-boards in the background, the host at once, no sleep), ends SAFE 3 times in a row."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from hil_runs import CFG, HilRun, describe, machine_stall  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
STARTUP_S = 1.0  # a fault this early is the start-up race the self-check closes: never excused by a stall


def readme_recipe(config: str) -> list[str]:
    """The README's lines for `config`: from `platformd sim-boards --config CONFIG &` through its `kill %1`."""
    lines = [line.split("#")[0].strip() for line in (ROOT / "README.md").read_text(encoding="utf-8").splitlines()]
    start = lines.index(f"platformd sim-boards --config {config} &")
    end = lines.index("kill %1", start)
    return lines[start : end + 1]


def run_recipe(workdir: Path, recipe: list[str]) -> HilRun:
    """The recipe's lines in a bash of their own in workdir (config/ linked there), sim-boards' stderr kept."""
    workdir.mkdir(parents=True)
    (workdir / "config").symlink_to(ROOT / "config")
    boards_line, *rest = recipe
    script = "\n".join([f"{boards_line[:-1].strip()} 2> boards.err &", *rest, "wait"])
    env = dict(os.environ, PATH=f"{ROOT / '.venv' / 'bin'}{os.pathsep}{os.environ['PATH']}")
    done = subprocess.run(["bash", "-c", script], cwd=workdir, env=env, capture_output=True, text=True, timeout=90)
    summary_path = workdir / "s-can.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    boards_err = (workdir / "boards.err").read_text() if (workdir / "boards.err").exists() else ""
    return HilRun(0 if summary.get("final_state") == "SAFE" else 1, summary, done.stderr, boards_err, workdir)


def early_fault(run: HilRun) -> bool:
    rate = CFG["can"].controller.rate_hz
    return any(f["tick"] < STARTUP_S * rate for f in run.summary.get("faults", []))


def test_recipe_lines_are_the_ones_the_readme_shows():
    assert readme_recipe("config/hil-can.toml") == [
        "platformd sim-boards --config config/hil-can.toml &",
        "platformd --config config/hil-can.toml --duration 10 --summary-json s-can.json",
        "kill %1",
    ]


def test_can_recipe_as_written_ends_safe_three_times_in_a_row(tmp_path):
    recipe = readme_recipe("config/hil-can.toml")
    for attempt in range(1, 4):
        run = run_recipe(tmp_path / f"run{attempt}", recipe)
        assert "self-check passed" in run.boards_err, describe(run)
        if run.summary.get("final_state") != "SAFE" and not early_fault(run) and (stall := machine_stall(run, "can")):
            warnings.warn(f"HIL recipe run {attempt}: {stall}; run repeated")  # two busy cores, not the start-up
            run = run_recipe(tmp_path / f"run{attempt}-again", recipe)
        assert run.summary.get("final_state") == "SAFE" and run.summary["faults"] == [], describe(run)
