"""Everything one running station holds: built in the app's lifespan, read by the routes."""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import viser

from app.robot import Robot
from app.scene import ArmScene
from app.server.hub import Hub
from app.server.metrics import Metrics
from app.server.pool import SolverPool
from app.teleop.session import TeleopSession


@dataclass
class Station:
    robot: Robot
    operator_token: str
    session: TeleopSession
    pool: SolverPool
    metrics: Metrics
    hub: Hub
    viser_server: viser.ViserServer
    scene: ArmScene
    # One thread owns the teleop session, so samples are applied in arrival order.
    teleop_thread: ThreadPoolExecutor = field(
        default_factory=lambda: ThreadPoolExecutor(max_workers=1, thread_name_prefix="teleop"))
    started: float = field(default_factory=time.monotonic)

    @property
    def viser_port(self) -> int:
        return self.viser_server.get_port()

    async def in_teleop_thread(self, fn, *args):
        return await asyncio.get_running_loop().run_in_executor(self.teleop_thread, fn, *args)

    def close(self) -> None:
        self.teleop_thread.shutdown(wait=False, cancel_futures=True)
        self.pool.shutdown()
        self.viser_server.stop()
