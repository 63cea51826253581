"""The teleop websocket clients and the state stream fanned out to them.

Each client has its own small outgoing queue and sender task, so a slow observer never delays
the operator: when its queue is full the oldest pending state is dropped (states are snapshots;
the newest one supersedes what it missed).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
from dataclasses import dataclass, field

from fastapi import WebSocket

QUEUE_SIZE = 32


@dataclass(eq=False)
class Client:
    websocket: WebSocket
    id: str
    role: str = "observer"
    token: str | None = None
    queue: asyncio.Queue = field(default_factory=lambda: asyncio.Queue(QUEUE_SIZE))
    sender: asyncio.Task | None = None

    def push(self, message: dict) -> None:
        if self.queue.full():
            with contextlib.suppress(asyncio.QueueEmpty):
                self.queue.get_nowait()
        self.queue.put_nowait(message)

    async def pump(self) -> None:
        while True:
            message = await self.queue.get()
            await self.websocket.send_json(message)


class Hub:
    def __init__(self) -> None:
        self.clients: set[Client] = set()
        self._ids = itertools.count(1)

    def join(self, websocket: WebSocket) -> Client:
        client = Client(websocket, f"client-{next(self._ids)}")
        client.sender = asyncio.create_task(client.pump())
        self.clients.add(client)
        return client

    def leave(self, client: Client) -> None:
        self.clients.discard(client)
        if client.sender is not None:
            client.sender.cancel()

    def broadcast(self, message: dict) -> None:
        for client in list(self.clients):
            client.push(message)

    def count(self, role: str) -> int:
        return sum(1 for c in self.clients if c.role == role)
