"""The daemon's input queue: from Zenoh's receive callback to its worker, bounded by count and by
the payload bytes it holds (10,000 messages of 10 MiB would be 100 GB; a count alone bounds
nothing)."""

from __future__ import annotations

import queue
from dataclasses import dataclass


@dataclass(frozen=True)
class Input:
    """One sample as it arrived: key, payload, encoding, receive time (s since epoch)."""

    key: str
    payload: bytes
    encoding: str
    received: float


class InputQueue(queue.Queue):
    """A FIFO of `Input` refusing the newest (queue.Full) past `maxsize` items or `max_bytes`
    of payload; one item larger than `max_bytes` still fits an empty queue (the payload size
    limit, checked at decode, refuses it with its reason)."""

    def __init__(self, maxsize: int, max_bytes: int) -> None:
        super().__init__(maxsize)
        self.max_bytes = max_bytes
        self.bytes = 0

    def put_nowait(self, item: Input) -> None:
        with self.mutex:
            if self._qsize() and self.bytes + len(item.payload) > self.max_bytes:
                raise queue.Full
        super().put_nowait(item)

    def _put(self, item: Input) -> None:  # under the queue's mutex
        self.bytes += len(item.payload)
        super()._put(item)

    def _get(self) -> Input:  # under the queue's mutex
        item = super()._get()
        self.bytes -= len(item.payload)
        return item
