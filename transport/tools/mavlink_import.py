"""`slam import LOG.tlog|LOG.bin --out recording.jsonl`: an autopilot's log as a recording, so
`slam replay` runs on it.

- A MAVLink telemetry log (.tlog: a ground station's or companion's, each packet after its
  receive time) is converted as the bridge converts the live link (transport.mavlink.inbound).
  The time base is the log's first SYSTEM_TIME with a Unix time (read ahead), else the receive
  time of the first boot-stamped message (the link's latency off, a constant).
- An ArduPilot DataFlash log (.bin: the autopilot's own SD-card log) gives GPS (with GPA's
  accuracies), IMU (the first instance) and ATT. Each GPS record carries its GPS week and ms: the
  fix's own time, and the offset of the log's microseconds since boot (`TimeUS`) for the rest.
"""

from __future__ import annotations

import logging
from pathlib import Path

from slam.errors import SlamError
from transport.mavlink.dataflash import DataflashInput, gps_time
from transport.mavlink.inbound import MavlinkInput
from transport.mavlink.link import open_link
from transport.service.config import ServiceConfig
from transport.wire.recording import RecordingWriter
from transport.wire.schema import from_measurement

log = logging.getLogger(__name__)


def _messages(path: Path):
    link = open_link(str(path))
    try:
        while True:
            try:
                message = link.recv_match()
            except Exception as error:  # pymavlink's own errors on a torn or foreign file
                raise SlamError(f"{path}: not a MAVLink telemetry log: {error}") from None
            if message is None:
                return
            yield message
    finally:
        link.close()


def _boot_offset(path: Path) -> tuple[float, str] | None:
    """Unix time - boot time from the log's first SYSTEM_TIME with a Unix time, else from the
    first boot-stamped message's receive time."""
    for message in _messages(path):
        kind = message.get_type()
        if kind == "SYSTEM_TIME" and message.time_unix_usec > 0:
            return message.time_unix_usec / 1e6 - message.time_boot_ms / 1e3, "system_time"
        if hasattr(message, "time_boot_ms"):
            return message._timestamp - message.time_boot_ms / 1e3, "receive_time"
    return None


def import_mavlink_log(path: Path, out: Path, config: ServiceConfig) -> dict:
    """Write what `path` (a .tlog or a DataFlash .bin) holds of GPS, IMU and attitude as the
    recording `out`."""
    kind = path.suffix.lower()
    if kind not in (".tlog", ".bin"):
        raise SlamError(f"{path}: not a MAVLink telemetry log (.tlog) or DataFlash log (.bin)")
    if not path.is_file():
        raise SlamError(f"{path}: no such file")
    if kind == ".bin":
        return _import_dataflash(path, out, config)
    converter = MavlinkInput(config, uere=config.mavlink.uere)
    offset = _boot_offset(path)
    if offset is not None:
        converter.time_base.set(*offset)
    written = 0
    with RecordingWriter(out, config.vessel.name) as writer:
        for message in _messages(path):
            if message.get_type() == "BAD_DATA":
                converter.counts["bad_data"] += 1
                continue
            for measurement in converter.feed(message):
                try:
                    writer.write(from_measurement(measurement), received=message._timestamp)
                    written += 1
                except ValueError as error:
                    converter.counts["refused_by_schema"] += 1
                    log.warning("not written, the schema refuses it: %s", error)
    decoded = sum(
        n for kind, n in converter.counts.items() if kind.isupper() and kind != "BAD_DATA"
    )
    if not decoded:
        raise SlamError(f"{path}: no MAVLink message in it ({dict(converter.counts)})")
    if not written:
        raise SlamError(f"{path}: no GPS, IMU or attitude message ({dict(converter.counts)})")
    return {"written": written, "time_base": offset[1] if offset else None, **converter.counts}


def _import_dataflash(path: Path, out: Path, config: ServiceConfig) -> dict:
    converter = DataflashInput(config)
    offset = None
    for record in _messages(path):  # read ahead: the first GPS time gives the boot offset
        if record.get_type() == "GPS" and record.GWk > 0:
            offset = gps_time(record.GWk, record.GMS) - record.TimeUS / 1e6
            break
    if offset is None:
        raise SlamError(f"{path}: no GPS record with a GPS time: the log has no time base")
    converter.offset = offset
    written = 0
    with RecordingWriter(out, config.vessel.name) as writer:
        for record in _messages(path):
            for measurement in converter.feed(record):
                writer.write(from_measurement(measurement), received=measurement.stamp)
                written += 1
        for measurement in converter.flush():
            writer.write(from_measurement(measurement), received=measurement.stamp)
            written += 1
    if not written:
        raise SlamError(f"{path}: no GPS, IMU or attitude record ({dict(converter.counts)})")
    return {"written": written, "time_base": "gps_time", **converter.counts}
