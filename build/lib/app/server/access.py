"""Who may talk to the teleop websocket and the viser proxy: Origin, token guessing, bad frames.

- Origin: a browser page may connect only from this station's own origin (the Host it asked
  for) or one listed with --allowed-origin; a client without an Origin header (not a browser) is
  let in and governed by the token. Any web page the operator visits could otherwise open a
  socket to the station from the operator's browser.
- Token guessing: after FREE_FAILURES wrong tokens from one address, every further check from it
  (right or wrong) is refused for a backoff that doubles with each failure, up to MAX_BACKOFF s;
  a success or QUIET s without failures forgets the address. Each socket is closed after
  SOCKET_FAILURES wrong tokens.
- Bad frames: a token bucket per socket (BAD_FRAME_BURST, refilled at BAD_FRAME_RATE per s); a
  client that empties it is closed.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from urllib.parse import urlsplit

FREE_FAILURES = 5
MAX_BACKOFF = 60.0  # s
QUIET = 300.0  # s
MAX_ADDRESSES = 4096
SOCKET_FAILURES = 3
BAD_FRAME_BURST = 20
BAD_FRAME_RATE = 2.0  # per s


def _origin_key(origin: str) -> str:
    parts = urlsplit(origin.strip().lower())
    return f"{parts.scheme}://{parts.netloc}"


@dataclass(frozen=True)
class OriginPolicy:
    allowed: frozenset[str] = frozenset()

    @classmethod
    def of(cls, origins: tuple[str, ...] | list[str]) -> OriginPolicy:
        return cls(frozenset(_origin_key(o) for o in origins))

    def allows(self, origin: str | None, host: str | None, scheme: str) -> bool:
        """Same origin (scheme and Host), or listed; no Origin at all is a non-browser client."""
        if origin is None:
            return True
        key = _origin_key(origin)
        if host is not None and key == f"{'https' if scheme in ('https', 'wss') else 'http'}://" \
                                       f"{host.strip().lower()}":
            return True
        return key in self.allowed


@dataclass
class _Record:
    failures: int = 0
    last_failure: float = 0.0
    blocked_until: float = 0.0


@dataclass
class AttemptLimiter:
    """Per-address backoff on wrong tokens (bounded memory: the oldest addresses are forgotten)."""

    free_failures: int = FREE_FAILURES
    _records: OrderedDict[str, _Record] = field(default_factory=OrderedDict)

    def retry_after(self, address: str, now: float) -> float:
        """Seconds this address must still wait before its next token check (0: go ahead)."""
        record = self._records.get(address)
        if record is None:
            return 0.0
        if now - record.last_failure > QUIET:
            del self._records[address]
            return 0.0
        return max(0.0, record.blocked_until - now)

    def failed(self, address: str, now: float) -> None:
        record = self._records.pop(address, None) or _Record()
        record.failures += 1
        record.last_failure = now
        extra = record.failures - self.free_failures
        if extra > 0:
            record.blocked_until = now + min(MAX_BACKOFF, 2.0 ** (extra - 1))
        self._records[address] = record
        while len(self._records) > MAX_ADDRESSES:
            self._records.popitem(last=False)

    def succeeded(self, address: str) -> None:
        self._records.pop(address, None)


@dataclass
class FrameBudget:
    """Token bucket of bad frames one socket may send before it is closed."""

    tokens: float = BAD_FRAME_BURST
    updated: float | None = None

    def spend(self, now: float) -> bool:
        """Count one bad frame; False when the budget is exhausted."""
        if self.updated is not None:
            self.tokens = min(BAD_FRAME_BURST, self.tokens + (now - self.updated) * BAD_FRAME_RATE)
        self.updated = now
        self.tokens -= 1
        return self.tokens >= 0
