"""Everything one running station holds: built in the app's lifespan, read by the routes."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass, field

import viser

from app.recording import CONTROL, ESTOP, STATE, ControlEvent, EstopEvent, Recorder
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
    recorder: Recorder | None = None  # None: operator sessions are not recorded
    control: ControlLoop = field(init=False)
    scene_feed: SceneFeed = field(init=False)
    started: float = field(default_factory=time.monotonic)

    def __post_init__(self) -> None:
        self._estop_reason = self.session.safety.estop_reason  # the last published one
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
        if self.recorder is not None:
            if state.estop_reason != self._estop_reason:
                latched = state.estop_reason is not None
                self.recorder.record(ESTOP, EstopEvent(
                    event="latch" if latched else "reset", operator=state.operator,
                    reason=state.estop_reason if latched else self._estop_reason))
            self.recorder.record(STATE, text)
        self._estop_reason = state.estop_reason
        if state.moving:
            self.metrics.solve_seconds.labels(method="dpso", source="teleop").observe(
                state.solve_time_ms / 1000)

    # ----- the audit trail (app.recording); safe from any thread, never waits for the disk --------
    def record(self, topic: str, payload: object) -> None:
        if self.recorder is not None:
            self.recorder.record(topic, payload)

    def control_changed(self, event: ControlEvent) -> None:
        """On the control thread: a claim or take begins a recorded session (a displaced
        holder's ends first), a release or disconnect ends it, a refused claim is noted."""
        if self.recorder is None:
            return
        if event.event in ("claim", "take"):
            if event.other is not None:
                self.recorder.end(ControlEvent(event="displace", client=event.other,
                                               address=event.other_address, other=event.client,
                                               other_address=event.address))
            self.recorder.begin(event, self.session.safety.estop_reason)
        elif event.event in ("release", "disconnect"):
            self.recorder.end(event)
        else:
            self.recorder.record(CONTROL, event)

    async def run(self, fn, publish: bool = False):
        """fn(session) on the control thread, awaited from the event loop."""
        return await asyncio.wrap_future(self.control.call(fn, publish))

    def close(self) -> None:
        self.hub.stop()
        self.control.stop()
        if self.recorder is not None:
            self.recorder.close()
        if self.persister is not None:
            self.persister.close()
        self.scene_feed.close()
        self.pool.shutdown()
        self.viser_server.stop()
