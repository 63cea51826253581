"""The tests' teleop pad: `app.client.TeleopClient` with the messages as the JSON objects that
came over the wire (the tests check the wire form), and the state of each sample awaited."""

from __future__ import annotations

import time

from live_server import TOKEN

from app.client import TeleopClient

__all__ = ["DEADMAN", "ESTOP", "FASTER", "HOME", "PERIOD", "TOKEN", "Pad", "operator_pad"]

PERIOD = 1 / 60
DEADMAN, ESTOP, HOME, FASTER = 4, 1, 0, 3


class Pad:
    """A teleop client: hello, then gamepad samples answered by state messages."""

    def __init__(self, server, role="operator", token=TOKEN, url=None, **connect_args):
        self.client = TeleopClient(url or server.url, role, token, **connect_args)
        self.ws = self.client.ws
        self.first = self.client.first.model_dump(mode="json")

    @property
    def seq(self) -> int:
        """The seq of the last sample sent (set it to send out-of-order samples)."""
        return self.client.seq

    @seq.setter
    def seq(self, value: int) -> None:
        self.client.seq = value

    def recv(self, timeout=5.0):
        return self.client.recv_json(timeout)

    def recv_until(self, predicate, timeout=5.0):
        deadline = time.monotonic() + timeout
        while True:
            msg = self.recv(max(0.01, deadline - time.monotonic()))
            if predicate(msg):
                return msg

    def sample(self, axes=(0, 0, 0, 0), buttons=(), pad=0, wait=True):
        seq = self.client.send_sample(axes, buttons, pad)
        if not wait or pad == 1:
            return None
        return self.recv_until(lambda m: m["type"] == "state" and m["seq"] == seq)

    def drive(self, n, axes=(0, 0, 0, 0), buttons=(DEADMAN,)):
        states = []
        for _ in range(n):
            states.append(self.sample(axes, buttons))
            time.sleep(PERIOD)
        return states

    def drive_until(self, done, most, axes=(0, 0, 0, 0), buttons=(DEADMAN,)):
        """Samples at the pad's rate until `done(states so far)` or `most` samples: a drive
        that waits for the arm's real motion, not a sample count (a quiet machine answers a
        count in less real time)."""
        states = [self.sample(axes, buttons)]
        while len(states) < most and not done(states):
            time.sleep(PERIOD)
            states.append(self.sample(axes, buttons))
        return states

    def command(self, action, **extra):
        self.client.command(action, **extra)

    def close(self):
        self.client.close()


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
