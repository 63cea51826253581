"""Everything one running station holds: built in the app's lifespan, read by the routes."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import viser

from app.robot import Robot
from app.scene import ArmScene
from app.server import protocol
from app.server.access import AttemptLimiter, OriginPolicy
from app.server.hub import Hub
from app.server.metrics import Metrics
from app.server.pool import SolverPool
from app.server.scene_feed import SceneFeed
from app.teleop.control import ControlLoop
from app.teleop.persistence import Persister
from app.teleop.session import TeleopSession, TeleopState


@dataclass(frozen=True)
class Access:
    """Who may connect: tokens, origins, caps (see `access`)."""

    operator_token: str
    observer_token: str | None = None
    origins: OriginPolicy = field(default_factory=OriginPolicy)
    max_clients: int = 256
    limiter: AttemptLimiter = field(default_factory=AttemptLimiter)


@dataclass
class Station:
    robot: Robot
    access: Access
    session: TeleopSession  # read-only outside the control loop
    pool: SolverPool
    metrics: Metrics
    hub: Hub
    viser_server: viser.ViserServer
    scene: ArmScene
    loop: asyncio.AbstractEventLoop
    persister: Persister | None = None
    startup_problem: str | None = None
    control: ControlLoop = field(init=False)
    scene_feed: SceneFeed = field(init=False)
    started: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        self.scene_feed = SceneFeed(self.scene)
        self.control = ControlLoop(self.session, self.publish,
                                   self.persister.offer if self.persister else None)
        self.control.start()

    @property
    def viser_port(self) -> int:
        return self.viser_server.get_port()

    def publish(self, state: TeleopState, received: float | None) -> None:
        """On the control thread: serialise once, fan out on the event loop, draw the scene."""
        server_ms = None if received is None else 1000 * (time.perf_counter() - received)
        fields = protocol.state_fields(state, server_ms)
        text = protocol.StateMessage.model_validate(fields).model_dump_json()
        self.loop.call_soon_threadsafe(self.hub.publish_state, text)
        self.scene_feed.offer(fields, state.moving)
        if state.moving:
            self.metrics.solve_seconds.labels(method="dpso", source="teleop").observe(
                state.solve_time_ms / 1000)

    async def run(self, fn, publish: bool = False):
        """fn(session) on the control thread, awaited from the event loop."""
        return await asyncio.wrap_future(self.control.call(fn, publish))

    def close(self) -> None:
        self.hub.stop()
        self.control.stop()
        if self.persister is not None:
            self.persister.close()
        self.scene_feed.close()
        self.pool.shutdown()
        self.viser_server.stop()
