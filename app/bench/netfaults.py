"""A TCP relay that can go silent, for the fault tests and `bench faults`.

`SilentLink` relays one port on 127.0.0.1 to another until `go_silent()`: from then on it relays
nothing in either direction and keeps both connections open, as a cut cable, a dead Wi-Fi or a
laptop put to sleep does: no FIN, no RST, no pong. Only the other side's timeouts can tell.
"""

from __future__ import annotations

import contextlib
import socket
import threading


class SilentLink:
    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._silent = threading.Event()
        self._closed = threading.Event()
        self._sockets: list[socket.socket] = []
        threading.Thread(target=self._accept, name="silent-link", daemon=True).start()

    def go_silent(self) -> None:
        self._silent.set()

    def close(self) -> None:
        self._closed.set()
        for s in [self._listener, *self._sockets]:
            with contextlib.suppress(OSError):
                s.close()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                downstream, _ = self._listener.accept()
                upstream = socket.create_connection(("127.0.0.1", self.target_port))
            except OSError:
                return
            self._sockets += [downstream, upstream]
            for a, b in ((downstream, upstream), (upstream, downstream)):
                threading.Thread(target=self._relay, args=(a, b), daemon=True).start()

    def _relay(self, source: socket.socket, sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while True:
                data = source.recv(65536)
                if not data:
                    if self._silent.is_set():  # stay silent: do not pass the FIN on
                        self._closed.wait()
                    sink.shutdown(socket.SHUT_WR)
                    return
                if not self._silent.is_set():
                    sink.sendall(data)
