"""Who the clients are to people: the display names they gave (hello's or take's `name`).

Client ids stay what the audit trail and the protocol key on; a name is only shown beside one
("Ada (client-3)"). Set on the event loop, read on any thread (the control thread names the
operator in each state): single dict operations, so no lock is needed.
"""

from __future__ import annotations


class People:
    def __init__(self) -> None:
        self._names: dict[str, str] = {}

    def named(self, client_id: str, name: str | None) -> None:
        """`client_id` is known as `name` from now on (None: keeps the name it had)."""
        if name is not None:
            self._names[client_id] = name

    def forget(self, client_id: str) -> None:
        self._names.pop(client_id, None)

    def name(self, client_id: str | None) -> str | None:
        return None if client_id is None else self._names.get(client_id)

    def who(self, client_id: str) -> str:
        """The client as a log line names it: its name with its id, or its id alone."""
        name = self._names.get(client_id)
        return f"{name} ({client_id})" if name else client_id
