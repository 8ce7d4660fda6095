"""Idempotent intake: a message delivered twice (a retrying publisher, a bridge that loops, a
recording played into a daemon that recorded it) is applied once."""

from __future__ import annotations

import hashlib
from collections import deque

from transport.wire.schema import Message, capture_stamp, encode


class RecentMessages:
    """Fingerprints (key and canonical content) of the messages accepted within the last
    `window` s of capture time: an exact duplicate is one among them. Older ones are forgotten,
    and a duplicate that old is refused as too old anyway by the reorder lag."""

    def __init__(self, window: float) -> None:
        self.window = window
        self._seen: set[tuple[str, bytes]] = set()
        self._arrivals: deque[tuple[float, tuple[str, bytes]]] = deque()
        self._newest = float("-inf")

    def __len__(self) -> int:
        return len(self._seen)

    def seen_before(self, key: str, message: Message) -> bool:
        """Whether `message` on `key` was accepted before; remembers it when not."""
        digest = hashlib.blake2b(encode(message).encode(), digest_size=16).digest()
        fingerprint = (key, digest)
        if fingerprint in self._seen:
            return True
        stamp = capture_stamp(message)
        self._seen.add(fingerprint)
        self._arrivals.append((stamp, fingerprint))
        self._newest = max(self._newest, stamp)
        horizon = self._newest - self.window
        while self._arrivals and self._arrivals[0][0] < horizon:
            self._seen.discard(self._arrivals.popleft()[1])
        return False
