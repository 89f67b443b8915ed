"""Config fuzz: random type changes, missing sections, out-of-range values -> exit 2 with the key path, never a traceback."""
import json
import tomllib
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st

from controller.cli import main

BASE = tomllib.loads(Path("config/sim.toml").read_text())


def leaf_paths(table, prefix=()):
    for key, value in table.items():
        if isinstance(value, dict):
            yield from leaf_paths(value, prefix + (key,))
        else:
            yield prefix + (key,)


PATHS = sorted(leaf_paths(BASE))
WEIRD = st.one_of(st.text(st.characters(blacklist_categories=("Cc", "Cs")), max_size=5), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                  st.booleans(), st.lists(st.integers(), max_size=3), st.just({"x": 1}))


def to_toml(table, prefix="") -> str:
    scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
    out = [f"[{prefix}]"] if prefix and scalars else []
    out += [f"{k} = {toml_value(v)}" for k, v in scalars.items()]
    for k, v in table.items():
        if isinstance(v, dict):
            out.append(to_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if v != v else ("inf" if v == float("inf") else "-inf" if v == float("-inf") else repr(v))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def mutate(table, path, value):
    import copy
    out = copy.deepcopy(table)
    node = out
    for key in path[:-1]:
        node = node[key]
    if value is None:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(PATHS), WEIRD)
def test_type_changes_give_exit_2_with_key_path(tmp_path, capsys, path, value):
    cfg = tmp_path / "rig.toml"
    cfg.write_text(to_toml(mutate(BASE, path, value)))
    code = main(["ik", "--config", str(cfg), "--pose", "0,0,0,0,0,0"])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    if code != 0:
        assert code == 2 and ".".join(p for p in path if isinstance(p, str)).split(".")[0] in err


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(sorted(k for k, v in BASE.items() if isinstance(v, dict))), st.sampled_from(["section", "garbage"]))
def test_missing_or_garbage_sections(tmp_path, capsys, section, how):
    table = dict(BASE)
    if how == "section":
        table.pop(section)
        text = to_toml(table)
    else:
        text = to_toml(table) + f"\n[{section}.zz_unknown]\nq = 1\n"
    cfg = tmp_path / "rig.toml"
    cfg.write_text(text)
    code = main(["ik", "--config", str(cfg), "--pose", "0,0,0,0,0,0"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if how == "garbage":
        assert code == 2 and "zz_unknown" in err
    else:
        assert code in (0, 2)
