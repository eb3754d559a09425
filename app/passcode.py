"""The operator passcode: generating one, and limiting how fast it can be guessed."""

from __future__ import annotations

import base64
import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

GENERATED_BITS = 80  # a generated passcode's entropy: 16 base32 characters


def generate_passcode() -> str:
    """80 random bits as 16 lower-case base32 characters in groups of four (no padding)."""
    code = base64.b32encode(secrets.token_bytes(GENERATED_BITS // 8)).decode().lower()
    return "-".join(code[i : i + 4] for i in range(0, len(code), 4))


def passcode_matches(typed: str, passcode: str) -> bool:
    """Constant-time comparison (the time taken says nothing about how much was right)."""
    return hmac.compare_digest(typed.encode(), passcode.encode())


@dataclass(frozen=True)
class UnlockLimitConfig:
    """How many wrong passcodes a client may type, and the back-off after that."""

    free_attempts: int = 3  # wrong passcodes before any wait
    first_wait_s: float = 2.0  # the wait after the first wrong one past the free ones [s]
    growth: float = 2.0  # each further wrong passcode multiplies the wait by this
    max_wait_s: float = 600.0  # the longest wait [s]


@dataclass
class _Record:
    failures: int = 0
    blocked_until: float = 0.0


@dataclass
class UnlockLimiter:
    """Wrong passcodes counted per key (the client's address: a reconnect is the same
    guesser), with a growing wait once the free attempts are spent."""

    config: UnlockLimitConfig = UnlockLimitConfig()
    clock: Callable[[], float] = time.monotonic
    _records: dict[str, _Record] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def wait_s(self, key: str) -> float:
        """Seconds until ``key`` may try again (0: now)."""
        with self._lock:
            rec = self._records.get(key)
            return 0.0 if rec is None else max(0.0, rec.blocked_until - self.clock())

    def failed(self, key: str) -> float:
        """Count a wrong passcode from ``key``; returns the wait it now has [s]."""
        c = self.config
        with self._lock:
            rec = self._records.setdefault(key, _Record())
            rec.failures += 1
            over = rec.failures - c.free_attempts
            if over > 0:
                wait = min(c.first_wait_s * c.growth ** (over - 1), c.max_wait_s)
                rec.blocked_until = self.clock() + wait
            return max(0.0, rec.blocked_until - self.clock())

    def succeeded(self, key: str) -> None:
        with self._lock:
            self._records.pop(key, None)

    def failures(self, key: str) -> int:
        with self._lock:
            rec = self._records.get(key)
            return 0 if rec is None else rec.failures
