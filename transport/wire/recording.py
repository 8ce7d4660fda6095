"""Recordings: JSON Lines, one wire message per line, flushed as written (docs/recording.md).

Line 1 is a header {"schema": "asv.recording/1", "vessel": ..., "created": ...}; every other line
is {"key": <key suffix>, "received": <s since epoch>, "message": <wire message>}.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

from slam.errors import RecordingError
from slam.measurements import ImuSample, Measurement
from transport.wire import strict_json
from transport.wire.schema import (
    Message,
    SchemaError,
    decode_recorded,
    encode,
    from_measurement,
    from_measurements,
    key_for,
)

RECORDING_SCHEMA = "asv.recording/1"
RECORDING_NAME = "recording.jsonl"


class RecordingWriter:
    """Appends messages; each line is flushed (and optionally fsync'ed) before `write` returns."""

    def __init__(self, path: Path, vessel: str, fsync: bool = False) -> None:
        self.path = Path(path)
        self.fsync = fsync
        new = not self.path.exists() or self.path.stat().st_size == 0
        if not new:
            _truncate_torn_tail(self.path)
        self._file = self.path.open("a", encoding="utf-8")
        self.size = self.path.stat().st_size  # bytes, kept up to date by each write
        if new:
            header = {"schema": RECORDING_SCHEMA, "vessel": vessel, "created": time.time()}
            self._write_line(strict_json.dumps(header))

    def write(
        self, message: Message, received: float | None = None, encoded: str | None = None
    ) -> None:
        """Append `message` (`encoded`: its `encode`, when the caller has it already)."""
        stamp = time.time() if received is None else float(received)
        text = encode(message) if encoded is None else encoded
        line = f'{{"key":"{key_for(message)}","received":{stamp!r},"message":{text}}}'
        self._write_line(line)

    def _write_line(self, line: str) -> None:
        self._file.write(line + "\n")
        self._file.flush()
        self.size += len(line.encode()) + 1
        if self.fsync:
            os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _truncate_torn_tail(path: Path) -> None:
    """Cut a last line that a killed process left without its newline, so appends stay whole."""
    with path.open("rb+") as file:
        data = file.read()
        if data.endswith(b"\n"):
            return
        file.truncate(data.rfind(b"\n") + 1)


def write_measurements(
    path: Path,
    vessel: str,
    measurements: list[Measurement],
    arrivals: list[float] | None = None,
    imu_batch: int = 10,
) -> int:
    """Write measurements (in arrival order) as wire messages, IMU samples batched; `arrivals`
    are the receive times (default: the capture stamps). Returns the lines written."""
    received = arrivals or [m.stamp for m in measurements]
    lines = 0
    pending: list[ImuSample] = []
    Path(path).unlink(missing_ok=True)
    with RecordingWriter(path, vessel) as writer:
        for measurement, arrival in zip(measurements, received, strict=True):
            if isinstance(measurement, ImuSample):
                pending.append(measurement)
                if len(pending) == imu_batch:
                    writer.write(from_measurements(pending), received=arrival)
                    pending, lines = [], lines + 1
                continue
            writer.write(from_measurement(measurement), received=arrival)
            lines += 1
        if pending:
            writer.write(from_measurements(pending), received=received[-1])
            lines += 1
    return lines


def recorded_lines(path: Path) -> int:
    """The whole message lines of a recording (a torn last line is not one)."""
    with Path(path).open("rb") as file:
        newlines = sum(chunk.count(b"\n") for chunk in iter(lambda: file.read(1 << 20), b""))
    return max(0, newlines - 1)  # the header's


def read_header(path: Path) -> dict:
    try:
        with Path(path).open(encoding="utf-8") as file:
            header = json.loads(file.readline())
    except FileNotFoundError:
        raise RecordingError(f"recording not found: {path}") from None
    except json.JSONDecodeError as error:
        raise RecordingError(f"{path}: header is not JSON: {error}") from None
    if header.get("schema") != RECORDING_SCHEMA:
        raise RecordingError(f"{path}: not an asv-slam recording (schema {header.get('schema')!r})")
    return header


def read_messages(path: Path, skip: int = 0) -> Iterator[tuple[float, Message]]:
    """(received time, message) for each line after the first `skip` (not decoded); a torn last
    line (crash mid-write) is skipped."""
    read_header(path)
    with Path(path).open(encoding="utf-8") as file:
        file.readline()
        for number, line in enumerate(file, start=2):
            if number - 2 < skip:
                continue
            if not line.endswith("\n"):
                return  # the process died while writing this line: it was never acknowledged
            try:
                received, message = decode_recorded(line)
            except SchemaError as error:
                raise RecordingError(f"{path}:{number}: {error}") from None
            yield received, message
