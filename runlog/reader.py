"""Run-log reader: a log file, a directory (its newest log) or a CSV interchange file -> numpy arrays by column name."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import UserError
from runlog.metadata import COMMAND_DELAY_TICKS, CONTROLLERS

LOG_SUFFIXES = (".arrows", ".csv")
METADATA_KEY = b"platformd"
END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"  # Arrow IPC continuation marker + zero length


class LogError(UserError):
    """A log that cannot be read or is not what it claims: the message names the file (and line, column)."""

    def __init__(self, path, message: str, line: int | None = None, column: str | None = None):
        where = str(path)
        if line is not None:
            where += f", line {line}"
        if column is not None:
            where += f", column {column}"
        super().__init__(f"{where}: {message}")
        self.path, self.line, self.column = str(path), line, column


@dataclass
class RunLog:
    """One recorded run: per-tick columns (SI units, see runlog.schema.UNITS) and the run's metadata."""

    path: Path
    data: dict[str, np.ndarray]
    metadata: dict = field(default_factory=dict)
    source_format: str = "arrow"  # 'arrow' (run log) or 'csv' (interchange)
    truncated: bool = False  # the run was killed: no end-of-stream marker (rows up to the kill are all there)

    @property
    def columns(self) -> list[str]:
        return list(self.data)

    def column(self, name: str) -> np.ndarray:
        try:
            return self.data[name]
        except KeyError:
            raise LogError(self.path, f"no column {name!r} (columns: {', '.join(self.data)})") from None

    def has(self, name: str) -> bool:
        return name in self.data

    @property
    def t(self) -> np.ndarray:
        return self.column("t")

    @property
    def n_ticks(self) -> int:
        return len(self.data["t"]) if "t" in self.data else 0

    @property
    def rate_hz(self) -> float:
        return float(self.metadata["rate_hz"])

    @property
    def controller(self) -> str:
        law = self.metadata.get("controller", "unknown")
        return law if law in CONTROLLERS else "unknown"

    @property
    def kp_v_per_m(self) -> float | None:
        kp = self.metadata.get("kp_v_per_m")
        return None if kp is None else float(kp)

    @property
    def command_delay_ticks(self) -> int:
        return int(self.metadata.get("command_delay_ticks", COMMAND_DELAY_TICKS))

    @property
    def cylinders(self) -> list[int]:
        """1-based cylinders with reference, position and command all present."""
        return [c for c in range(1, 7) if all(f"{p}_{c}" in self.data for p in ("ref", "pos", "u"))]

    def ref(self, cylinder: int) -> np.ndarray:
        return self.column(f"ref_{cylinder}")

    def pos(self, cylinder: int) -> np.ndarray:
        return self.column(f"pos_{cylinder}")

    def u(self, cylinder: int) -> np.ndarray:
        return self.column(f"u_{cylinder}")

    @property
    def is_identification(self) -> bool:
        return bool(self.metadata.get("signal"))


def read_log(path: str | Path) -> RunLog:
    """Read a run log (.arrows), a CSV interchange file, or the newest of either in a directory."""
    path = Path(path)
    if path.is_dir():
        path = newest_log(path)
    if not path.exists():
        raise LogError(path, "no such file or directory")
    if is_csv(path):
        from runlog.csvlog import read_csv

        return read_csv(path)
    return read_arrow_log(path)


def newest_log(directory: Path) -> Path:
    """The newest run log (.arrows) in the directory; the newest CSV only if there is no run log."""
    for suffix in LOG_SUFFIXES:
        candidates = [p for p in directory.iterdir() if p.is_file() and p.suffix == suffix]
        if candidates:
            return max(candidates, key=lambda p: (p.stat().st_mtime, p.name))
    raise LogError(directory, f"no run log in this directory (looked for {', '.join('*' + s for s in LOG_SUFFIXES)})")


def is_csv(path: Path) -> bool:
    if path.suffix.lower() == ".csv":
        return True
    with open(path, "rb") as f:
        head = f.read(64)
    return head[:1] == b"#" or (bool(head) and head[:4] != b"\xff\xff\xff\xff" and head.isascii() and b"," in head)


def read_arrow_log(path: Path) -> RunLog:
    """Read an Arrow IPC stream run log; a stream cut short by a kill yields the complete batches before the cut."""
    import pyarrow as pa

    try:
        with pa.OSFile(str(path), "rb") as source:
            reader = pa.ipc.open_stream(source)
            batches, truncated = _complete_batches(reader)
            schema = reader.schema
        truncated = truncated or not _ends_with_end_of_stream(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise LogError(path, f"not a readable run log (Arrow IPC stream): {exc}") from None
    metadata = _schema_metadata(path, schema)
    try:
        names = schema.names
        if len(set(names)) != len(names):
            raise LogError(path, "run log schema names a column twice: the file is damaged")
        table = pa.Table.from_batches(batches, schema=schema)
        data = {name: table.column(name).to_numpy().astype(np.float64, copy=False) for name in names}
    except (pa.ArrowException, KeyError, TypeError, ValueError) as exc:  # ValueError includes bad UTF-8 names
        raise LogError(path, f"run log columns are damaged: {exc}") from None
    return RunLog(path=path, data=data, metadata=metadata, source_format="arrow", truncated=truncated)


def _ends_with_end_of_stream(path: Path) -> bool:
    """A log closed properly ends with the IPC end-of-stream marker; a killed run's log does not."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        if f.tell() < len(END_OF_STREAM):
            return False
        f.seek(-len(END_OF_STREAM), 2)
        return f.read() == END_OF_STREAM


def _complete_batches(reader) -> tuple[list, bool]:
    import pyarrow as pa

    batches = []
    while True:
        try:
            batches.append(reader.read_next_batch())
        except StopIteration:
            return batches, False
        except (pa.ArrowInvalid, OSError):
            return batches, True


def _schema_metadata(path: Path, schema) -> dict:
    raw = (schema.metadata or {}).get(METADATA_KEY)
    if raw is None:
        raise LogError(path, "Arrow stream without platformd metadata: not a platformd run log")
    try:
        metadata = json.loads(raw)
    except ValueError as exc:
        raise LogError(path, f"run log metadata is not valid JSON: {exc}") from None
    if not isinstance(metadata, dict):
        raise LogError(path, "run log metadata is not a JSON object")
    if "rate_hz" not in metadata:
        raise LogError(path, "run log metadata has no rate_hz")
    return metadata
