"""ArduPilot DataFlash records (a .bin log, read by pymavlink's DFReader) -> measurements:
GPS (+ GPA's accuracies) as GpsFix, IMU (instance 0) as ImuSample, ATT as Attitude; the board's
FRD and NED made the map's FLU and ENU (transport.mavlink.frames). Stamps: a GPS record's own
GPS time; the rest `TimeUS` (since boot) plus the offset the first GPS record gives."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from slam.measurements import Attitude, GpsFix, ImuSample, Measurement
from transport.mavlink.frames import enu_flu_from_ned_frd, flu_from_frd
from transport.mavlink.inbound import FIX_TYPES, GPS_EPOCH, GPS_LEAP_SECONDS, fix_sigmas
from transport.service.config import ServiceConfig


def gps_time(week: int, week_ms: int) -> float:
    """A GPS week and millisecond as Unix seconds (UTC)."""
    return GPS_EPOCH + week * 604800.0 + week_ms / 1e3 - GPS_LEAP_SECONDS


@dataclass
class DataflashInput:
    """Feed records in log order; measurements come out. A GPS record waits for its GPA (the
    same `TimeUS`), which ArduPilot writes right after it, for the accuracies."""

    config: ServiceConfig
    offset: float | None = None  # Unix time - boot time, s
    counts: Counter = field(default_factory=Counter)
    _held: object | None = None  # a GPS record waiting for its GPA

    def feed(self, record) -> list[Measurement]:
        kind = record.get_type()
        self.counts[kind] += 1
        if kind == "GPA":
            return self._gps(self._held, record) if self._held is not None else []
        out = self.flush() if kind == "GPS" else []
        if getattr(record, "I", 0) != 0:  # a second IMU or receiver: the first one's only
            return out
        if kind == "GPS":
            self._held = record
        elif kind == "IMU" and self.offset is not None:
            stamp = record.TimeUS / 1e6 + self.offset
            accel = flu_from_frd([record.AccX, record.AccY, record.AccZ])
            gyro = flu_from_frd([record.GyrX, record.GyrY, record.GyrZ])
            out.append(ImuSample(stamp, self.config.imu.frame_id, accel, gyro))
        elif kind == "ATT" and self.offset is not None:
            ned = Rotation.from_euler("ZYX", [record.Yaw, record.Pitch, record.Roll], degrees=True)
            quaternion = enu_flu_from_ned_frd(ned).as_quat()
            stamp = record.TimeUS / 1e6 + self.offset
            out.append(Attitude(stamp, self.config.attitude.frame_id, quaternion))
        return out

    def flush(self) -> list[Measurement]:
        """The GPS record held, if its GPA never came."""
        held, self._held = self._held, None
        return [] if held is None else self._gps(held, None)

    def _gps(self, record, accuracy) -> list[Measurement]:
        self._held = None
        if record.Status not in FIX_TYPES or record.GWk == 0:
            self.counts["no_fix"] += 1
            return []
        horizontal = vertical = 0.0
        if accuracy is not None and accuracy.TimeUS == record.TimeUS:
            horizontal, vertical = accuracy.HAcc, accuracy.VAcc
        uere = self.config.mavlink.uere
        sigmas = fix_sigmas(record.Status, horizontal, vertical, record.HDop or None, uere)
        return [
            GpsFix(
                gps_time(record.GWk, record.GMS),
                self.config.gps.frame_id,
                record.Lat,
                record.Lng,
                record.Alt,
                np.diag(np.square(sigmas)),
                FIX_TYPES[record.Status],
                record.NSats,
                speed_mps=record.Spd,
                course_deg=record.GCrs % 360.0,
            )
        ]
