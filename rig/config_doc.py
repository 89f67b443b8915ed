"""Generate docs/config.md from the rig.toml schema, so every key is documented with its default and limits."""
from __future__ import annotations

import enum
import sys
import types
import typing

from pydantic import BaseModel

from rig.config import RigConfig, _unwrap_model

INTRO = """# rig.toml reference

Generated from the schema by `python -m rig.config_doc > docs/config.md` (a test checks it is current).
Units are SI (m, rad, s, V, N, kg); where a key could be ambiguous its name carries the unit.
Unknown keys are rejected with a "did you mean" suggestion; errors name the file, line and dotted key path.
Shipped configs: `config/sim.toml` (default, in-process simulation), `config/paper.toml` (the paper's values),
`config/rig-serial.toml`, `config/rig-can.toml` (the real boards), `config/hil-serial.toml`, `config/hil-can.toml`
(the board emulator of `platformd sim-boards`).
"""


def constraints(field) -> str:
    parts = []
    for meta in field.metadata:
        for name, symbol in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            value = getattr(meta, name, None)
            if value is not None:
                parts.append(f"{symbol} {value}")
    return ", ".join(parts)


def choices(annotation) -> tuple | None:
    """The allowed values of an enum annotation (a Literal or an Enum, also inside Annotated), else None."""
    if typing.get_origin(annotation) is typing.Annotated:
        return choices(typing.get_args(annotation)[0])
    if typing.get_origin(annotation) is typing.Literal:
        return typing.get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        return tuple(member.value for member in annotation)
    return None


def has_choices(annotation) -> bool:
    """An enum anywhere in the annotation (a Literal, an Enum, or one inside an Optional, a union or a tuple)."""
    return choices(annotation) is not None or any(has_choices(a) for a in typing.get_args(annotation))


def enum_type_name(annotation) -> str:
    """The type of an annotation holding an enum, with every allowed value spelled out (never shortened)."""
    values = choices(annotation)
    if values is not None:
        return "one of " + ", ".join(repr(v) for v in values)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return enum_type_name(args[0])
    if origin in (typing.Union, types.UnionType):
        parts = [enum_type_name(a) if has_choices(a) else type_name(a) for a in args if a is not type(None)]
        return " or ".join(parts) + (" (or left out)" if type(None) in args else "")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array, each {enum_type_name(args[0])}"
        items = [enum_type_name(a) if has_choices(a) else type_name(a) for a in args]
        return f"{len(items)} x [{items[0]}]" if len(set(items)) == 1 else "[" + "; ".join(items) + "]"
    return "; ".join(enum_type_name(a) for a in args if has_choices(a))


def type_name(annotation) -> str:
    if has_choices(annotation):
        return enum_type_name(annotation)
    text = getattr(annotation, "__name__", None) or str(annotation)
    text = text.replace("typing.", "")
    text = text.replace("tuple[float, float, float]", "xyz").replace("tuple[xyz, xyz, xyz, xyz, xyz, xyz]", "6 x [x, y, z]")
    return text if len(text) <= 60 else "array (see meaning)"


def default_text(field) -> str:
    """The default as the doc shows it: `required` when there is none, a factory's value when it has one."""
    if field.is_required():
        return "required"
    default = field.get_default(call_default_factory=True)
    return f"`{default!r}`"


def toml_value(value) -> str:
    """A default written as it would appear in rig.toml (arrays in brackets, tables inline)."""
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


def table_default(field) -> str:
    """A note on the entries a table of sub-sections (e.g. [[boards.board]]) has when the file gives none."""
    default = field.get_default(call_default_factory=True)
    if not isinstance(default, (tuple, list)) or not default:
        return ""
    entries = [toml_value(entry.model_dump()) for entry in default]
    if len(set(entries)) == 1 and len(entries) > 1:
        return f"Default when the file gives none: {len(entries)} entries, each `{entries[0]}`.\n"
    return "Default when the file gives none: " + "; ".join(f"`{e}`" for e in entries) + ".\n"


def section_rows(model: type[BaseModel], prefix: str, out: list[str], nested: list[tuple[str, type[BaseModel], str]]) -> None:
    for name, field in model.model_fields.items():
        sub = _unwrap_model(field.annotation)
        key = f"{prefix}.{name}" if prefix else name
        if sub is not None:
            nested.append((key, sub, table_default(field)))
            continue
        out.append(f"| `{key}` | {type_name(field.annotation)} | {default_text(field)} | {constraints(field)} | {field.description or ''} |")


def render() -> str:
    lines = [INTRO]
    queue: list[tuple[str, type[BaseModel], str]] = [("", RigConfig, "")]
    while queue:
        prefix, model, note = queue.pop(0)
        rows: list[str] = []
        nested: list[tuple[str, type[BaseModel], str]] = []
        section_rows(model, prefix, rows, nested)
        if rows:
            lines.append(f"\n## `[{prefix}]`\n" if prefix else "\n## top level\n")
            if model.__doc__:
                lines.append(model.__doc__.strip().splitlines()[0] + "\n")
            if note:
                lines.append(note)
            lines.append("| key | type | default | range | meaning |\n|---|---|---|---|---|")
            lines.extend(rows)
        queue = nested + queue
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.stdout.write(render())
