"""Quarantine: the measurements whose processing failed (refused as `poison`), listed beside the
recording so that recovery skips them. The recording keeps every accepted message as it came
(nothing acknowledged is ever rewritten); the quarantine says which of them never to apply."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

from slam.estimator import Estimator
from slam.measurements import Decision, Measurement
from slam.sensors import kind_of
from transport.wire import strict_json
from transport.wire.schema import Message, to_measurements

log = logging.getLogger(__name__)

QUARANTINE_NAME = "quarantine.jsonl"


class Quarantine:
    """The quarantined measurements of one data folder, by (key, capture stamp)."""

    def __init__(self, data_dir: Path | None) -> None:
        self.path = None if data_dir is None else Path(data_dir) / QUARANTINE_NAME
        self._entries: set[tuple[str, float]] = set()
        if self.path is not None and self.path.exists():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                if line.endswith("}"):  # a torn last line (a crash mid-write) is not an entry
                    entry = json.loads(line)
                    self._entries.add((entry["key"], float(entry["stamp"])))

    def __len__(self) -> int:
        return len(self._entries)

    def holds(self, measurement: Measurement) -> bool:
        return (
            bool(self._entries)
            and (kind_of(measurement).key_of(measurement), measurement.stamp) in self._entries
        )

    def feed(self, estimator: Estimator, received: float, message: Message) -> None:
        """Queue a recorded message's measurements (all but the quarantined ones) as the daemon
        took them in, and process what the reorder lag releases: recovery and replay alike."""
        for measurement in to_measurements(message):
            if not self.holds(measurement):
                estimator.queue(measurement, received_at=received)
        estimator.process_ready()

    def add(self, decision: Decision) -> None:
        """Quarantine the measurement a poison decision refused (written through to disk)."""
        self._entries.add((decision.key, decision.stamp))
        if self.path is None:
            return
        entry = {"key": decision.key, "stamp": decision.stamp, "detail": decision.detail[:500]}
        with self.path.open("a", encoding="utf-8") as file:
            file.write(strict_json.dumps(entry) + "\n")
            file.flush()
            os.fsync(file.fileno())
        log.warning("quarantined %s at %.6f: %s", decision.key, decision.stamp, decision.detail)
