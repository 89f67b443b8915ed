"""Run-log reader: a log file, a directory (its newest log) or a CSV interchange file -> numpy arrays by column name."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from runlog.csvlog import read_csv
from runlog.ipc_file import END_OF_STREAM, FILE_HEAD, FILE_MAGIC
from runlog.run_log import LogError, RunLog  # noqa: F401 - the readers' results, importable from here too

LOG_SUFFIXES = (".arrows", ".csv")
METADATA_KEY = b"platformd"


def read_log(path: str | Path) -> RunLog:
    """Read a run log (.arrows), a CSV interchange file, or the newest of either in a directory."""
    path = Path(path)
    if path.is_dir():
        path = newest_log(path)
    if not path.exists():
        raise LogError(path, "no such file or directory")
    if is_csv(path):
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
    arrow = head[:4] == b"\xff\xff\xff\xff" or head.startswith(FILE_MAGIC)
    return head[:1] == b"#" or (bool(head) and not arrow and head.isascii() and b"," in head)


def read_arrow_log(path: Path) -> RunLog:
    """Read a run log: an Arrow IPC file (a closed log) or stream (being written, or cut short by a kill)."""
    import pyarrow as pa

    with open(path, "rb") as f:
        is_file_format = f.read(len(FILE_MAGIC)) == FILE_MAGIC
    kind = "Arrow IPC file" if is_file_format else "Arrow IPC stream"
    try:
        schema, batches, truncated = (_read_file_format if is_file_format else _read_stream_format)(path)
    except (pa.ArrowException, OSError) as exc:
        raise LogError(path, f"not a readable run log ({kind}): {exc}") from None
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


def _read_stream_format(path: Path, offset: int = 0) -> tuple:
    """(schema, batches, truncated) of the stream from byte offset; a stream cut short gives its complete batches."""
    import pyarrow as pa

    with pa.OSFile(str(path), "rb") as source:
        source.seek(offset)
        reader = pa.ipc.open_stream(source)
        batches, truncated = _complete_batches(reader)
        schema = reader.schema
    return schema, batches, truncated or not _ends_with_end_of_stream(path)


def _read_file_format(path: Path) -> tuple:
    """(schema, batches, truncated) of an IPC file; one without a whole footer is read as the stream inside it."""
    import pyarrow as pa

    try:
        with pa.OSFile(str(path), "rb") as source:
            reader = pa.ipc.open_file(source)
            batches = [reader.get_batch(i) for i in range(reader.num_record_batches)]
            return reader.schema, batches, False
    except (pa.ArrowException, OSError):
        pass  # a damaged or cut file: the stream behind the magic has the batches written before the damage
    schema, batches, _ = _read_stream_format(path, offset=len(FILE_HEAD))
    return schema, batches, True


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
