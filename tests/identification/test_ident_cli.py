"""`platformd identify`: --from-log on a CSV another tool wrote, end to end on the sim, bad input -> exit 2."""
import json
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from identification.signals import SignalSpec, multisine_period, smooth_ramp
from identification.synthetic import simulate_nominal_rig

DIRECTION_KEYS = {"wn", "zeta", "M_TL", "C_TL", "wn_std", "zeta_std"}


def foreign_csv(path, period=1500, periods=3):
    """Another tool's log: odd multisine of its own length and scale, no period/lead-in stated, cylinders 2 and 5, extra column."""
    spec = SignalSpec(length_samples=period, amplitude_m=0.012, kind="multisine", seed=5, band_hz=(0.2, 8.0))
    one = multisine_period(spec)
    lead = np.concatenate([smooth_ramp(0.10, 0.14, 200), np.full(150, 0.14)])
    ref = np.concatenate([lead, 0.14 + np.tile(one, periods), np.full(100, 0.14)])
    truth = {2: ((15.0, 0.58), (13.0, 0.66)), 5: ((16.5, 0.65), (14.0, 0.72))}
    cols = {}
    for c, (e, r) in truth.items():
        pos, u = simulate_nominal_rig(ref[:, None], e, r, 30.0, noise_m=4e-5, seed=c)
        cols[c] = (ref, pos[:, 0], u[:, 0])
    t = np.arange(len(ref)) / 100.0
    lines = ["# format: platform-log-csv/1", "# rate_hz: 100", "# controller: p", "# kp_v_per_m: 30", "# signal: odd-multisine",
             "t,ref_2,pos_2,u_2,temperature,ref_5,pos_5,u_5"]
    for k in range(len(t)):
        lines.append(",".join(f"{v:.9g}" for v in (t[k], *[x[k] for x in cols[2]], 40.0, *[x[k] for x in cols[5]])))
    path.write_text("\n".join(lines) + "\n")
    return truth


def test_from_log_on_a_foreign_csv(tmp_path, capsys):
    truth = foreign_csv(tmp_path / "other.csv")
    out = tmp_path / "ident"
    assert main(["identify", "--from-log", str(tmp_path / "other.csv"), "--out", str(out)]) == 0
    doc = json.loads((out / "identification.json").read_text())
    assert doc["kp_v_per_m"] == 30 and doc["method"] == "oe"
    assert [c["cylinder"] for c in doc["cylinders"]] == [2, 5]
    for entry in doc["cylinders"]:
        assert set(entry) == {"cylinder", "expansion", "retraction", "fit_rms_m"}
        for d, (wn, zeta) in zip(("expansion", "retraction"), truth[entry["cylinder"]]):
            assert set(entry[d]) == DIRECTION_KEYS
            assert entry[d]["wn"] == pytest.approx(wn, rel=0.005)
            assert entry[d]["zeta"] == pytest.approx(zeta, rel=0.01)
    assert (out / "report.html").exists() and len(list(out.glob("fig*.png"))) == 7
    assert "estimating cylinders 2,5" in capsys.readouterr().err


def test_identify_end_to_end_on_the_sim(tmp_path):
    config = tmp_path / "short.toml"
    config.write_text('name = "sim"\n[boards]\ntransport = "sim"\n[identification]\nlength_samples = 1024\nperiods = 2\n'
                      f'[logging]\ndir = "{tmp_path}/runs"\n')
    out = tmp_path / "ident"
    assert main(["identify", "--config", str(config), "--cylinders", "1,3", "--out", str(out), "--method", "paper"]) == 0
    doc = json.loads((out / "identification.json").read_text())
    assert doc["method"] == "paper" and [c["cylinder"] for c in doc["cylinders"]] == [1, 3]
    for entry in doc["cylinders"]:
        for d in ("expansion", "retraction"):
            assert 5 < entry[d]["wn"] < 40 and 0.1 < entry[d]["zeta"] < 2 and entry[d]["M_TL"] > 0
    assert list((out / "log").iterdir()), "the run log is kept beside the result"


@pytest.mark.parametrize("argv, message", [
    (["identify", "--from-log", "/nonexistent/log.csv", "--out", "x"], "no such file"),
    (["identify", "--config", "config/sim.toml", "--cylinders", "1,7"], "--cylinders"),
    (["identify", "--out", "x"], "--config"),
    (["identify", "--from-log", str(Path(__file__).resolve().parents[1] / "logs" / "sim-demo.arrows"), "--out", "x"], "P control"),
])
def test_bad_input_exits_2(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path) if argv[1] != "--config" else None
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_csv_without_kp_takes_it_from_the_commands(tmp_path, capsys):
    """No controller or Kp line: the commands follow u = Kp (ref - pos), so Kp comes from the data, said so."""
    truth = foreign_csv(tmp_path / "other.csv")
    text = (tmp_path / "other.csv").read_text().replace("# controller: p\n# kp_v_per_m: 30\n", "")
    (tmp_path / "anon.csv").write_text(text)
    assert main(["identify", "--from-log", str(tmp_path / "anon.csv"), "--out", str(tmp_path / "o")]) == 0
    doc = json.loads((tmp_path / "o" / "identification.json").read_text())
    assert doc["kp_v_per_m"] == pytest.approx(30.0, rel=1e-3)
    assert doc["cylinders"][0]["expansion"]["wn"] == pytest.approx(truth[2][0][0], rel=0.005)
    assert "inferred Kp = 30" in capsys.readouterr().err


def test_csv_whose_commands_follow_no_p_law_needs_a_config(tmp_path, capsys):
    foreign_csv(tmp_path / "other.csv")
    lines = (tmp_path / "other.csv").read_text().replace("# controller: p\n# kp_v_per_m: 30\n", "").splitlines()
    rng = np.random.default_rng(3)
    for k in range(4, len(lines)):  # commands of some other law: the logged u no longer follows ref - pos
        fields = lines[k].split(",")
        fields[3] = f"{float(fields[3]) + rng.normal(0, 0.5):.6g}"
        fields[7] = f"{float(fields[7]) + rng.normal(0, 0.5):.6g}"
        lines[k] = ",".join(fields)
    (tmp_path / "anon.csv").write_text("\n".join(lines) + "\n")
    assert main(["identify", "--from-log", str(tmp_path / "anon.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "kp_v_per_m" in capsys.readouterr().err and not (tmp_path / "o" / "identification.json").exists()


def test_from_log_on_the_committed_identify_run(tmp_path):
    """The recorded identify run of tests/logs (run-log format, segments, stated period)."""
    log = Path(__file__).resolve().parents[1] / "logs" / "identify-tsp.arrows"
    assert main(["identify", "--from-log", str(log), "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "identification.json").read_text())
    assert [c["cylinder"] for c in doc["cylinders"]] == [1, 2, 3, 4, 5, 6]
    for entry in doc["cylinders"]:
        assert entry["fit_rms_m"] < 3e-4
        assert entry["expansion"]["wn_std"] > 0 and entry["expansion"]["M_TL"] > 0
