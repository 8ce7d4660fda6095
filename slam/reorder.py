"""A time-ordering buffer: measurements go in in arrival order and come out in capture order."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator

from slam.measurements import Measurement
from slam.sensors import kind_of


class Watermark:
    """The newest capture time seen, and what is too old to be put in order behind it."""

    def __init__(self, lag: float) -> None:
        self.lag = lag
        self.watermark = float("-inf")
        self.released_until = float("-inf")

    def is_too_old(self, stamp: float) -> bool:
        return stamp < max(self.released_until, self.watermark - self.lag)

    def see(self, stamp: float) -> None:
        self.watermark = max(self.watermark, stamp)


class ReorderBuffer(Watermark):
    """Holds each measurement until nothing older can still arrive within `lag` seconds.

    The watermark is the newest capture time seen. A measurement is released once its stamp is at
    least `lag` behind the watermark, so anything delivered out of order within the lag is
    processed in exactly the order it would have been had it arrived in order.
    """

    def __init__(self, lag: float) -> None:
        super().__init__(lag)
        self._heap: list[tuple[float, int, int, Measurement]] = []
        self._sequence = itertools.count()

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, measurement: Measurement) -> None:
        stamp = measurement.stamp
        rank = kind_of(measurement).rank
        heapq.heappush(self._heap, (stamp, rank, next(self._sequence), measurement))
        self.see(stamp)

    def pop_ready(self) -> Iterator[Measurement]:
        horizon = self.watermark - self.lag
        while self._heap and self._heap[0][0] <= horizon:
            yield self._pop()

    def has_ready(self) -> bool:
        """Whether a measurement is waiting to be released (the owner is behind)."""
        return bool(self._heap) and self._heap[0][0] <= self.watermark - self.lag

    def drain(self) -> Iterator[Measurement]:
        while self._heap:
            yield self._pop()

    def pending(self) -> list[Measurement]:
        """The buffered measurements in capture order (for propagating a live pose)."""
        return [entry[3] for entry in sorted(self._heap)]

    def _pop(self) -> Measurement:
        stamp, _, _, measurement = heapq.heappop(self._heap)
        self.released_until = max(self.released_until, stamp)
        return measurement
