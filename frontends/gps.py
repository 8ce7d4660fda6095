"""GPS front-end: NMEA from a file, UDP (10110, the marine convention), TCP or a serial port
(`frontends.sources`), to GPS fixes published over Zenoh or written to a recording."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator

from frontends.nmea import NmeaAssembler
from slam.measurements import Attitude, GpsFix

log = logging.getLogger(__name__)


def run_gps(
    lines: Iterator[str],
    sink: Callable[[GpsFix | Attitude], None],
    assembler: NmeaAssembler | None = None,
) -> NmeaAssembler:
    """Parse `lines` until they end, handing each complete fix to `sink`."""
    assembler = assembler or NmeaAssembler()
    for line in lines:
        for fix in assembler.feed(line):
            sink(fix)
    for fix in assembler.flush():
        sink(fix)
    log.info("NMEA done: %s", dict(assembler.counts))
    return assembler
