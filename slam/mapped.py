"""The static landmarks' positions and covariances as of an iSAM2 update, made again only where
the update can have changed them, with a log of which those were. No I/O.

After each update every map, obstacle and snapshot query reads the mapped landmarks, and a
1,000-buoy map took 5 ms to make them all again and 13 ms more for the map's sender to find the
few that had moved (benchmarks/results/scale.md). A landmark's estimate is its linearization
point plus iSAM2's delta: where neither changed, nor did it. The deltas of all of them come from
iSAM2 in one call (40 us for 600), so the comparison costs next to nothing and the Python work
is for the landmarks an update touched.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

Entry = tuple[np.ndarray, np.ndarray]  # position (m, map frame), 3x3 covariance (m^2)


class MappedTable:
    """`entries` as of graph update `version`, and for each refresh (`serial`) since the last
    whole remake the ids whose entry was made again or left (`changed_since`)."""

    def __init__(self, log_length: int = 1024) -> None:
        self.entries: dict[int, Entry] = {}
        self.version = -1
        self.serial = 0  # counts refreshes and remakes: what a reader's changes run from
        self.stale = True  # the next refresh remakes every entry
        self._ids: list[int] = []  # the entries' ids, in the order of `_deltas`' rows
        self._deltas = np.zeros((0, 3))  # iSAM2's delta of each when its entry was made
        self._log: deque[tuple[int, frozenset[int]]] = deque(maxlen=log_length)
        self._log_from = -1  # the version the log's changes start after

    def remake(self, entries: dict[int, Entry], version: int, deltas_of: Callable) -> None:
        """Every entry made again (`deltas_of(ids)`: their deltas now): there is nothing to tell
        a reader but that."""
        self.entries, self.version, self.stale = entries, version, False
        self.serial += 1
        self._ids = list(entries)
        self._deltas = deltas_of(self._ids)
        self._log.clear()
        self._log_from = self.serial

    def refresh(
        self, version: int, touched: set[int], mapped: Callable, make: Callable, deltas_of: Callable
    ) -> None:
        """As of `version`: the entries of the ids `touched` (changed in the book, or in their
        marginal) and of those whose delta changed, made again (`make(ids)`) where they are
        `mapped(id)` and out where not. A new dict: a reader may hold the one before."""
        deltas = deltas_of(self._ids)
        moved = np.flatnonzero((deltas != self._deltas).any(axis=1))
        candidates = touched | {self._ids[i] for i in moved}
        made = make([i for i in candidates if mapped(i)])
        gone = {i for i in candidates if i in self.entries and i not in made}
        entries = self.entries
        if made or gone:
            entries = dict(entries)
            entries.update(made)
            for landmark_id in gone:
                del entries[landmark_id]
        if len(entries) != len(self._ids) or gone:
            self._ids = list(entries)
            deltas = deltas_of(self._ids)
        self.serial += 1
        if len(self._log) == self._log.maxlen:
            self._log_from = self._log[0][0]
        self._log.append((self.serial, frozenset(made) | frozenset(gone)))
        self.entries, self.version, self._deltas = entries, version, deltas

    def changed_since(self, serial: int) -> set[int] | None:
        """The ids made again or gone after refresh `serial`, or None where the log does not
        reach back that far (a reader must then compare every entry)."""
        if serial < self._log_from:
            return None
        changed: set[int] = set()
        for logged, ids in reversed(self._log):
            if logged <= serial:
                break
            changed |= ids
        return changed
