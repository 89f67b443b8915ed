"""`platformd plot` writes a PNG for a run log and for a CSV (identification layout included)."""
import numpy as np

from controller.cli import main
from runlog.csvlog import FORMAT


def write_identify_csv(path, n=200):
    t = np.arange(n) / 100.0
    ref = 0.15 + 0.01 * np.sign(np.sin(2 * np.pi * t))
    pos = 0.15 + 0.008 * np.sin(2 * np.pi * t - 0.5)
    u = 25.0 * (ref - pos)
    lines = [f"# format: {FORMAT}", "# rate_hz: 100", "# controller: p", "# kp_v_per_m: 25", "# signal: scm",
             "t,ref_2,pos_2,u_2"] + [f"{a!r},{b!r},{c!r},{d!r}" for a, b, c, d in zip(t.tolist(), ref.tolist(), pos.tolist(), u.tolist())]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_plot_of_identification_csv_writes_png(tmp_path, capsys):
    source = write_identify_csv(tmp_path / "ident.csv")
    out = tmp_path / "fig.png"
    assert main(["plot", str(source), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000
    assert f"plot: {out}" in capsys.readouterr().out


def test_plot_default_output_is_beside_the_log(tmp_path):
    source = write_identify_csv(tmp_path / "ident.csv")
    assert main(["plot", str(source)]) == 0
    assert (tmp_path / "ident.png").exists()


def test_plot_of_missing_log_exits_2(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "none.arrows")]) == 2
    assert "no such file" in capsys.readouterr().err
