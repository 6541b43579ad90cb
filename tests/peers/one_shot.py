"""A loopback server for one connection: sends a payload, then holds the line until the client goes."""

from __future__ import annotations

import socket
import threading
import time


class OneShotServer:
    """Accepts one connection on 127.0.0.1, sends ``payload``, then waits (up to ``hold_s``)
    for the client to close. ``close()`` joins its thread."""

    def __init__(self, payload: bytes, hold_s: float = 5.0):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.payload, self.hold_s = payload, hold_s
        self.thread = threading.Thread(target=self._serve, name="test-igtl-one-shot")
        self.thread.start()

    def _serve(self):
        self.sock.settimeout(5.0)
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            conn.sendall(self.payload)
            conn.settimeout(0.05)
            end = time.monotonic() + self.hold_s
            while time.monotonic() < end:
                try:
                    if conn.recv(1024) == b"":
                        return
                except socket.timeout:
                    continue
                except OSError:
                    return

    def close(self):
        self.sock.close()
        self.thread.join(self.hold_s + 1.0)
