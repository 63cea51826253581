"""A small synchronous teleop client for the tests: hello, samples, commands, states."""

from __future__ import annotations

import json
import time

from live_server import TOKEN
from websockets.sync.client import connect

__all__ = ["DEADMAN", "ESTOP", "FASTER", "HOME", "PERIOD", "TOKEN", "Pad", "operator_pad"]

PERIOD = 1 / 60
DEADMAN, ESTOP, HOME, FASTER = 4, 1, 0, 3


class Pad:
    """A teleop client: hello, then gamepad samples answered by state messages."""

    def __init__(self, server, role="operator", token=TOKEN, url=None, **connect_args):
        self.ws = connect(url or server.ws_url + "/ws/teleop", open_timeout=10, **connect_args)
        self.ws.send(json.dumps({"type": "hello", "role": role, "token": token}))
        self.first = self.recv()
        self.seq = 0

    def recv(self, timeout=5.0):
        return json.loads(self.ws.recv(timeout=timeout))

    def recv_until(self, predicate, timeout=5.0):
        deadline = time.monotonic() + timeout
        while True:
            msg = self.recv(max(0.01, deadline - time.monotonic()))
            if predicate(msg):
                return msg

    def sample(self, axes=(0, 0, 0, 0), buttons=(), pad=0, wait=True):
        self.seq += 1
        pressed = [{"pressed": i in buttons, "value": float(i in buttons)} for i in range(17)]
        self.ws.send(json.dumps({"type": "gamepad", "seq": self.seq, "axes": list(axes),
                                 "buttons": pressed, "pad": pad, "t": time.time() * 1000}))
        if not wait or pad == 1:
            return None
        seq = self.seq
        return self.recv_until(lambda m: m["type"] == "state" and m["seq"] == seq)

    def drive(self, n, axes=(0, 0, 0, 0), buttons=(DEADMAN,)):
        states = []
        for _ in range(n):
            states.append(self.sample(axes, buttons))
            time.sleep(PERIOD)
        return states

    def command(self, action, **extra):
        self.ws.send(json.dumps({"type": "command", "action": action, **extra}))

    def close(self):
        self.ws.close()


def operator_pad(server, **kwargs) -> Pad:
    """An operator with the e-stop reset (a station starts latched) and the deadman armed."""
    pad = Pad(server, **kwargs)
    assert pad.first["type"] == "welcome" and pad.first["role"] == "operator", pad.first
    pad.sample()  # deadman up: arms the deadman
    if pad.first["state"]["estop"]:
        pad.command("reset")
        pad.recv_until(lambda m: m["type"] == "state" and not m["estop"])
        pad.sample()
    return pad
