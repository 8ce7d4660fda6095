"""Line-oriented sensor sources: a file, a UDP port, a TCP stream or a serial port. NMEA
receivers and IMUs that print CSV both speak lines.

Specs: `file:PATH`, `udp:PORT` (or `udp:HOST:PORT`), `tcp:HOST:PORT`, `serial:DEVICE[:BAUD]`
(any pyserial URL, e.g. `serial:/dev/ttyUSB0:115200`, `serial:socket://host:port`).
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable, Iterator
from pathlib import Path

from slam.errors import SlamError

log = logging.getLogger(__name__)


class SourceError(SlamError):
    """A source specification that cannot be opened."""


def _file_lines(path: str) -> Iterator[str]:
    try:
        with Path(path).open(encoding="ascii", errors="replace") as file:
            yield from file
    except FileNotFoundError:
        raise SourceError(f"source file not found: {path}") from None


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

    # A device path may end in ":BAUD"; a pyserial URL (socket://host:port, rfc2217://...) keeps
    # its own port number.
    has_baud = "://" not in spec and spec.rsplit(":", 1)[-1].isdigit()
    device, _, baud = spec.rpartition(":") if has_baud else (spec, "", "")
    port = serial.serial_for_url(device, baudrate=int(baud or 9600), timeout=timeout or 1.0)
    with port:
        while True:
            try:
                line = port.readline()
            except serial.SerialException as error:  # unplugged, or the far end closed
                log.warning("serial source %s ended: %s", spec, error)
                return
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
        raise SourceError(f"unknown source {spec!r}: use file:, udp:, tcp: or serial:")
    return sources[kind]()
