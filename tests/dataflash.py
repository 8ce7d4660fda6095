"""A DataFlash (.bin) writer for tests: ArduPilot's log layout (each record 0xA3 0x95, its type,
its packed fields; FMT records first, saying each type's name, format and columns), with the
GPS, GPA, IMU and ATT records ArduPilot 4.x writes, made from simulated measurements."""

from __future__ import annotations

import struct
from pathlib import Path

from pymavlink.DFReader import FORMAT_TO_STRUCT
from scipy.spatial.transform import Rotation

from slam.measurements import Attitude, GpsFix, ImuSample, Measurement
from transport.mavlink.dataflash import gps_time
from transport.mavlink.frames import frd_from_flu, ned_frd_from_enu_flu
from transport.mavlink.inbound import GPS_EPOCH, GPS_LEAP_SECONDS

HEAD = b"\xa3\x95"
FORMATS = {  # type id: (name, format, columns), as ArduPilot 4.x logs them
    128: ("FMT", "BBnNZ", "Type,Length,Name,Format,Columns"),
    130: (
        "GPS",
        "QBBIHBcLLeffffB",
        "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
    ),
    131: ("GPA", "QBCCCCfBIH", "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta"),
    132: ("IMU", "QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz"),
    133: ("ATT", "QccccCCffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF"),
}
BY_NAME = {name: number for number, (name, _, _) in FORMATS.items()}
GPS_STATUS = {1: 3, 2: 4, 4: 6, 5: 5}  # GpsFix.fix_type -> DataFlash GPS Status


def _packed(number: int, *values) -> bytes:
    _, fmt, _ = FORMATS[number]
    scaled, layout = [], "<"
    for char, value in zip(fmt, values, strict=True):
        code, multiplier, _ = FORMAT_TO_STRUCT[char]
        layout += code
        if multiplier is not None:
            value = round(value / multiplier)
        elif isinstance(value, str):
            value = value.encode("ascii")
        scaled.append(value)
    return HEAD + bytes([number]) + struct.pack(layout, *scaled)


def _fmt_records() -> bytes:
    records = b""
    for number, (name, fmt, columns) in FORMATS.items():
        length = 3 + struct.calcsize("<" + "".join(FORMAT_TO_STRUCT[c][0] for c in fmt))
        records += _packed(128, number, length, name, fmt, columns)
    return records


def write_bin(path: Path, measurements: list[Measurement], boot_origin: float) -> None:
    """`measurements` as an autopilot booted at `boot_origin` (s since epoch) logs them."""
    data = _fmt_records()
    for m in sorted(measurements, key=lambda m: m.stamp):
        time_us = round((m.stamp - boot_origin) * 1e6)
        if isinstance(m, ImuSample):
            gyro, accel = frd_from_flu(m.gyro), frd_from_flu(m.accel)
            data += _packed(BY_NAME["IMU"], time_us, 0, *gyro, *accel, 0, 0, 25.0, 1, 1, 400, 400)
        elif isinstance(m, Attitude):
            ned = ned_frd_from_enu_flu(Rotation.from_quat(m.quaternion_xyzw))
            yaw, pitch, roll = ned.as_euler("ZYX", degrees=True)
            data += _packed(
                BY_NAME["ATT"], time_us, roll, roll, pitch, pitch, yaw % 360, yaw % 360, 0.0, 0.0, 3
            )
        elif isinstance(m, GpsFix):
            data += _gps(m, time_us)
    path.write_bytes(data)


def _gps(fix: GpsFix, time_us: int) -> bytes:
    seconds = fix.stamp + GPS_LEAP_SECONDS - GPS_EPOCH
    week = int(seconds // 604800)
    week_ms = round((seconds - week * 604800) * 1e3)
    assert abs(gps_time(week, week_ms) - fix.stamp) < 1e-3
    h, v = (fix.covariance[0, 0] ** 0.5, fix.covariance[2, 2] ** 0.5)
    status = GPS_STATUS.get(fix.fix_type, 3)
    position = (fix.latitude_deg, fix.longitude_deg, fix.altitude_m)
    motion = (fix.speed_mps, fix.course_deg, 0.0, 0.0)  # a receiver always logs its velocity
    gps = _packed(
        BY_NAME["GPS"], time_us, 0, status, week_ms, week, fix.satellites, 0.7, *position,
        *motion, 1,
    )  # fmt: skip
    gpa = _packed(BY_NAME["GPA"], time_us, 0, 1.0, h, v, 0.1, 0.0, 1, week_ms, 200)
    return gps + gpa
