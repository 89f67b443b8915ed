"""A normal run on the simulated platform writes a run log that the reader and replay accept."""
from pathlib import Path

import numpy as np

from controller.commands.replay import replay
from controller.job import run_offline
from rig.config import load_config, merge_tables, parse_config
from runlog.reader import read_log

SIM_TOML = Path(__file__).resolve().parents[2] / "config" / "sim.toml"


def test_sim_run_writes_a_log_that_reads_back_and_replays(tmp_path, capsys):
    base = load_config(SIM_TOML)
    cfg = parse_config(SIM_TOML.read_text(), base.source, merge_tables({}, {"trajectory": {"duration_s": 1.0}}))
    result = run_offline(cfg, log_dir=str(tmp_path))
    assert f"log: {result.log_path}" in capsys.readouterr().out
    assert result.summary["log_path"] == result.log_path
    log = read_log(tmp_path)
    assert str(log.path) == result.log_path and log.n_ticks == result.summary["ticks"]
    assert log.metadata["config"] == merge_tables(cfg.raw, {"logging": {"dir": str(tmp_path)}})
    assert log.controller == cfg.controller.law
    assert np.ptp(log.pos(1)) > 0.001  # the platform moved
    assert replay(log).mismatches == 0
