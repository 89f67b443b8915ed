"""The run-log writer process: turns shared-memory blocks into Arrow IPC stream record batches on disk.

Started by runlog.writer as `python -m runlog.writer_process PATH SHM_FD SOCK_FD N_SLOTS ROWS WIDTH`, the metadata
JSON on stdin. It imports only numpy and pyarrow, so the loop's process never hosts a CPU-busy thread.
When the loop closes the log, the closed stream is finalised into the IPC file format (runlog.ipc_file), after
the loop has ended; a log whose loop died stays a stream.
"""
from __future__ import annotations

import json
import mmap
import os
import signal
import socket
import struct
import sys
import time

import numpy as np
import pyarrow as pa

from runlog.ipc_file import finalise_stream
from runlog.schema import TICK_COLUMNS, UNITS

MSG = struct.Struct("<qq")  # loop -> writer (slot, n_rows); writer -> loop (kind, value)
MESSAGE_MAX = 65536
FINISH = -1  # slot value: write the end-of-stream marker, finalise the log into the IPC file format and exit
READY, DONE, FAILED, UNFINALISED = 1, 3, 4, 5  # writer -> loop kinds (a written block is counted in shared memory)
TEXT_KINDS = (FAILED, UNFINALISED)  # followed by the reason text (UNFINALISED: the log stays a complete stream)
NOT_FINALISED = -1  # DONE's value when the log was not finalised; else the finalisation time in us
# Shared control words. The loop writes CTL_SLOT and CTL_ROWS (the slot being filled and its row count, for crash
# recovery); the writer counts the blocks it has written in CTL_WRITTEN (the loop reuses their slots in the order it
# sent them, reading the count without a system call) and sets CTL_ALERT before it sends a FAILED reason.
CTL_SLOT, CTL_ROWS, CTL_WRITTEN, CTL_ALERT = 0, 1, 2, 3
CTL_WORDS = 4
CTL_BYTES = 8 * CTL_WORDS
METADATA_KEY = b"platformd"
NICENESS = 10


def shared_size(shape: tuple[int, int, int]) -> int:
    return CTL_BYTES + 8 * shape[0] * shape[1] * shape[2]


def shared_views(buffer, shape: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(control words int64[CTL_WORDS], slots float64[n_slots, rows, width]) over the shared buffer."""
    ctl = np.frombuffer(buffer, dtype=np.int64, count=CTL_WORDS)
    slots = np.frombuffer(buffer, dtype=np.float64, offset=CTL_BYTES, count=shape[0] * shape[1] * shape[2])
    return ctl, slots.reshape(shape)


def arrow_schema(metadata_json: str) -> pa.Schema:
    fields = [pa.field(name, pa.float64(), nullable=False, metadata={"unit": UNITS.get(name, "")}) for name in TICK_COLUMNS]
    return pa.schema(fields, metadata={METADATA_KEY: metadata_json.encode()})


def write_options() -> pa.ipc.IpcWriteOptions:
    codec = "zstd" if pa.Codec.is_available("zstd") else None
    return pa.ipc.IpcWriteOptions(compression=codec)


def block_batch(block: np.ndarray, schema: pa.Schema) -> pa.RecordBatch:
    columns = np.ascontiguousarray(block.T)  # a private copy: the slot may be reused once it is freed
    return pa.RecordBatch.from_arrays([pa.array(col) for col in columns], schema=schema)


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the loop, which then closes the log properly
    _yield_to_the_loop()
    path, shm_fd, sock_fd = argv[0], int(argv[1]), int(argv[2])
    shape = tuple(int(v) for v in argv[3:6])
    sock = socket.socket(fileno=sock_fd)
    ctl = None
    try:
        metadata_json = sys.stdin.buffer.read().decode()
        json.loads(metadata_json)
        shared = mmap.mmap(shm_fd, shared_size(shape))
        ctl, slots = shared_views(shared, shape)
        schema = arrow_schema(metadata_json)
        sink = pa.OSFile(path, "wb")  # unbuffered: each batch reaches the OS as soon as it is written
        stream = pa.ipc.new_stream(sink, schema, options=write_options())
        stream.write_batch(block_batch(slots[0][:0], schema))  # pyarrow writes the schema with the first batch
        _send(sock, READY, 0)  # from now on the file is a readable log, if an empty one
        closed = _serve(sock, stream, schema, slots, ctl)
        if closed:
            stream.close()  # the end-of-stream marker says the run closed its log
        sink.close()
    except Exception as exc:  # report any failure to the loop, which raises it at close
        if ctl is not None:
            ctl[CTL_ALERT] = 1  # the loop reads the reason at its next block
        _send(sock, FAILED, 0, f"{type(exc).__name__}: {exc}".encode())
        return 1
    _send(sock, DONE, _finalise(sock, path) if closed else NOT_FINALISED)
    return 0


def _finalise(sock, path: str) -> int:
    """The closed stream -> IPC file; the time it took in us. A failure leaves the stream and is reported, not fatal."""
    start = time.perf_counter()
    try:
        finalise_stream(path)
    except Exception as exc:  # disk full, say: the stream is complete and readable, only the footer is missing
        _send(sock, UNFINALISED, 0, f"{type(exc).__name__}: {exc}".encode())
        return NOT_FINALISED
    return int(round(1e6 * (time.perf_counter() - start)))


def _yield_to_the_loop() -> None:
    """SCHED_BATCH (no wake-up preemption) and a lower priority: a full block must not preempt the loop."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:
        os.nice(NICENESS)
    except OSError:
        pass
    try:  # a loop pinned to one CPU before opening the log must not pin its writer to the same CPU
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (AttributeError, OSError):
        pass


def _serve(sock, stream, schema, slots, ctl) -> bool:
    """Write blocks until the loop says FINISH (True) or its process dies (False)."""
    last_slot = None
    while True:
        try:
            data = sock.recv(MESSAGE_MAX)
        except OSError:
            data = b""
        if not data:  # the loop's process died: save the block it was filling
            _save_partial_block(stream, schema, slots, ctl, last_slot)
            return False
        slot, n_rows = MSG.unpack(data)
        if slot == FINISH:
            return True
        if n_rows:
            stream.write_batch(block_batch(slots[slot][:n_rows], schema))
        last_slot = slot
        ctl[CTL_WRITTEN] += 1  # the slot is free again


def _save_partial_block(stream, schema, slots, ctl, last_slot) -> None:
    slot, n_rows = int(ctl[CTL_SLOT]), int(ctl[CTL_ROWS])
    # slot == last_slot: killed after handing the block over but before starting the next one (already written)
    if slot >= 0 and n_rows > 0 and slot != last_slot:
        stream.write_batch(block_batch(slots[slot][:n_rows], schema))


def _send(sock, kind: int, value: int, text: bytes = b"") -> None:
    try:
        sock.send(MSG.pack(kind, value) + text[: MESSAGE_MAX - MSG.size])
    except OSError:
        pass  # the loop is gone; the file is what matters


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
