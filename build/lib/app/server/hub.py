"""The teleop websocket clients and the state stream fanned out to them.

A state is serialised once (by the publisher) and offered to every client as the same text. Each
client has its own sender task with two bounded slots, so a slow or stuck client only ever loses
its own frames and never delays anyone:
- messages meant for it (welcome, errors, pongs): a short FIFO, sent first;
- the newest state: one slot, overwritten by every newer state (states are snapshots). The
  operator gets every state its sender can take; observers at most OBSERVER_RATE per second.
A client is only added to the fan-out once its handshake is done (`admit`), after its welcome
or error, so its first message is always one of those (DESIGN.md).
All methods run on the event loop thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import time
from collections import deque
from dataclasses import dataclass, field

from fastapi import WebSocket

from app.server.access import FrameBudget

OBSERVER_RATE = 30.0  # states per second at most, per observer
DIRECT_QUEUE = 32  # messages meant for one client


@dataclass(eq=False)
class Client:
    websocket: WebSocket
    id: str
    address: str
    role: str = "observer"
    token: str | None = None
    bad_tokens: int = 0
    frames: FrameBudget = field(default_factory=FrameBudget)
    _direct: deque[str] = field(default_factory=lambda: deque(maxlen=DIRECT_QUEUE))
    _state: str | None = None
    _wake: asyncio.Event = field(default_factory=asyncio.Event)
    _last_state_at: float = -1e300
    sender: asyncio.Task | None = None

    @property
    def interval(self) -> float:
        return 0.0 if self.role == "operator" else 1.0 / OBSERVER_RATE

    def send(self, text: str) -> None:
        """A message for this client alone, sent before any pending state."""
        self._direct.append(text)
        self._wake.set()

    def offer_state(self, text: str) -> None:
        self._state = text
        self._wake.set()

    async def pump(self) -> None:
        ws = self.websocket
        while True:
            await self._wake.wait()
            self._wake.clear()
            while self._direct:
                await ws.send_text(self._direct.popleft())
            if self._state is None:
                continue
            wait = self._last_state_at + self.interval - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)  # newer states replace the pending one meanwhile
                while self._direct:
                    await ws.send_text(self._direct.popleft())
            text, self._state = self._state, None
            if text is not None:
                self._last_state_at = time.monotonic()
                await ws.send_text(text)

    async def close(self, last: str, code: int) -> None:
        """Stop the sender, deliver what was meant for this client and `last`, then close."""
        if self.sender is not None:
            self.sender.cancel()
        with contextlib.suppress(Exception):
            while self._direct:
                await self.websocket.send_text(self._direct.popleft())
            await self.websocket.send_text(last)
            await self.websocket.close(code=code)


class Hub:
    def __init__(self) -> None:
        self.connected: set[Client] = set()  # every open socket, handshake done or not
        self.clients: dict[str, Client] = {}  # admitted to the fan-out, by id
        self._ids = itertools.count(1)

    def connect(self, websocket: WebSocket) -> Client:
        client = websocket.client
        address = client.host if client is not None else "unknown"
        c = Client(websocket, f"client-{next(self._ids)}", address)
        c.sender = asyncio.create_task(c.pump())
        self.connected.add(c)
        return c

    def admit(self, client: Client, role: str, messages: list[str]) -> None:
        """End of the handshake: the client's own messages first, then the fan-out."""
        if client not in self.connected:
            return
        client.role = role
        for text in messages:
            client.send(text)
        self.clients[client.id] = client

    def change_role(self, client_id: str, role: str, messages: list[str]) -> None:
        """Control changed hands: tell the client before any state that reflects it."""
        client = self.clients.get(client_id)
        if client is not None:
            client.role = role
            for text in messages:
                client.send(text)

    def leave(self, client: Client) -> None:
        self.connected.discard(client)
        self.clients.pop(client.id, None)
        if client.sender is not None:
            client.sender.cancel()

    def publish_state(self, text: str) -> None:
        for client in self.clients.values():
            client.offer_state(text)

    def count(self, role: str) -> int:
        return sum(1 for c in self.clients.values() if c.role == role)

    async def close_all(self) -> None:
        for client in list(self.connected):
            with contextlib.suppress(Exception):
                await client.websocket.close(code=1001)
