"""GPS front-end: NMEA from a file, UDP (10110, the marine convention), TCP or a serial port, to
GPS fixes published over Zenoh or written to a recording.

Sources: `file:PATH`, `udp:PORT` (or `udp:HOST:PORT`), `tcp:HOST:PORT`, `serial:DEVICE[:BAUD]`
(any pyserial URL, e.g. `serial:/dev/ttyUSB0:115200` or `serial:loop://`).
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable, Iterator
from pathlib import Path

from frontends.nmea import NmeaAssembler
from slam.errors import SlamError
from slam.measurements import GpsFix

log = logging.getLogger(__name__)


class SourceError(SlamError):
    """An NMEA source specification that cannot be opened."""


def _file_lines(path: str) -> Iterator[str]:
    try:
        with Path(path).open(encoding="ascii", errors="replace") as file:
            yield from file
    except FileNotFoundError:
        raise SourceError(f"NMEA file not found: {path}") from None


def _udp_lines(spec: str, timeout: float | None) -> Iterator[str]:
    host, _, port = spec.rpartition(":")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host or "0.0.0.0", int(port)))
        sock.settimeout(timeout)
        while True:
            try:
                datagram, _ = sock.recvfrom(65535)
            except TimeoutError:
                return
            yield from datagram.decode("ascii", errors="replace").splitlines()


def _tcp_lines(spec: str, timeout: float | None) -> Iterator[str]:
    host, _, port = spec.rpartition(":")
    with socket.create_connection((host, int(port)), timeout=timeout) as sock:
        reader = sock.makefile("r", encoding="ascii", errors="replace")
        yield from reader


def _serial_lines(spec: str, timeout: float | None) -> Iterator[str]:
    import serial  # pyserial: only needed for this source

    device, _, baud = spec.rpartition(":") if spec.rsplit(":", 1)[-1].isdigit() else (spec, "", "")
    port = serial.serial_for_url(device, baudrate=int(baud or 9600), timeout=timeout or 1.0)
    with port:
        while True:
            line = port.readline()
            if not line:
                return
            yield line.decode("ascii", errors="replace")


def open_source(spec: str, timeout: float | None = None) -> Iterator[str]:
    kind, _, rest = spec.partition(":")
    sources: dict[str, Callable] = {
        "file": lambda: _file_lines(rest),
        "udp": lambda: _udp_lines(rest, timeout),
        "tcp": lambda: _tcp_lines(rest, timeout),
        "serial": lambda: _serial_lines(rest, timeout),
    }
    if kind not in sources or not rest:
        raise SourceError(f"unknown NMEA source {spec!r}: use file:, udp:, tcp: or serial:")
    return sources[kind]()


def run_gps(
    lines: Iterator[str], sink: Callable[[GpsFix], None], assembler: NmeaAssembler | None = None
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
