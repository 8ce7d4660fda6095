"""Playing recorded messages out at the pace they were captured."""

from __future__ import annotations

import time
from collections.abc import Callable

from slam.errors import SlamError


class Pacer:
    """Holds each message back until its capture stamp (s since epoch) is due, so that a file
    plays at the pace it was recorded, `speed` times faster; `speed` 0: no waiting. A live
    source paces itself. A daemon fed a file at full speed would take a second of IMU in a few
    milliseconds and refuse the other sensors' inputs of that second as too old."""

    def __init__(
        self,
        speed: float,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if speed < 0:
            raise SlamError(f"pace {speed} is negative")
        self.speed, self._clock, self._sleep = speed, clock, sleep
        self._origin: tuple[float, float] | None = None  # (clock, stamp) of the first message

    def wait(self, stamp: float) -> None:
        if not self.speed:
            return
        if self._origin is None:
            self._origin = (self._clock(), stamp)
            return
        start, first = self._origin
        delay = start + (stamp - first) / self.speed - self._clock()
        if delay > 0:
            self._sleep(delay)
