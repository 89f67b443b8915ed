"""PlotJuggler's UDP JSON stream from the console process: one JSON object per (decimated) tick row."""
from __future__ import annotations

import json
import math
import socket

from rig.errors import UserError


def parse_address(text: str) -> tuple[str, int]:
    """'HOST:PORT' of --plotjuggler -> (host, port), or a UserError naming the option."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--plotjuggler {text!r}: expected HOST:PORT, e.g. 127.0.0.1:9870")
    return host.strip("[]"), int(port)


class PlotJugglerStream:
    """Sends rows as {"t": ..., "tick": ..., column: value, ..., "state_name": ...} datagrams to one UDP address.

    PlotJuggler: Streaming > UDP Server, port as given, protocol JSON, timestamp field "t". A row that cannot
    be sent (no listener, full buffer) is counted and dropped; nothing waits.
    """

    def __init__(self, address: tuple[str, int], max_rate_hz: float = 100.0):
        try:  # resolved once: a name lookup per row would cost more than the row
            family, _, _, _, self.address = socket.getaddrinfo(*address, type=socket.SOCK_DGRAM)[0]
        except (socket.gaierror, UnicodeError) as exc:
            raise UserError(f"--plotjuggler {address[0]}:{address[1]}: cannot resolve {address[0]!r} ({exc})") from None
        self.min_interval_s = 1.0 / max_rate_hz
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.last_t = -math.inf
        self.sent = 0
        self.dropped = 0

    def __call__(self, view, row) -> None:
        index = view.index
        t = float(row[index["t"]]) if "t" in index else 0.0
        if t - self.last_t < self.min_interval_s - 1e-9 and t >= self.last_t:
            return
        self.last_t = t
        message = {name: float(row[i]) for name, i in index.items() if math.isfinite(row[i])}
        state = view.state_of_row(row)
        if state is not None:
            message["state_name"] = state
        try:
            self.sock.sendto(json.dumps(message).encode(), self.address)
            self.sent += 1
        except OSError:
            self.dropped += 1

    def close(self) -> None:
        self.sock.close()
