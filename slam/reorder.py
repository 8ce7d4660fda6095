"""A time-ordering buffer: measurements go in in arrival order and come out in capture order."""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Iterator

from slam.config import EstimatorConfig
from slam.measurements import Measurement
from slam.sensors import kind_of


def known(stamp: float) -> float | None:
    """A clock's stamp, or None before it has one (its -inf): status fields are null then."""
    return None if stamp == float("-inf") else stamp


class Watermark:
    """The newest capture time seen, what is too old to be put in order behind it, and what is
    too far ahead of it to be believed alone.

    A stamp more than `max_jump` s ahead of the newest one is a candidate clock jump: refused,
    unless `confirmations` measurements in a row (none on the old time base between them) agree
    on the new time base; the one that completes them is admitted and the jump recorded in
    `jumps`. One glitched message never moves the clock; a real clock change does, once.
    """

    def __init__(self, lag: float, max_jump: float = float("inf"), confirmations: int = 1) -> None:
        self.lag = lag
        self.max_jump = max_jump
        self.confirmations = confirmations
        self.watermark = float("-inf")
        self.released_until = float("-inf")
        self.jumps: list[tuple[float, float]] = []  # (old watermark, new stamp)
        self._candidates: list[float] = []

    @classmethod
    def from_config(cls, config: EstimatorConfig):
        return cls(config.lag, config.max_stamp_jump, config.jump_confirmations)

    def is_too_old(self, stamp: float) -> bool:
        return stamp < max(self.released_until, self.watermark - self.lag)

    def jump_ahead(self, stamp: float) -> float:
        """How far `stamp` is ahead of the newest capture time, when more than `max_jump`;
        else 0 (and a measurement on the old time base breaks a run of candidates)."""
        ahead = stamp - self.watermark
        if self.watermark == float("-inf") or ahead <= self.max_jump:
            self._candidates.clear()
            return 0.0
        return ahead

    def confirm_jump(self, stamp: float) -> bool:
        """Count a candidate on a new time base; True when it completes a consistent run."""
        if self._candidates and abs(stamp - self._candidates[-1]) > self.max_jump:
            self._candidates.clear()  # not the same new time base as the run so far
        self._candidates.append(stamp)
        if len(self._candidates) < self.confirmations:
            return False
        self.jumps.append((self.watermark, stamp))
        self._candidates.clear()
        return True

    def see(self, stamp: float) -> None:
        self.watermark = max(self.watermark, stamp)


class ReorderBuffer(Watermark):
    """Holds each measurement until nothing older can still arrive within `lag` seconds.

    The watermark is the newest capture time seen. A measurement is released once its stamp is at
    least `lag` behind the watermark, so anything delivered out of order within the lag is
    processed in exactly the order it would have been had it arrived in order.
    """

    def __init__(self, lag: float, max_jump: float = float("inf"), confirmations: int = 1) -> None:
        super().__init__(lag, max_jump, confirmations)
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
