"""Idempotent intake: a message delivered twice (a retrying publisher, a bridge that loops, a
recording played into a daemon that recorded it) is applied once."""

from __future__ import annotations

import hashlib
from collections import deque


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

    def seen_before(self, key: str, encoded: str, stamp: float) -> bool:
        """Whether the message on `key` whose canonical encoding is `encoded` (capture time
        `stamp`) was accepted before; remembers it when not."""
        digest = hashlib.blake2b(encoded.encode(), digest_size=16).digest()
        fingerprint = (key, digest)
        if fingerprint in self._seen:
            return True
        self._seen.add(fingerprint)
        self._arrivals.append((stamp, fingerprint))
        self._newest = max(self._newest, stamp)
        horizon = self._newest - self.window
        while self._arrivals and self._arrivals[0][0] < horizon:
            self._seen.discard(self._arrivals.popleft()[1])
        return False
