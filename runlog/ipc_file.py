"""Finalise a closed Arrow IPC stream into the IPC file format, copying its messages byte for byte (no re-encoding).

The IPC file format is the stream itself behind an 8-byte magic, followed by a footer (the schema and the
offset and lengths of every record batch), the footer's length and the magic again. So the finished file
holds the very bytes the writer put on disk during the run; only the footer is new. pyarrow builds the
footer (for the same schema and as many empty batches), and the block entries are then set to the stream's.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import stat
import struct
from pathlib import Path

# pyarrow is imported inside the functions that use it: runlog.reader imports this module for its constants.
FILE_MAGIC = b"ARROW1"
FILE_HEAD = FILE_MAGIC + b"\0\0"  # the magic padded to 8 bytes, before the stream
END_OF_STREAM = b"\xff\xff\xff\xff\x00\x00\x00\x00"  # IPC continuation marker + zero length
BLOCK = struct.Struct("<qi4xq")  # File.fbs Block: offset, metaDataLength, (padding), bodyLength
FOOTER_TAIL = 4 + len(FILE_MAGIC)  # int32 footer length, then the magic
RECORD_BATCHES_FIELD = 3  # File.fbs Footer: version, schema, dictionaries, recordBatches
COPY_CHUNK = 1 << 20


class FinaliseError(ValueError):
    """The stream cannot be turned into an IPC file (not closed, or holding messages a run log never has)."""


def finalising_path(path: str | Path) -> Path:
    """The temporary beside a log that its IPC file is written to (a hidden name without the log's suffix)."""
    path = Path(path)
    return path.with_name(f".{path.name}.finalising")


def finalise_stream(path: str | Path) -> int:
    """Rewrite the closed IPC stream at path as an IPC file: temporary beside it, fsynced, renamed over it.

    Returns the number of record batches. On any failure the temporary is removed and the stream is left as it was.
    """
    path = Path(path)
    tmp = finalising_path(path)
    try:
        schema, blocks, size = stream_layout(path)
        write_file(path, tmp, size, footer(schema, blocks))
        check_file(tmp, schema, len(blocks))
        os.chmod(tmp, stat.S_IMODE(path.stat().st_mode))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):  # the first error is the one to report
            tmp.unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)
    return len(blocks)


def stream_layout(path: Path) -> tuple:
    """(schema, a file Block (offset, metadata length, body length) per record batch, stream size in bytes)."""
    import pyarrow as pa

    schema, blocks, start = None, [], 0
    with pa.OSFile(str(path), "rb") as source:
        size = source.size()
        reader = pa.ipc.MessageReader.open_stream(source)
        for message in reader:
            end = source.tell()
            body = message.body.size if message.body is not None else 0
            if message.type == "schema" and schema is None:
                schema = pa.ipc.read_schema(message)
            elif message.type == "record batch" and schema is not None:
                blocks.append((len(FILE_HEAD) + start, end - start - body, body))
            else:
                raise FinaliseError(f"{path}: unexpected {message.type} message at byte {start}")
            start = end
        if schema is None or start + len(END_OF_STREAM) != size or _tail(source, size) != END_OF_STREAM:
            raise FinaliseError(f"{path}: not a closed IPC stream (no end-of-stream marker at its end)")
    return schema, blocks, size


def _tail(source, size: int) -> bytes:
    source.seek(size - len(END_OF_STREAM))
    return source.read(len(END_OF_STREAM))


def footer(schema, blocks: list[tuple[int, int, int]]) -> bytes:
    """The file footer for these blocks: pyarrow's footer of as many empty batches, with the block entries replaced."""
    import pyarrow as pa

    tail = _Tail(BLOCK.size * len(blocks) + 2 * schema.serialize().size + (1 << 20))  # more than the footer
    empty = pa.RecordBatch.from_arrays([pa.array([], type=f.type) for f in schema], schema=schema)
    with pa.PythonFile(tail, mode="w") as sink, pa.ipc.new_file(sink, schema) as writer:
        for _ in blocks:
            writer.write_batch(empty)
    data = bytes(tail.data)
    (length,) = struct.unpack_from("<i", data, len(data) - FOOTER_TAIL)
    if not 0 < length <= len(data) - FOOTER_TAIL:
        raise FinaliseError("pyarrow's footer is longer than expected")
    buf = bytearray(data[len(data) - FOOTER_TAIL - length: len(data) - FOOTER_TAIL])
    vector = _vector(buf, RECORD_BATCHES_FIELD)
    if struct.unpack_from("<I", buf, vector)[0] != len(blocks):
        raise FinaliseError("pyarrow's footer does not list one block per batch")
    for i, block in enumerate(blocks):
        BLOCK.pack_into(buf, vector + 4 + i * BLOCK.size, *block)
    return bytes(buf)


class _Tail:
    """A write-only file that keeps only its last `keep` bytes (the empty batches before the footer are dropped)."""

    def __init__(self, keep: int):
        self.keep, self.data, self.position, self.closed = keep, bytearray(), 0, False

    def write(self, chunk) -> int:
        self.data += chunk
        self.position += len(chunk)
        if len(self.data) > 2 * self.keep:
            del self.data[: -self.keep]
        return len(chunk)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def _vector(buf: bytearray, field: int) -> int:
    """Position of the vector in field `field` of the flatbuffer's root table (its uint32 length comes first)."""
    (table,) = struct.unpack_from("<I", buf, 0)
    vtable = table - struct.unpack_from("<i", buf, table)[0]
    (vtable_size,) = struct.unpack_from("<H", buf, vtable)
    slot = 4 + 2 * field
    offset = struct.unpack_from("<H", buf, vtable + slot)[0] if slot < vtable_size else 0
    if not offset:
        raise FinaliseError("pyarrow's footer has no record batch list")
    position = table + offset
    return position + struct.unpack_from("<I", buf, position)[0]


def write_file(stream: Path, tmp: Path, size: int, footer_bytes: bytes) -> None:
    """Magic, the stream's bytes unchanged, the footer, its length and the magic; fsynced before it is closed."""
    with open(stream, "rb") as source, open(tmp, "wb") as out:
        out.write(FILE_HEAD)
        shutil.copyfileobj(source, out, COPY_CHUNK)
        if out.tell() != len(FILE_HEAD) + size:
            raise FinaliseError(f"{stream}: changed while it was being finalised")
        out.write(footer_bytes + struct.pack("<i", len(footer_bytes)) + FILE_MAGIC)
        out.flush()
        os.fsync(out.fileno())


def check_file(tmp: Path, schema, n_batches: int) -> None:
    """The written file opens as an IPC file with this schema and batch count, and its first and last batch read."""
    import pyarrow as pa

    with pa.OSFile(str(tmp), "rb") as source:
        reader = pa.ipc.open_file(source)
        if reader.num_record_batches != n_batches or not reader.schema.equals(schema, check_metadata=True):
            raise FinaliseError(f"{tmp}: the written IPC file does not match its stream")
        for i in {0, n_batches - 1} if n_batches else ():
            reader.get_batch(i)


def fsync_directory(directory: Path) -> None:
    """Make a rename in the directory durable (where the file system allows a directory to be fsynced)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
