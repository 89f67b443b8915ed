"""`platformd ik` / `fk` / `--help` behave as the foundation issue fixes."""
import json

from controller.cli import main


def test_help_lists_subcommands(capsys):
    try:
        main(["--help"])
    except SystemExit as done:
        assert done.code == 0
    out = capsys.readouterr().out
    assert "ik " in out and "fk " in out


def test_ik_json(capsys):
    assert main(["ik", "--config", "config/sim.toml", "--pose", "0,0,0.01,2,0,0", "--deg"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"lengths_m", "stroke_m", "reachable", "violations"}
    assert len(out["lengths_m"]) == 6 and out["reachable"] is True


def test_ik_unreachable_pose_lists_violations(capsys):
    assert main(["ik", "--config", "config/sim.toml", "--pose", "0,0,0.5,0,0,0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reachable"] is False and len(out["violations"]) == 6


def test_fk_round_trip(capsys):
    main(["ik", "--config", "config/sim.toml", "--pose", "0.01,0.02,-0.01,0.03,0.02,-0.05"])
    lengths = json.loads(capsys.readouterr().out)["lengths_m"]
    assert main(["fk", "--config", "config/sim.toml", "--lengths", ",".join(map(repr, lengths))]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["pose"][5] + 0.05) < 1e-8 and out["residual_m"] < 1e-9 and out["iterations"] >= 1


def test_bad_pose_is_usage_error(capsys):
    assert main(["ik", "--config", "config/sim.toml", "--pose", "0,0,x"]) == 2
    assert "--pose" in capsys.readouterr().err
