"""Who holds the operator controls: one client at a time.

A second client that types the right passcode is told who holds the controls and since
when, instead of sharing them: two people steering one arm from two pages is the accident
the passcode is there to prevent. The holder frees them by pressing Release or by leaving.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Holder:
    """The client that holds the operator controls."""

    client_id: int
    address: str  # its network address, as the websocket saw it
    since: float  # when it took them [s since the epoch]

    def describe(self, now: float | None = None) -> str:
        now = time.time() if now is None else now
        ago_s = max(0, round(now - self.since))
        clock = time.strftime("%H:%M:%S", time.localtime(self.since))
        ago = f"{ago_s} s" if ago_s < 120 else f"{ago_s // 60} min"
        return f"client {self.client_id} at {self.address}, since {clock} ({ago} ago)"


@dataclass
class CommandLock:
    """The one holder of the operator controls (None: free)."""

    clock: Callable[[], float] = time.time
    _holder: Holder | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def acquire(self, client_id: int, address: str) -> Holder:
        """Take the controls if they are free (or already this client's); returns the
        holder after the call: this client's own record when it got them."""
        with self._lock:
            if self._holder is None:
                self._holder = Holder(client_id, address, self.clock())
            return self._holder

    def release(self, client_id: int) -> bool:
        """Free the controls if ``client_id`` holds them; whether it did."""
        with self._lock:
            if self._holder is None or self._holder.client_id != client_id:
                return False
            self._holder = None
            return True

    def holds(self, client_id: int) -> bool:
        with self._lock:
            return self._holder is not None and self._holder.client_id == client_id

    @property
    def holder(self) -> Holder | None:
        with self._lock:
            return self._holder
