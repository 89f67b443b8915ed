"""The ports file: `platformd sim-boards` writes the devices it opened, the host's backend reads them."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from hal.backend import BackendError


def write_ports_file(path: str | Path, entry: dict) -> Path:
    """Atomically write {"pid": this process, **entry} as JSON: a reader sees the old file or the whole new one.

    The JSON goes to a temporary file in the same directory (same file system), is flushed to disk,
    and replaces the target with os.replace; on any failure the temporary file is removed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"pid": os.getpid(), **entry}, indent=1) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def remove_ports_file(path: str | Path) -> None:
    """Remove the file if it is still ours."""
    path = Path(path)
    try:
        if json.loads(path.read_text(encoding="utf-8")).get("pid") == os.getpid():
            path.unlink()
    except (OSError, ValueError):
        pass


def wait_for_ports_file(path: str | Path, transport: str, timeout_s: float) -> dict:
    """The entry of a live sim-boards process for `transport`, waiting up to timeout_s for it to appear."""
    path = Path(path)
    deadline = time.monotonic() + timeout_s
    problem = "does not exist"
    while True:
        entry, problem = _read_live(path, transport)
        if entry is not None:
            return entry
        if time.monotonic() >= deadline:
            raise BackendError(
                f"boards.ports_file = {str(path)!r}: {problem} after {timeout_s:g} s; "
                f"start `platformd sim-boards --config ...` first (it writes this file)"
            )
        time.sleep(0.05)


def _read_live(path: Path, transport: str) -> tuple[dict | None, str]:
    try:
        entry = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None, "does not exist"
    except (OSError, ValueError) as exc:
        return None, f"unreadable ({exc})"
    if entry.get("transport") != transport:
        return None, f"is for transport {entry.get('transport')!r}, not {transport!r}"
    if not _alive(entry.get("pid")):
        return None, f"was written by process {entry.get('pid')}, which is gone"
    return entry, ""


def _alive(pid) -> bool:
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
