"""One recorded run in memory (RunLog: columns by name, metadata) and LogError, shared by the Arrow and CSV readers."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.errors import UserError
from runlog.metadata import COMMAND_DELAY_TICKS, CONTROLLERS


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
