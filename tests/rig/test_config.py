"""rig.toml loading: shipped configs validate; bad input names file, line, key path; exit code 2 from the CLI."""
from pathlib import Path

import pytest

from controller.cli import main
from rig.config import ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("path", sorted((ROOT / "config").glob("*.toml")), ids=lambda p: p.name)
def test_shipped_configs_load(path):
    cfg = load_config(path)
    assert cfg.controller.rate_hz > 0


def test_syntax_error_names_file_line_and_column(tmp_path):
    bad = tmp_path / "rig.toml"
    bad.write_text("[controller]\nrate_hz = 100\n[safety\n")
    with pytest.raises(ConfigError) as err:
        load_config(bad)
    assert str(bad) in str(err.value) and "line 3" in str(err.value) and "column" in str(err.value)


def test_wrong_type_names_key_path_value_and_expectation():
    with pytest.raises(ConfigError) as err:
        parse_config("[controller]\n\nrate_hz = 'fast'\n", "rig.toml")
    text = str(err.value)
    assert "rig.toml:3:" in text and "controller.rate_hz" in text and "'fast'" in text and "Hz" in text


def test_out_of_range_value():
    with pytest.raises(ConfigError, match=r"payload.mass_kg = -5.0: Input should be greater than 0"):
        parse_config("[payload]\nmass_kg = -5.0\n")


def test_unknown_key_suggests_the_right_one():
    with pytest.raises(ConfigError, match=r"safety.stroke_margn_m: unknown key; did you mean 'stroke_margin_m'"):
        parse_config("[safety]\nstroke_margn_m = 0.01\n")


def test_nested_array_of_tables_path():
    text = "[controller.smc]\n" + "[[controller.smc.cylinder]]\n" * 2 + "c_per_s = -1\n" + "[[controller.smc.cylinder]]\n" * 4
    with pytest.raises(ConfigError, match=r"controller.smc.cylinder\[1\].c_per_s = -1"):
        parse_config(text)


def test_cli_bad_config_exits_2_without_traceback(tmp_path, capsys):
    bad = tmp_path / "rig.toml"
    bad.write_text("[controler]\nrate_hz = 100\n")
    assert main(["ik", "--config", str(bad), "--pose", "0,0,0,0,0,0"]) == 2
    err = capsys.readouterr().err
    assert "did you mean 'controller'" in err and "Traceback" not in err


def test_missing_config_file_exits_2(capsys):
    assert main(["--config", "/nonexistent/rig.toml"]) == 2
    assert "cannot read config" in capsys.readouterr().err


def test_config_doc_is_current():
    from rig.config_doc import render

    assert (ROOT / "docs" / "config.md").read_text() == render(), "regenerate: python -m rig.config_doc > docs/config.md"
