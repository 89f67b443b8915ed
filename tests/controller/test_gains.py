"""`platformd gains` reproduces the paper's Table 4 from Table 3 and finds Table 5's beta_21 violation."""
import json
from pathlib import Path

import pytest

from controller.cli import main


IDENT = Path(__file__).parent / "data" / "table3_identification.json"
TABLE4 = [  # tables.json table4 with the c_4 retraction typo (1.4) read as 21.4
    {"expansion": (21.6, -3.2889, 2.2727, 0.1054), "retraction": (21.1, -3.2140, 3.0303, 0.1435)},
    {"expansion": (21.3, -2.7701, 2.3026, 0.1082), "retraction": (20.8, -2.3669, 3.0769, 0.1479)},
    {"expansion": (21.3, -2.7701, 2.3026, 0.1082), "retraction": (21.1, -3.2140, 3.0303, 0.1435)},
    {"expansion": (21.6, -3.2889, 2.2727, 0.1054), "retraction": (21.4, -4.0098, 2.9851, 0.1392)},
    {"expansion": (21.9, -3.7804, 2.2436, 0.1027), "retraction": (21.4, -4.0098, 2.9851, 0.1392)},
    {"expansion": (21.3, -2.7701, 2.3026, 0.1082), "retraction": (20.8, -2.3669, 3.0769, 0.1479)},
]


def gains_json(capsys, ident=IDENT, config="config/paper.toml"):
    assert main(["gains", "--ident", str(ident), "--config", config, "--json"]) == 1  # Table 5 violates beta_21
    return json.loads(capsys.readouterr().out)


def test_reproduces_table4_within_one_percent(capsys):
    out = gains_json(capsys)
    for row, expected in zip(out["cylinders"], TABLE4):
        for direction, values in expected.items():
            got = row[direction]
            for key, want in zip(("c_max", "alpha_limit", "beta_limit", "gamma_limit"), values):
                assert got[key] == pytest.approx(want, rel=0.01), (row["cylinder"], direction, key)


def test_finds_table5_beta21_violation_and_nothing_else(capsys):
    out = gains_json(capsys)
    found = {(r["cylinder"], d): r[d]["violations"] for r in out["cylinders"] for d in ("expansion", "retraction") if r[d]["violations"]}
    assert found == {(1, "retraction"): ["beta_2 = 3.0 must be > 3.0303"]}


def test_k_ksv_follows_from_tables_3_and_4(capsys):
    out = gains_json(capsys)
    c1 = out["cylinders"][0]
    # Eq. 21 inverted: K Ksv = M_TL wn^2 / Kp with Table 3's M_TL
    assert c1["expansion"]["M_TL"] * 15.4**2 / 25 == pytest.approx(878.8, rel=0.005)
    assert c1["retraction"]["M_TL"] * 13.2**2 / 25 == pytest.approx(630.3, rel=0.005)


def test_bad_identification_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "identification.json"
    bad.write_text('{"cylinders": [{"cylinder": 1, "expansion": {"wn": -3, "zeta": 0.7}, "retraction": {"wn": 13, "zeta": 0.8}}]}')
    assert main(["gains", "--ident", str(bad), "--config", "config/paper.toml"]) == 2
    assert "cylinders[0].expansion.wn" in capsys.readouterr().err
    bad.write_text("{not json")
    assert main(["gains", "--ident", str(bad), "--config", "config/paper.toml"]) == 2
    assert "not valid JSON" in capsys.readouterr().err
