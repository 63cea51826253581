"""One viewer's own stage: what `ArmScene` asks of a viser server (a scene, a panel, atomic
groups, its viewers, the camera they start with), narrowed to one browser. A replay draws each
viewer's arm, plots and timeline on its own stage, so one viewer's play, pause or seek never
moves another's."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager

import viser


class ViewerStage:
    """One browser's scene and panel, offered the way a `viser.ViserServer` offers everyone's."""

    def __init__(self, client: viser.ClientHandle) -> None:
        self.client = client
        self.scene, self.gui = client.scene, client.gui
        self.initial_camera = client.camera

    def atomic(self) -> AbstractContextManager[None]:
        return self.client.atomic()

    def get_clients(self) -> dict[int, viser.ClientHandle]:
        return {self.client.client_id: self.client}

    def on_client_connect(self, callback: Callable[[viser.ClientHandle], None]) -> None:
        """The one viewer is already here."""
        callback(self.client)

    def on_client_disconnect(self, callback: Callable[[viser.ClientHandle], None]) -> None:
        """Nothing outlives the viewer on its own stage: the stage is dropped when it leaves."""
