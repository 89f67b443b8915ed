"""docs/config.md lists the allowed values of every enum field of the config schema (Literal, Enum, inside Optional and tuples)."""
import enum
import typing
from pathlib import Path
from typing import Annotated, Literal, Optional

import pytest
from pydantic import BaseModel, Field

from rig.config import RigConfig, _unwrap_model
from rig.config_doc import choices, section_rows, type_name

ROOT = Path(__file__).resolve().parents[2]


def enum_values(annotation) -> list:
    """Every allowed value of every enum anywhere in the annotation."""
    own = choices(annotation)
    if own is not None:
        return list(own)
    return [value for arg in typing.get_args(annotation) for value in enum_values(arg)]


def schema_fields(model, prefix=""):
    """(dotted key as docs/config.md writes it, field) of every leaf field, nested sections walked."""
    for name, field in model.model_fields.items():
        key = f"{prefix}.{name}" if prefix else name
        sub = _unwrap_model(field.annotation)
        if sub is not None:
            yield from schema_fields(sub, key)
        else:
            yield key, field


def doc_rows() -> dict[str, str]:
    text = (ROOT / "docs" / "config.md").read_text(encoding="utf-8")
    return {line.split("`")[1]: line for line in text.splitlines() if line.startswith("| `")}


def test_every_enum_field_lists_all_its_values_in_its_docs_row():
    rows = doc_rows()
    enums = [(key, field) for key, field in schema_fields(RigConfig) if enum_values(field.annotation)]
    assert {"boards.transport", "trajectory.kind", "controller.law", "identification.method"} <= {k for k, _ in enums}
    for key, field in enums:
        assert key in rows, f"{key}: no row in docs/config.md"
        type_cell = rows[key].split(" | ")[1]
        for value in enum_values(field.annotation):
            assert repr(value) in type_cell, f"{key}: {value!r} missing from its type cell {type_cell!r}"


class Colour(enum.Enum):
    RED = "red"
    BLUE = "blue"


class Shapes(BaseModel):
    plain: Literal["a", "b"] = "a"
    optional: Optional[Literal["slow", "fast"]] = None
    pipe: Literal["x", "y"] | None = None
    annotated: Annotated[Literal["on", "off"], Field(description="switch")] = "on"
    pair: tuple[Literal["lo", "hi"], Literal["lo", "hi"]] = ("lo", "hi")
    many: tuple[Literal["u", "v", "w"], ...] = ()
    mixed: tuple[float, Literal["left", "right"]] = (0.0, "left")
    colour: Colour = Colour.RED
    long_union: Literal["one-rather-long-name", "another-rather-long-name", "a-third-rather-long-name"] | float = 1.0


@pytest.mark.parametrize("name", list(Shapes.model_fields))
def test_enum_shapes_show_every_value(name):
    field = Shapes.model_fields[name]
    text = type_name(field.annotation)
    values = enum_values(field.annotation)
    assert values and all(repr(v) in text for v in values), text


def test_optional_and_tuple_shapes_say_what_they_are():
    ann = {name: f.annotation for name, f in Shapes.model_fields.items()}
    assert type_name(ann["optional"]) == "one of 'slow', 'fast' (or left out)"
    assert type_name(ann["many"]) == "array, each one of 'u', 'v', 'w'"
    assert type_name(ann["pair"]) == "2 x [one of 'lo', 'hi']"
    assert type_name(ann["mixed"]) == "[float; one of 'left', 'right']"
    assert type_name(ann["colour"]) == "one of 'red', 'blue'"
    rows, nested = [], []
    section_rows(Shapes, "shapes", rows, nested)
    assert any(row.startswith("| `shapes.long_union` | one of 'one-rather-long-name'") and "or float" in row for row in rows)
