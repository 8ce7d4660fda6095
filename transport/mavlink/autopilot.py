"""The autopilot's side, for tests and benchmarks: measurements as an ArduPilot would send them
(HIGHRES_IMU, ATTITUDE_QUATERNION, GPS_RAW_INT, SYSTEM_TIME, HEARTBEAT), a telemetry log
(.tlog) of them, and a stand-in autopilot on a real MAVLink link that streams a mission at the
rates a companion asks for (MAV_CMD_SET_MESSAGE_INTERVAL) and keeps what the companion sends."""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from scipy.spatial.transform import Rotation

from slam.measurements import Attitude, GpsFix, ImuSample, Measurement
from transport.mavlink.frames import frd_from_flu, ned_frd_from_enu_flu
from transport.mavlink.link import open_link

UINT16_UNKNOWN = 65535
# GpsFix.fix_type (NMEA quality) -> MAVLink GPS_FIX_TYPE
GPS_FIX_TYPES = {1: 3, 2: 4, 4: 6, 5: 5}
MAV_TYPE_SURFACE_BOAT = 11
MAV_AUTOPILOT_ARDUPILOTMEGA = 3


def encoder(system_id: int = 1, component_id: int = 1) -> mavlink2.MAVLink:
    """A MAVLink 2 encoder with no link behind it (for building messages and logs)."""
    mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
    mav.robust_parsing = True
    return mav


def encode(mav: mavlink2.MAVLink, measurement: Measurement, boot_origin: float):
    """The MAVLink message an autopilot booted at `boot_origin` (s since epoch) sends for
    `measurement`, or None for a kind it does not carry."""
    boot = measurement.stamp - boot_origin
    if isinstance(measurement, ImuSample):
        accel, gyro = frd_from_flu(measurement.accel), frd_from_flu(measurement.gyro)
        return mav.highres_imu_encode(
            round(boot * 1e6), *accel, *gyro, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0x3F, 0
        )
    if isinstance(measurement, Attitude):
        x, y, z, w = ned_frd_from_enu_flu(Rotation.from_quat(measurement.quaternion_xyzw)).as_quat()
        return mav.attitude_quaternion_encode(round(boot * 1e3), w, x, y, z, 0.0, 0.0, 0.0)
    if isinstance(measurement, GpsFix):
        return _gps_raw_int(mav, measurement)
    return None


def _gps_raw_int(mav: mavlink2.MAVLink, fix: GpsFix):
    sigmas = np.sqrt(np.diag(fix.covariance)) if fix.covariance is not None else (0.0, 0.0, 0.0)
    moving = fix.speed_mps is not None and fix.course_deg is not None
    height = round(fix.altitude_m * 1e3)
    return mav.gps_raw_int_encode(
        round(fix.stamp * 1e6),  # ArduPilot stamps GPS_RAW_INT with the fix's Unix time
        GPS_FIX_TYPES.get(fix.fix_type, 3),
        round(fix.latitude_deg * 1e7),
        round(fix.longitude_deg * 1e7),
        height,
        UINT16_UNKNOWN,
        UINT16_UNKNOWN,
        round(fix.speed_mps * 100) if moving else UINT16_UNKNOWN,
        round(fix.course_deg * 100) % 36000 if moving else UINT16_UNKNOWN,
        fix.satellites,
        height,
        round(sigmas[0] * 1e3),
        round(sigmas[2] * 1e3),
        0,
        0,
        (round(fix.heading_deg * 100) % 36000 or 36000) if fix.heading_deg is not None else 0,
    )


def boot_origin_of(measurements: list[Measurement]) -> float:
    """A boot time 10 s before the first measurement, on a whole second (so boot-based stamps
    in ms and us are exact)."""
    return math.floor(measurements[0].stamp) - 10.0


def system_time(mav, stamp: float, boot_origin: float):
    return mav.system_time_encode(round(stamp * 1e6), round((stamp - boot_origin) * 1e3))


def mission(mav, measurements, boot_origin: float) -> list[tuple[float, object, Measurement]]:
    """(capture stamp, MAVLink message or None, measurement) for each measurement, with
    SYSTEM_TIME first and then once a second, in capture order."""
    first = measurements[0].stamp
    stream = [(first, system_time(mav, first, boot_origin), None)]
    next_second = math.ceil(first)
    for measurement in measurements:
        while measurement.stamp >= next_second:
            boot_ms = round((next_second - boot_origin) * 1e3)
            stream.append(
                (next_second, mav.system_time_encode(round(next_second * 1e6), boot_ms), None)
            )
            next_second += 1
        stream.append((measurement.stamp, encode(mav, measurement, boot_origin), measurement))
    return stream


def write_tlog(path: Path, measurements: list[Measurement], received: list[float]) -> int:
    """A telemetry log of `measurements` as an autopilot sent them, each packet after its
    receive time (big-endian microseconds, the .tlog layout). Returns the packets written."""
    mav = encoder()
    origin = boot_origin_of(measurements)
    arrival = dict(zip(map(id, measurements), received, strict=True))
    written = 0
    with path.open("wb") as log:
        for stamp, message, measurement in mission(mav, measurements, origin):
            if message is None:
                continue
            at = stamp if measurement is None else arrival[id(measurement)]
            log.write(struct.pack(">Q", round(at * 1e6)) + message.pack(mav))
            written += 1
    return written


class StandInAutopilot:
    """A MAVLink endpoint that behaves as an autopilot towards a companion: HEARTBEAT and
    SYSTEM_TIME once a second; once the companion has asked for the mission's messages
    (SET_MESSAGE_INTERVAL for each of `wanted`), the mission at `speed` x its capture pace;
    `other(measurement)` for those it does not carry (a test publishes them elsewhere). Keeps
    every ODOMETRY and OBSTACLE_DISTANCE_3D it receives, with its receive time."""

    def __init__(
        self,
        connect: str,
        measurements: list[Measurement],
        speed: float = 5.0,
        other: Callable[[Measurement], None] | None = None,
        wanted: tuple[int, ...] = (105, 31, 24, 2),  # HIGHRES_IMU, ATTITUDE_QUATERNION, ...
    ) -> None:
        self.link = open_link(connect)
        self.measurements = measurements
        self.speed = speed
        self.other = other or (lambda _: None)
        self.wanted = set(wanted)
        self.requested: dict[int, float] = {}  # message id -> interval us
        self.received: list[tuple[float, object]] = []
        self.done = threading.Event()
        self.sent_at: dict[float, float] = {}  # GPS fix stamp -> when it was sent (monotonic)

    def run(self, stop: threading.Event) -> None:
        origin = boot_origin_of(self.measurements)
        stream = mission(self.link.mav, self.measurements, origin)
        beat, first = 0.0, stream[0][0]
        while not stop.is_set() and not self.wanted <= set(self.requested):
            if time.monotonic() - beat >= 1.0:  # the clock of its mission's start meanwhile
                self.link.mav.send(system_time(self.link.mav, first, origin))
            beat = self._beat(beat)
            self._receive(0.05)
        started = time.monotonic()
        for stamp, message, measurement in stream:
            if stop.is_set():
                return
            while (wait := (stamp - first) / self.speed - (time.monotonic() - started)) > 0:
                self._receive(min(wait, 0.02))
            beat = self._beat(beat)
            if message is not None:
                self.link.mav.send(message)
                if isinstance(measurement, GpsFix):
                    self.sent_at[measurement.stamp] = time.monotonic()
            elif measurement is not None:
                self.other(measurement)
        self.done.set()
        while not stop.is_set():  # the mission is over; the link stays up
            beat = self._beat(beat)
            self._receive(0.05)

    def _beat(self, last: float) -> float:
        now = time.monotonic()
        if now - last < 1.0:
            return last
        self.link.mav.heartbeat_send(MAV_TYPE_SURFACE_BOAT, MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
        return now

    def _receive(self, timeout: float) -> None:
        message = self.link.recv_match(blocking=True, timeout=timeout)
        if message is None:
            return
        kind = message.get_type()
        if kind == "COMMAND_LONG" and message.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.requested[int(message.param1)] = message.param2
            self.link.mav.command_ack_send(message.command, mavlink2.MAV_RESULT_ACCEPTED)
        elif kind in ("ODOMETRY", "OBSTACLE_DISTANCE_3D", "HEARTBEAT"):
            self.received.append((time.monotonic(), message))

    def close(self) -> None:
        self.link.close()
