"""Pose files with NaN, jumps or out-of-workspace poses are rejected before motion with the line / time and leg."""
import numpy as np
import pytest

from controller.cli import main
from controller.trajectory import TrajectoryError, configured_reference, preflight
from rig.config import parse_config


def pose_file(tmp_path, rows, header=True):
    path = tmp_path / "poses.csv"
    lines = ["t,u,v,w,alpha,beta,gamma"] if header else []
    lines += [",".join(str(x) for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text(f"[trajectory]\nkind = 'file'\nfile = '{path.name}'\nduration_s = 10\n[logging]\ndir = '{tmp_path}'\n")
    return cfg_path


def smooth_rows(n=50, heave=0.02):
    t = np.linspace(0, 4, n)
    return [[ti, 0, 0, heave * np.sin(np.pi * ti / 4) ** 2, 0, 0, 0] for ti in t]


def test_smooth_file_is_accepted_and_interpolated(tmp_path):
    from rig.config import load_config
    cfg = load_config(pose_file(tmp_path, smooth_rows()))
    ref = configured_reference(cfg)
    preflight(cfg, ref)
    assert ref.t[-1] == pytest.approx(4.0) and np.isfinite(ref.vel).all()


def test_nan_is_rejected_with_line_and_column(tmp_path, capsys):
    rows = smooth_rows()
    rows[10][4] = float("nan")
    assert main(["--config", str(pose_file(tmp_path, rows))]) == 2
    err = capsys.readouterr().err
    assert "poses.csv:12: column 5 is not finite" in err and "Traceback" not in err


def test_jump_is_rejected_before_motion(tmp_path, capsys):
    rows = smooth_rows()
    for row in rows[25:]:
        row[3] += 0.05  # a 50 mm heave step between two samples
    assert main(["--config", str(pose_file(tmp_path, rows))]) == 2
    err = capsys.readouterr().err
    assert "trajectory rejected before motion" in err and "velocity" in err and "leg 1" in err
    assert not list(tmp_path.glob("*.arrows")), "no log: nothing was started"


def test_out_of_workspace_pose_is_rejected(tmp_path, capsys):
    assert main(["--config", str(pose_file(tmp_path, smooth_rows(heave=0.4)))]) == 2
    assert "outside the soft limits" in capsys.readouterr().err


def test_non_increasing_time_is_rejected(tmp_path, capsys):
    rows = smooth_rows()
    rows[5][0] = rows[4][0]
    assert main(["--config", str(pose_file(tmp_path, rows))]) == 2
    assert "poses.csv:7: time" in capsys.readouterr().err


def test_missing_file(tmp_path, capsys):
    cfg = tmp_path / "rig.toml"
    cfg.write_text("[trajectory]\nkind = 'file'\nfile = 'nope.csv'\n")
    assert main(["--config", str(cfg)]) == 2
    assert "cannot read pose file" in capsys.readouterr().err
