"""identify with fewer than six cylinders warns once, before motion, how to read a leg identified alone; with all six it does not."""
import json

import pytest

import controller.identify_job as identify_job
from rig.config import parse_config

SHORT = ('name = "sim"\n[boards]\ntransport = "sim"\n[identification]\nlength_samples = 256\nperiods = 2\nlead_in_s = 0.2\n'
         '[logging]\ndir = "{runs}"\n')


class Moved(Exception):
    """Raised in place of the run: nothing after this point has moved."""


def short_config(tmp_path):
    return parse_config(SHORT.format(runs=tmp_path / "runs"), "short.toml")


def test_warning_names_the_modes_and_how_to_read_the_result():
    text = identify_job.fewer_than_six_warning((1,))
    assert text.startswith("identify: WARNING: cylinders 1 ")
    for part in ("9.3", "15", "heave", "SMC", "test-stand", "--cylinders 1,2,3,4,5,6"):
        assert part in text, part
    assert identify_job.fewer_than_six_warning((1, 2, 3, 4, 5, 6)) == ""
    assert identify_job.fewer_than_six_warning((6, 5, 4, 3, 2, 1)) == ""
    assert "other 4 hold" in identify_job.fewer_than_six_warning((1, 3))


@pytest.mark.parametrize("cylinders, warned", [((1,), True), ((1, 2, 3, 4, 5, 6), False)])
def test_warning_comes_once_before_motion(cylinders, warned, tmp_path, monkeypatch, capsys):
    def no_motion(*args, **kwargs):
        raise Moved
    monkeypatch.setattr(identify_job, "run_offline", no_motion)
    with pytest.raises(Moved):
        identify_job.run_identify(short_config(tmp_path), cylinders, tmp_path / "ident", "oe")
    err = capsys.readouterr().err
    assert err.count("WARNING") == (1 if warned else 0)
    if warned:
        assert err.index("WARNING") < err.index("playing the test signal")


def test_a_real_single_leg_run_warns_and_still_identifies(tmp_path, capsys):
    out = tmp_path / "ident"
    doc = identify_job.run_identify(short_config(tmp_path), (1,), out, "oe")
    err = capsys.readouterr().err
    assert err.count("identify: WARNING: cylinders 1 move while the other 5 hold") == 1
    assert [c["cylinder"] for c in doc["cylinders"]] == [1]
    assert json.loads((out / "identification.json").read_text())["cylinders"][0]["cylinder"] == 1
