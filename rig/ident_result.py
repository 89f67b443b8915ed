"""Reading identification.json (the identification result format shared by gains, the nominal model and diagnosis)."""
from __future__ import annotations

import json
from pathlib import Path

from rig.errors import UserError


class IdentificationFileError(UserError):
    """identification.json cannot be read or is not in the identification result format."""


def load_identification(source, error: type[UserError] = IdentificationFileError) -> tuple[dict, str]:
    """(result, where) from a path or an already parsed dict; `error` is the UserError subclass to raise."""
    where = "identification result"
    if not isinstance(source, dict):
        where = str(source)
        try:
            source = json.loads(Path(source).read_text(encoding="utf-8"))
        except OSError as exc:
            raise error(f"{where}: cannot read identification result: {exc.strerror or exc}") from None
        except json.JSONDecodeError as exc:
            raise error(f"{where}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}") from None
    if not isinstance(source, dict) or not isinstance(source.get("cylinders"), list):
        raise error(f"{where}: expected an object with a 'cylinders' list (identification.json format)")
    return source, where
