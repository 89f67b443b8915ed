"""python-can's slcan interface with a line reader that takes what the adapter sent in one read, not one byte per call."""
from __future__ import annotations

import time

import can
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus


class BulkReadSlcanBus(slcanBus):
    """slcanBus whose _read pulls every waiting byte in one system call and hands out one line at a time.

    python-can 4.6 reads a line with one serial read(1) per byte (a select and a read each): at 100 Hz
    three boards' replies and the adapter's acknowledgements are about 70 bytes a tick, 1-2 ms of host
    time inside the reply window. The lines and their order are the same; a line that is not ASCII is
    dropped alone (python-can kept it in its buffer, in front of every later line) and raised as an error.
    """

    def _read(self, timeout: float | None) -> str | None:
        deadline = None if timeout is None else time.perf_counter() + timeout
        while True:
            line = self._take_line()
            if line is not None:
                return line
            port = self.serialPortOrig
            with error_check("Could not read from serial device"):  # python-can's own wording and wrapping
                chunk = port.read(max(1, port.in_waiting))  # waits at most the port's timeout (1 ms) for a first byte
            if chunk:
                self._buffer.extend(chunk)
            elif deadline is not None and time.perf_counter() >= deadline:
                return None

    def _take_line(self) -> str | None:
        """The buffer's first complete line with its terminator, taken out of it; None when there is none.

        slcan ends a line with CR, and answers a command it refuses with BEL.
        """
        ends = [i for i in (self._buffer.find(b"\r"), self._buffer.find(b"\a")) if i >= 0]
        if not ends:
            return None
        end = min(ends)
        raw = bytes(self._buffer[: end + 1])
        del self._buffer[: end + 1]
        try:
            return raw.decode("ascii")
        except UnicodeDecodeError:
            raise can.CanOperationError(f"slcan: a line that is not ASCII was dropped: {raw[:40]!r}") from None

