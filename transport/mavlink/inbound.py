"""MAVLink messages from the autopilot -> asv-slam measurements.

- GPS_RAW_INT, GPS_INPUT -> GpsFix of the config's GPS antenna. Covariance from the accuracy
  fields (h_acc/v_acc, mm; GPS_INPUT's horiz/vert_accuracy, m), else HDOP x `uere`, else the fix
  type's typical accuracy; height ellipsoidal when the autopilot sends `alt_ellipsoid`, else
  above mean sea level (a constant offset the map's datum absorbs). No fix: counted, not sent.
- ATTITUDE, ATTITUDE_QUATERNION -> Attitude of the config's AHRS frame (FRD in NED made FLU in
  ENU), covariance None (the config's).
- HIGHRES_IMU (floats, m/s^2, rad/s), SCALED_IMU (mG, mrad/s) -> ImuSample of the config's IMU
  frame (FRD made FLU: the specific force is +9.81 on z at rest, as the map's convention).
- SYSTEM_TIME, TIMESYNC: the autopilot's time base. Messages stamped in time since boot
  (`time_boot_ms`, a boot-based `time_usec`) become capture stamps (s since epoch) with the
  offset from SYSTEM_TIME's Unix time, else from a TIMESYNC exchange with this host's clock. A
  GPS time (GPS_INPUT's week and ms, or a Unix `time_usec`) stands on its own. Before the
  offset is known, boot-stamped messages are counted `no_time_base` and dropped.
- Every other message is counted by type.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from frontends.nmea import FIX_TYPE_SIGMA
from slam.measurements import Attitude, GpsFix, ImuSample, Measurement
from transport.mavlink.frames import enu_flu_from_ned_frd, flu_from_frd
from transport.service.config import ServiceConfig

log = logging.getLogger(__name__)

G = 9.80665  # m/s^2 per g (SCALED_IMU's mG)
UNIX_USEC = 1e15  # a time_usec past this (2001) is Unix time, not time since boot
GPS_EPOCH = 315_964_800.0  # 1980-01-06 in Unix seconds
GPS_LEAP_SECONDS = 18.0  # GPS - UTC since 2017
UINT16_UNKNOWN = 65535
# MAVLink GPS_FIX_TYPE -> GpsFix.fix_type (NMEA GGA quality): 2D/3D single, DGPS, RTK float,
# RTK fixed, static, PPP.
FIX_TYPES = {2: 1, 3: 1, 4: 2, 5: 5, 6: 4, 7: 1, 8: 2}
TIME_BASE_JUMP = 1.0  # s: an offset this far from the last one is a new time base (a reboot)


@dataclass
class TimeBase:
    """The autopilot's time since boot -> s since epoch."""

    offset: float | None = None  # Unix time - boot time, s
    source: str | None = None
    resets: int = 0

    def set(self, offset: float, source: str) -> None:
        # Kept once known: re-estimated each second it would jitter by the messages' 1 ms
        # resolution and reorder samples; a real change (a reboot) is a jump.
        if self.offset is not None and abs(offset - self.offset) < TIME_BASE_JUMP:
            return
        if self.offset is not None:
            self.resets += 1
            log.warning("autopilot time base moved %.3f s (%s)", offset - self.offset, source)
        self.offset, self.source = offset, source

    def stamp(self, boot_seconds: float) -> float | None:
        return None if self.offset is None else boot_seconds + self.offset

    def boot(self, stamp: float) -> float | None:
        """The autopilot's time since boot at capture time `stamp` (s since epoch)."""
        return None if self.offset is None else stamp - self.offset


@dataclass
class MavlinkInput:
    """Feed each message as it arrives; measurements come out."""

    config: ServiceConfig
    uere: float = 3.0  # m, for the HDOP fallback
    clock: Callable[[], float] = time.time
    time_base: TimeBase = field(default_factory=TimeBase)
    counts: Counter = field(default_factory=Counter)
    _timesync_sent: dict[int, float] = field(default_factory=dict)  # ts1 (ns) -> host time

    def feed(self, message) -> list[Measurement]:
        kind = message.get_type()
        self.counts[kind] += 1
        handler = getattr(self, f"_{kind.lower()}", None)
        if handler is None:
            return []
        try:
            return handler(message)
        except (ValueError, TypeError, ZeroDivisionError) as error:  # a field not what it says
            self.counts["unconvertible"] += 1
            log.warning("%s not converted: %s", kind, error)
            return []

    def timesync_request(self) -> tuple[int, int]:
        """(tc1, ts1) of a TIMESYNC request to send: the reply gives the autopilot's clock."""
        now = self.clock()
        ts1 = int(now * 1e9)
        self._timesync_sent[ts1] = now
        if len(self._timesync_sent) > 16:
            self._timesync_sent.pop(next(iter(self._timesync_sent)))
        return 0, ts1

    # ------------------------------------------------------------------ time

    def _system_time(self, message) -> list[Measurement]:
        if message.time_unix_usec > 0:
            self.time_base.set(
                message.time_unix_usec / 1e6 - message.time_boot_ms / 1e3, "system_time"
            )
        return []

    def _timesync(self, message) -> list[Measurement]:
        """A reply to our request (tc1 set, ts1 ours): the autopilot's boot clock tc1 (ns) at
        the middle of the round trip on ours. SYSTEM_TIME's Unix time wins when it comes."""
        sent = self._timesync_sent.pop(message.ts1, None)
        if message.tc1 == 0 or sent is None or self.time_base.source == "system_time":
            return []
        middle = (sent + self.clock()) / 2
        self.time_base.set(middle - message.tc1 / 1e9, "timesync")
        return []

    def _capture(self, boot_seconds: float) -> float | None:
        stamp = self.time_base.stamp(boot_seconds)
        if stamp is None:
            self.counts["no_time_base"] += 1
        return stamp

    def _usec(self, time_usec: int) -> float | None:
        if time_usec > UNIX_USEC:
            return time_usec / 1e6
        return self._capture(time_usec / 1e6)

    # ------------------------------------------------------------------ sensors

    def _highres_imu(self, message) -> list[Measurement]:
        stamp = self._usec(message.time_usec)
        accel = [message.xacc, message.yacc, message.zacc]
        gyro = [message.xgyro, message.ygyro, message.zgyro]
        return self._imu(stamp, accel, gyro)

    def _scaled_imu(self, message) -> list[Measurement]:
        stamp = self._capture(message.time_boot_ms / 1e3)
        accel = [value * G / 1000.0 for value in (message.xacc, message.yacc, message.zacc)]
        gyro = [value / 1000.0 for value in (message.xgyro, message.ygyro, message.zgyro)]
        return self._imu(stamp, accel, gyro)

    def _imu(self, stamp: float | None, accel, gyro) -> list[Measurement]:
        if stamp is None:
            return []
        frame = self.config.imu.frame_id
        return [ImuSample(stamp, frame, flu_from_frd(accel), flu_from_frd(gyro))]

    def _attitude(self, message) -> list[Measurement]:
        rotation = Rotation.from_euler("ZYX", [message.yaw, message.pitch, message.roll])
        return self._attitude_of(message.time_boot_ms, rotation)

    def _attitude_quaternion(self, message) -> list[Measurement]:
        w, x, y, z = message.q1, message.q2, message.q3, message.q4
        return self._attitude_of(message.time_boot_ms, Rotation.from_quat([x, y, z, w]))

    def _attitude_of(self, time_boot_ms: int, ned_frd: Rotation) -> list[Measurement]:
        stamp = self._capture(time_boot_ms / 1e3)
        if stamp is None:
            return []
        quaternion = enu_flu_from_ned_frd(ned_frd).as_quat()
        return [Attitude(stamp, self.config.attitude.frame_id, quaternion)]

    def _gps_raw_int(self, message) -> list[Measurement]:
        if message.fix_type not in FIX_TYPES:
            self.counts["no_fix"] += 1
            return []
        stamp = self._usec(message.time_usec)
        if stamp is None:
            return []
        # MAVLink 2 extensions read 0 from a MAVLink 1 sender: "not available".
        height = message.alt_ellipsoid if message.alt_ellipsoid else message.alt
        hdop = None if message.eph == UINT16_UNKNOWN else message.eph / 100.0
        sigmas = self._sigmas(message.fix_type, message.h_acc / 1e3, message.v_acc / 1e3, hdop)
        moving = message.vel != UINT16_UNKNOWN and message.cog != UINT16_UNKNOWN
        satellites = 0 if message.satellites_visible == 255 else message.satellites_visible
        return self._fix(
            message,
            stamp,
            height / 1e3,
            sigmas,
            satellites,
            message.vel / 100.0 if moving else None,
            (message.cog % 36000) / 100.0 if moving else None,
        )

    def _gps_input(self, message) -> list[Measurement]:
        if message.fix_type not in FIX_TYPES:
            self.counts["no_fix"] += 1
            return []
        if message.time_week > 0:  # GPS time: the fix's own epoch
            stamp = (
                GPS_EPOCH + message.time_week * 604800.0 + message.time_week_ms / 1e3
            ) - GPS_LEAP_SECONDS
        else:
            stamp = self._usec(message.time_usec)
        if stamp is None:
            return []
        sigmas = self._sigmas(
            message.fix_type, message.horiz_accuracy, message.vert_accuracy, message.hdop or None
        )
        course = math.degrees(math.atan2(message.ve, message.vn)) % 360.0
        speed = math.hypot(message.vn, message.ve)
        return self._fix(
            message, stamp, float(message.alt), sigmas, message.satellites_visible, speed, course
        )

    def _fix(self, message, stamp, height_m, sigmas, satellites, speed, course) -> list[GpsFix]:
        """A GPS message's fix: position in 1e-7 deg, the heading in centidegrees (0: none)."""
        return [
            GpsFix(
                stamp,
                self.config.gps.frame_id,
                message.lat / 1e7,
                message.lon / 1e7,
                height_m,
                np.diag(np.square(sigmas)),
                FIX_TYPES[message.fix_type],
                satellites,
                heading_deg=(message.yaw % 36000) / 100.0 if message.yaw else None,
                speed_mps=speed,
                course_deg=course,
            )
        ]

    def _sigmas(self, fix_type: int, horizontal: float, vertical: float, hdop) -> np.ndarray:
        return fix_sigmas(fix_type, horizontal, vertical, hdop, self.uere)


def fix_sigmas(fix_type: int, horizontal: float, vertical: float, hdop, uere: float) -> np.ndarray:
    """1-sigma east, north, up (m) of a fix of MAVLink `fix_type`: the receiver's accuracy, else
    HDOP x UERE (vertical 1.5 x), else the fix type's typical accuracy."""
    if horizontal > 0:
        return np.array([horizontal, horizontal, vertical if vertical > 0 else 2 * horizontal])
    if hdop:
        return np.array([hdop * uere] * 2 + [1.5 * hdop * uere])
    typical = FIX_TYPE_SIGMA[FIX_TYPES[fix_type]]
    return np.array([typical, typical, 1.5 * typical])
