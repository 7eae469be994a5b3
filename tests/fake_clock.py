"""A fake monotonic clock for the drivers' ``clock=`` / ``sleep=`` keywords.

Time moves only when the code under test sleeps (or the test calls :meth:`FakeClock.advance`),
so a timeout is reached after exactly the polls it takes, whatever the machine's load: timing
tests on it are deterministic and need no wall-clock windows.
"""

from __future__ import annotations

import threading
import time

__all__ = ["FakeClock"]


class FakeClock:
    """Monotonic seconds that advance by what :meth:`sleep` is asked to wait.

    Keyword Args:
        start: the first reading.
        real_sleep: also sleep this fraction of each wait in real time, for code that talks to a
            peer running on its own (real-time) thread; the readings stay the fake ones.

    Examples:
        >>> clock = FakeClock()
        >>> clock.sleep(0.25); clock()
        1000.25
    """

    def __init__(self, *, start: float = 1000.0, real_sleep: float = 0.0):
        self.now = float(start)
        self.real_sleep = float(real_sleep)
        self.sleeps: list[float] = []
        self._lock = threading.Lock()

    def __call__(self) -> float:
        with self._lock:
            return self.now

    def advance(self, seconds: float) -> None:
        """Move the clock forward by ``seconds``."""
        with self._lock:
            self.now += max(0.0, float(seconds))

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` on this clock (and ``real_sleep`` of them in real time)."""
        self.sleeps.append(float(seconds))
        if self.real_sleep:
            time.sleep(max(0.0, seconds) * self.real_sleep)
        self.advance(seconds)
