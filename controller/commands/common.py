"""Argument helpers shared by subcommands: config loading, number lists, durations, and safe output paths."""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
import tempfile
from pathlib import Path

from rig.config import RigConfig, load_config, parse_config
from rig.errors import UserError


LOG_FORMATS = ("console", "json")  # controller.job.configure_logging's formats


def add_log_format_argument(parser: argparse.ArgumentParser) -> None:
    """--log-format for every verb (controller/cli.py adds it and configures structlog before the verb runs)."""
    parser.add_argument("--log-format", choices=LOG_FORMATS, default=None,
                        help="log events on stderr: console (one readable line each, the default) or json (one JSON object per line)")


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


# --- user-given numbers ----------------------------------------------------------------------------

MAX_DURATION_S = 86400.0  # one day: longer than any run of this rig, small enough to size the loop's buffers
DURATION_HELP = f"seconds, a finite number > 0 and at most {MAX_DURATION_S:g} (one day)"


def duration_seconds(text: str) -> float:
    """argparse type of --duration: a positive finite number of seconds, at most MAX_DURATION_S."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(f"must be > 0 and at most {MAX_DURATION_S:g} s (one day), got {text!r}")
    return value


# a value like "-0.05,0,0.01,0,0,0" is a number list, not an option: argparse's own check stops at the first comma
NUMBER_LIST_PATTERN = re.compile(r"^-\.?\d[\d.,eE+-]*$")


def whole_number(lo: int, hi: int, hint: str = ""):
    """An argparse type: a whole number in lo..hi, with a usage error saying so (hint: what the values mean)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number{hint}, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo}..{hi}{hint}, got {value}")
        return value
    return parse


delay_ticks = whole_number(0, 10, " of ticks (0 or 1 for every loop we know)")  # --command-delay-ticks


def accept_negative_number_lists(parser: argparse.ArgumentParser) -> None:
    """Let options such as --pose take a value that starts with '-' (argparse would read it as an option)."""
    parser._negative_number_matcher = NUMBER_LIST_PATTERN  # the one hook argparse has for this


# --- output paths: checked before any work, written whole or not at all ----------------------------

def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def _existing_ancestor(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _probe_writable(directory: Path, option: str, shown: Path) -> None:
    """Create and remove a file in directory: the only check that also catches read-only or virtual file systems."""
    if not directory.is_dir():
        raise UserError(f"{option} {shown}: {directory} is not a directory")
    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".platformd-probe-")
    except OSError as exc:
        raise UserError(f"{option} {shown}: cannot write in {directory} ({exc.strerror or exc})") from None
    os.close(fd)
    os.unlink(probe)


def check_output_file(path, option: str, *, inputs=(), force: bool = False, suffixes=None) -> Path:
    """An output file path that can be written: its directory exists and is writable, it is not a directory,
    not one of the inputs, has a known suffix (when `suffixes` is given) and, without force, does not exist yet."""
    out = Path(path)
    if out.is_dir():
        raise UserError(f"{option} {out}: is a directory; give a file name")
    for source in inputs:
        if source is not None and _same_file(out, Path(source)):
            raise UserError(f"{option} {out}: is also an input ({source}); writing it would destroy it: give another name")
    if suffixes is not None and out.suffix.lower().lstrip(".") not in suffixes:
        known = ", ".join(f".{s}" for s in sorted(suffixes))
        raise UserError(f"{option} {out}: unknown file type {out.suffix or '(none)'!r}; use one of {known}")
    if out.exists() and not force:
        raise UserError(f"{option} {out}: exists; give --force to overwrite it, or another name")
    if not out.absolute().parent.exists():
        raise UserError(f"{option} {out}: directory {out.absolute().parent} does not exist")
    _probe_writable(out.absolute().parent, option, out)
    return out


def check_output_dir(path, option: str = "--out", *, inputs=(), force: bool = False) -> Path:
    """An output directory that can be written: a directory (or creatable), not holding an input, and,
    without force, empty or new, so that its files never come from two runs."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UserError(f"{option} {out}: is a file, not a directory")
    for source in inputs:  # an input in out itself could be one of the files --force replaces (one in out/log cannot)
        if force and source is not None and Path(source).resolve().parent == out.resolve():
            raise UserError(f"{option} {out}: holds the input {source}; --force could replace it: give another directory")
    if out.is_dir() and not force:
        present = sorted(p.name for p in out.iterdir())
        if present:
            shown = ", ".join(present[:4]) + (", ..." if len(present) > 4 else "")
            raise UserError(f"{option} {out}: is not empty (holds {shown}); give a new or empty directory, "
                            "or --force to replace the files this command writes there")
    _probe_writable(_existing_ancestor(out), option, out)
    return out
