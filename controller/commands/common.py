"""Argument helpers shared by subcommands: config loading and comma-separated number lists."""
from __future__ import annotations

import argparse
import json
import math
import sys

from rig.config import RigConfig, load_config, parse_config
from rig.errors import UserError


def add_config_argument(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument("--config", required=required, metavar="FILE", help="rig.toml")


def config_from_args(args) -> RigConfig:
    return load_config(args.config) if getattr(args, "config", None) else parse_config("", "<defaults>")


def number_list(text: str, count: int, what: str) -> list[float]:
    try:
        values = [float(part) for part in text.split(",")]
    except ValueError:
        raise UserError(f"{what}: expected {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count:
        raise UserError(f"{what}: expected {count} comma-separated numbers, got {len(values)}")
    if not all(math.isfinite(v) for v in values):
        raise UserError(f"{what}: values must be finite, got {text!r}")
    return values


def print_json(obj) -> None:
    json.dump(obj, sys.stdout)
    sys.stdout.write("\n")


def parse_set_overrides(items: list[str], example: str) -> dict:
    """["a.b=1", ...] from --set options -> nested dict with TOML-typed values (a bare word is a string)."""
    import tomllib

    from rig.config import merge_tables

    merged: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. {example}")
        try:
            parsed = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value.strip()
        for part in reversed(key.strip().split(".")):
            parsed = {part: parsed}
        merged = merge_tables(merged, parsed)
    return merged
