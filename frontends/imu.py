"""IMU front-end: CSV lines from a file, serial port, UDP or TCP (`frontends.sources`) to IMU
samples (published in batches) and, when the lines carry one, the AHRS orientation.

The layout (docs/frontends.md), one sample per line, SI units, in the IMU's own frame:

    stamp,ax,ay,az,gx,gy,gz[,qx,qy,qz,qw]

stamp: capture time in s since epoch (or a `stamp_ns` column in nanoseconds); a: specific force
in m/s^2; g: angular rate in rad/s; q: orientation of the IMU frame in ENU (x y z w), as an AHRS
reports it. A header line naming the columns may come first and may order them freely; without
one the columns are positional. Lines starting with '#' are comments. A line that does not parse,
has the wrong number of fields, a non-finite value or a non-unit quaternion is counted and
skipped.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np

from slam.errors import SlamError
from slam.measurements import Attitude, ImuSample

log = logging.getLogger(__name__)

REQUIRED = ("ax", "ay", "az", "gx", "gy", "gz")
QUATERNION = ("qx", "qy", "qz", "qw")
POSITIONAL = ("stamp", *REQUIRED)


class ImuFormatError(SlamError):
    """An IMU CSV header that does not name the columns the layout needs."""


@dataclass
class ImuCsvParser:
    """Feed lines in order; samples (and attitudes, at most `attitude_rate` per second) come out."""

    frame_id: str = "imu_link"
    attitude_rate: float = 50.0  # Hz: an AHRS orientation at the IMU rate is mostly redundant
    counts: Counter = field(default_factory=Counter)
    _columns: dict[str, int] | None = None
    _seen_data: bool = False  # a header may come only before the first sample
    _last_attitude: float = -math.inf

    def feed(self, line: str) -> list[ImuSample | Attitude]:
        line = line.strip()
        if not line or line.startswith("#"):
            return []
        fields = [f.strip() for f in line.split(",")]
        if self._columns is None and not self._seen_data and not _is_number(fields[0]):
            self._columns = self._header(fields)
            return []
        self._seen_data = True
        try:
            values = self._values(fields)
        except ValueError as error:
            self.counts["bad_line"] += 1
            log.debug("skipped IMU line %r: %s", line[:80], error)
            return []
        return self._measurements(values)

    def _header(self, names: list[str]) -> dict[str, int]:
        columns = {name.lower(): i for i, name in enumerate(names)}
        missing = [n for n in REQUIRED if n not in columns]
        if missing or not {"stamp", "stamp_ns"} & columns.keys():
            raise ImuFormatError(f"IMU CSV header {names} lacks {missing or ['stamp']}")
        self.counts["header"] += 1
        return columns

    def _values(self, fields: list[str]) -> dict[str, float]:
        columns = self._columns
        if columns is None:
            names = POSITIONAL + (QUATERNION if len(fields) == 11 else ())
            if len(fields) not in (7, 11):
                raise ValueError(f"{len(fields)} fields, expected 7 or 11")
            columns = {name: i for i, name in enumerate(names)}
        elif len(fields) != len(columns):
            raise ValueError(f"{len(fields)} fields, the header has {len(columns)}")
        values = {name: float(fields[i]) for name, i in columns.items() if fields[i] != ""}
        missing = [name for name in REQUIRED if name not in values]
        if missing or not {"stamp", "stamp_ns"} & values.keys():
            raise ValueError(f"empty {missing or ['stamp']}")
        if not all(math.isfinite(v) for v in values.values()):
            raise ValueError("non-finite value")
        if "stamp_ns" in values:
            values["stamp"] = values.pop("stamp_ns") * 1e-9
        return values

    def _measurements(self, values: dict[str, float]) -> list[ImuSample | Attitude]:
        stamp = values["stamp"]
        accel = np.array([values["ax"], values["ay"], values["az"]])
        gyro = np.array([values["gx"], values["gy"], values["gz"]])
        out: list[ImuSample | Attitude] = [ImuSample(stamp, self.frame_id, accel, gyro)]
        self.counts["samples"] += 1
        if all(name in values for name in QUATERNION):
            quaternion = np.array([values[name] for name in QUATERNION])
            with np.errstate(over="ignore"):  # an overflowing norm is inf: not a unit
                norm = float(np.linalg.norm(quaternion))
            if abs(norm - 1.0) > 1e-3:
                self.counts["bad_quaternion"] += 1
            elif stamp - self._last_attitude >= 1.0 / self.attitude_rate - 1e-6:
                out.append(Attitude(stamp, self.frame_id, quaternion))
                self._last_attitude = stamp
                self.counts["attitudes"] += 1
        return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def run_imu(
    lines: Iterator[str],
    samples_sink: Callable[[list[ImuSample]], None],
    attitude_sink: Callable[[Attitude], None],
    parser: ImuCsvParser,
    batch: int = 10,
) -> ImuCsvParser:
    """Parse `lines` until they end; samples go out in batches of `batch` (a 500 Hz IMU is then
    50 messages a second), attitudes one by one."""
    pending: list[ImuSample] = []
    for line in lines:
        for measurement in parser.feed(line):
            if isinstance(measurement, Attitude):
                attitude_sink(measurement)
                continue
            pending.append(measurement)
            if len(pending) >= batch:
                samples_sink(pending)
                pending = []
    if pending:
        samples_sink(pending)
    log.info("IMU done: %s", dict(parser.counts))
    return parser
