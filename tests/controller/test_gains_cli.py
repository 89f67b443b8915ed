"""`platformd gains`: PASS/FAIL per cylinder and direction, exit 1 on an Eq. (25) violation, and suggested gains that pass once pasted."""
import json
from pathlib import Path

from controller.cli import main
from controller.gains import design, read_identification
from rig.config import load_config

ROOT = Path(__file__).resolve().parents[2]
IDENT = Path(__file__).parent / "data" / "table3_identification.json"
PAPER = (ROOT / "config" / "paper.toml").read_text(encoding="utf-8")
TABLE = "[[controller.smc.cylinder]]"
C1_RETRACTION = "retraction = { alpha = [-25, 17], beta = [-1.5, 3.0], gamma = [-0.2, 0.2] }"


def config_file(tmp_path, text: str) -> str:
    path = tmp_path / "rig.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def gains(capsys, config: str, *extra) -> tuple[int, str]:
    code = main(["gains", "--ident", str(IDENT), "--config", config, *extra])
    return code, capsys.readouterr().out


def paste(text: str, toml_lines: list[str]) -> str:
    """Apply the printed TOML: under each '# [[controller.smc.cylinder]] number N' header, every `key = ...`
    line replaces the line of that key in the Nth cylinder table."""
    head, *tables = text.split(TABLE)
    number = None
    for line in toml_lines:
        if line.startswith(f"# {TABLE} number "):
            number = int(line.split()[3])
            continue
        key = line.split("=")[0].strip()
        rows = tables[number - 1].split("\n")
        hits = [i for i, row in enumerate(rows) if row.split("=")[0].strip() == key]
        assert len(hits) == 1, (number, key)
        rows[hits[0]] = line
        tables[number - 1] = "\n".join(rows)
    return TABLE.join([head, *tables])


def suggested_toml(out: str) -> list[str]:
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("TOML: "))
    return [line for line in lines[start + 1:] if line.strip()]


def test_gains_that_pass_print_pass_everywhere_and_exit_0(tmp_path, capsys):
    fixed = PAPER.replace(C1_RETRACTION, C1_RETRACTION.replace("3.0]", "4.0]"), 1)
    assert fixed != PAPER
    code, out = gains(capsys, config_file(tmp_path, fixed))
    assert code == 0
    rows = [line for line in out.splitlines()[1:] if line.strip()]
    assert len(rows) == 12 and all(line.endswith("PASS") for line in rows), out
    assert "FAIL" not in out and "TOML" not in out


def test_a_violated_gain_fails_exits_1_and_its_suggestion_passes_once_pasted(tmp_path, capsys):
    code, out = gains(capsys, "config/paper.toml")
    assert code == 1
    fails = [line for line in out.splitlines() if "FAIL" in line]
    assert len(fails) == 1 and fails[0].split()[:2] == ["1", "retraction"] and "beta_2 = 3.0 must be > 3.0303" in fails[0]
    assert "cylinder 1 retraction beta_2: 3.0 -> 3.636 (must be > 3.0303" in out
    toml = suggested_toml(out)
    assert toml == [f"# {TABLE} number 1 (cylinder 1)",
                    "retraction = { alpha = [-25.0, 17.0], beta = [-1.5, 3.636], gamma = [-0.2, 0.2] }"]
    pasted = config_file(tmp_path, paste(PAPER, toml))
    result = design(read_identification(IDENT), load_config(pasted))
    assert result["pass"] and not any(r[d]["violations"] for r in result["cylinders"] for d in ("expansion", "retraction"))
    assert gains(capsys, pasted)[0] == 0


def test_a_slope_above_c_max_is_moved_below_it_with_alphas_that_pass_at_the_new_slope(tmp_path, capsys):
    fast = paste(PAPER.replace("c_per_s = 20.0", "c_per_s = 30.0"),  # every cylinder: c_max is about 21
                 [f"# {TABLE} number 1", C1_RETRACTION.replace("3.0]", "4.0]")])
    code, out = gains(capsys, config_file(tmp_path, fast))
    assert code == 1 and out.count("FAIL") == 12 and "c = 30.0 must be <" in out
    assert "cylinder 1 c_per_s: 30.0 -> 16.9" in out  # 0.8 x min(21.56, 21.12)
    pasted = config_file(tmp_path, paste(fast, suggested_toml(out)))
    assert gains(capsys, pasted)[0] == 0


def test_json_keeps_its_keys_and_adds_pass_and_suggested_gains_that_pass(tmp_path, capsys):
    code, out = gains(capsys, "config/paper.toml", "--json")
    assert code == 1
    doc = json.loads(out)
    assert doc["pass"] is False
    for row in doc["cylinders"]:
        for d in ("expansion", "retraction"):
            assert set(row[d]) == {"M_TL", "C_TL", "c_max", "alpha_limit", "beta_limit", "gamma_limit", "violations",
                                   "pass", "suggested"}
            assert row[d]["pass"] is (not row[d]["violations"])
            assert set(row[d]["suggested"]) == {"c_per_s", "alpha", "beta", "gamma"}
    assert doc["cylinders"][0]["retraction"]["suggested"]["beta"] == [-1.5, 3.636]
    assert doc["cylinders"][0]["expansion"]["suggested"]["beta"] == [-1.5, 3.0]  # passing values are kept
    cfg = load_config("config/paper.toml")
    smc = cfg.controller.smc
    tables = list(smc.cylinder)
    for row in doc["cylinders"]:
        i = row["cylinder"] - 1
        update = {d: tables[i].expansion.model_copy(update={k: tuple(row[d]["suggested"][k]) for k in ("alpha", "beta", "gamma")})
                  for d in ("expansion", "retraction")}
        tables[i] = tables[i].model_copy(update={"c_per_s": row["expansion"]["suggested"]["c_per_s"], **update})
    applied = cfg.model_copy(update={"controller": cfg.controller.model_copy(
        update={"smc": smc.model_copy(update={"cylinder": tuple(tables)})})})
    assert design(read_identification(IDENT), applied)["pass"] is True
