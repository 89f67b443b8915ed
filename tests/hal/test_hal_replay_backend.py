"""transport = "replay": the unchanged daemon runs on committed raw traffic; a changed gain shows as frame mismatches."""
from pathlib import Path

import pytest

from controller.job import execute
from controller.trajectory import configured_reference
from rig.config import config_from_dict, merge_tables
from runlog.reader import read_log

LOGS = Path(__file__).resolve().parents[1] / "logs"


def replay_config(name: str, tmp_path, extra: dict | None = None):
    log = read_log(LOGS / f"{name}.arrows")
    raw = merge_tables(log.metadata["config"], {"boards": {"transport": "replay", "replay_log": str(LOGS / f"{name}.arrows")},
                                                "logging": {"dir": str(tmp_path), "raw_traffic": False}})
    return config_from_dict(merge_tables(raw, extra or {}), "replay")


@pytest.mark.parametrize("name", ["hil-serial", "hil-can"])
def test_daemon_on_recorded_traffic_sends_the_recorded_frames(name, tmp_path):
    cfg = replay_config(name, tmp_path)
    result = execute(cfg, configured_reference(cfg), realtime=False, status=False)
    replay = result.summary["link"]["replay"]
    assert result.summary["final_state"] == "SAFE"
    assert replay["frames_written"] == replay["frames_recorded"] > 500
    assert replay["frame_mismatches"] == 0
    assert read_log(result.log_path).n_ticks == read_log(LOGS / f"{name}.arrows").n_ticks


def test_changed_gain_changes_the_wire(tmp_path):
    cfg = replay_config("hil-serial", tmp_path, {"controller": {"smc": {"boundary_layer_m_per_s": 0.05}}})
    result = execute(cfg, configured_reference(cfg), realtime=False, status=False)
    assert result.summary["link"]["replay"]["frame_mismatches"] > 0


def test_replay_without_log_is_a_clear_error(tmp_path):
    from hal.backend import BackendError
    from controller.backends import make_backend
    from rig.config import parse_config

    with pytest.raises(BackendError, match="needs boards.replay_log"):
        make_backend(parse_config("[boards]\ntransport = 'replay'\n"))
