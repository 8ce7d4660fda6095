"""The map's pose and obstacles -> MAVLink for the autopilot.

- ODOMETRY, as ArduPilot's external navigation (VISO_TYPE, EK3_SRC) reads it: frame_id
  MAV_FRAME_LOCAL_FRD with x north, y east, z down from the map's origin (the datum), child
  MAV_FRAME_BODY_FRD; q the body's attitude (FRD in NED, w x y z); velocity in the body frame;
  pose_covariance the 21-value upper triangle of the 6x6 (x y z and rotations about the same NED
  axes); velocity_covariance unknown (NaN first); reset_counter counting the estimator's
  restarts; quality 100 / (1 + horizontal sigma in m).
- OBSTACLE_DISTANCE_3D, as ArduPilot's MAVLink proximity backend (PRX1_TYPE = 2) reads it: one
  message per obstacle, its centre in MAV_FRAME_BODY_FRD (m), its id stable across sweeps (a
  landmark's id; 32768 + MMSI mod 32767 for a station only AIS knows).
- OBSTACLE_DISTANCE, for autopilots without it (PX4's collision prevention): 72 sectors of 5 deg
  clockwise from the bow, the nearest obstacle's distance in each (cm), an obstacle spanning
  the sectors its extent covers.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from transport.mavlink.frames import (
    ENU_NED,
    frd_from_flu,
    ned_frd_from_enu_flu,
    ned_from_enu,
    upper_triangle,
)
from transport.wire.schema import PoseMsg

MAV_FRAME_LOCAL_FRD = 20
MAV_FRAME_BODY_FRD = 12
MAV_ESTIMATOR_TYPE_VIO = 3
MAV_ESTIMATOR_TYPE_GPS_INS = 5
MAV_DISTANCE_SENSOR_UNKNOWN = 4
AIS_OBSTACLE_IDS = 32768


def _rotation(pose: PoseMsg) -> Rotation:
    return Rotation.from_quat(pose.quaternion_xyzw)


def odometry_fields(pose: PoseMsg, time_usec: int, reset_counter: int) -> dict:
    """The fields of an ODOMETRY message for `pose` (keyword arguments of pymavlink's
    `odometry_send`)."""
    body = ned_frd_from_enu_flu(_rotation(pose))
    x, y, z, w = body.as_quat()
    velocity = body.inv().apply(ned_from_enu(pose.velocity))
    to_ned = np.zeros((6, 6))
    to_ned[:3, :3] = to_ned[3:, 3:] = ENU_NED
    covariance = to_ned @ np.asarray(pose.covariance) @ to_ned.T
    horizontal = math.sqrt(max(covariance[0, 0] + covariance[1, 1], 0.0) / 2)
    return {
        "time_usec": time_usec,
        "frame_id": MAV_FRAME_LOCAL_FRD,
        "child_frame_id": MAV_FRAME_BODY_FRD,
        "x": float(pose.position[1]),
        "y": float(pose.position[0]),
        "z": float(-pose.position[2]),
        "q": [float(w), float(x), float(y), float(z)],
        "vx": float(velocity[0]),
        "vy": float(velocity[1]),
        "vz": float(velocity[2]),
        "rollspeed": math.nan,
        "pitchspeed": math.nan,
        "yawspeed": math.nan,
        "pose_covariance": upper_triangle(covariance),
        "velocity_covariance": [math.nan] + [0.0] * 20,
        "reset_counter": reset_counter % 256,
        "estimator_type": MAV_ESTIMATOR_TYPE_GPS_INS if pose.wgs84 else MAV_ESTIMATOR_TYPE_VIO,
        "quality": round(100 / (1 + horizontal)),
    }


def obstacle_id(entry: dict) -> int:
    if entry.get("id") is not None:
        return int(entry["id"]) % AIS_OBSTACLE_IDS
    return AIS_OBSTACLE_IDS + int(entry["mmsi"]) % (AIS_OBSTACLE_IDS - 1)


def obstacle_fields(
    pose: PoseMsg,
    entries: list[dict],
    time_boot_ms: int,
    most: int,
    min_distance: float,
    max_distance: float,
) -> list[dict]:
    """OBSTACLE_DISTANCE_3D fields for the `most` nearest of `entries` (map-frame obstacles of
    `asv.obstacles/1`) within `max_distance` of the vessel at `pose`, in its body FRD frame."""
    relative = _body_offsets(pose, entries)
    relative = [(e, offset) for e, offset in relative if np.linalg.norm(offset) <= max_distance]
    relative.sort(key=lambda pair: float(np.linalg.norm(pair[1])))
    fields = []
    for entry, (x, y, z) in relative[:most]:
        fields.append(
            {
                "time_boot_ms": time_boot_ms,
                "sensor_type": MAV_DISTANCE_SENSOR_UNKNOWN,
                "frame": MAV_FRAME_BODY_FRD,
                "obstacle_id": obstacle_id(entry),
                "x": float(x),
                "y": float(y),
                "z": float(z),
                "min_distance": float(min_distance),
                "max_distance": float(max_distance),
            }
        )
    return fields


def _body_offsets(pose: PoseMsg, entries: list[dict]) -> list[tuple[dict, np.ndarray]]:
    """Each entry's centre relative to the vessel, in its body FRD frame."""
    rotation, here = _rotation(pose), np.asarray(pose.position)
    return [
        (entry, frd_from_flu(rotation.inv().apply(np.asarray(entry["position"]) - here)))
        for entry in entries
    ]


def obstacle_sectors(
    pose: PoseMsg,
    entries: list[dict],
    time_usec: int,
    min_distance: float,
    max_distance: float,
    sectors: int = 72,
) -> dict:
    """OBSTACLE_DISTANCE fields (for autopilots without OBSTACLE_DISTANCE_3D): the nearest
    obstacle in each of `sectors` equal sectors clockwise from the bow (MAV_FRAME_BODY_FRD; the
    first centred on it),
    in cm; an obstacle spans the sectors its horizontal extent covers; max_distance + 1 cm:
    nothing there."""
    width = 360.0 / sectors
    nearest = np.full(sectors, np.inf)
    for entry, offset in _body_offsets(pose, entries):
        distance = float(np.hypot(offset[0], offset[1]))
        extent = entry.get("extent")
        radius = 0.5 * max(extent[:2]) if extent else 0.0
        reach = max(distance - radius, 0.0)
        if reach > max_distance:
            continue
        bearing = math.degrees(math.atan2(offset[1], offset[0])) % 360.0  # clockwise from bow
        half = math.degrees(math.atan2(radius, max(distance, 1e-6)))
        # Element i is the sector centred on i x width (MAVLink: angle_offset + i x increment).
        first, last = round((bearing - half) / width), round((bearing + half) / width)
        for sector in range(first, last + 1):
            nearest[sector % sectors] = min(nearest[sector % sectors], max(reach, min_distance))
    no_obstacle = round(max_distance * 100) + 1
    distances = [no_obstacle if np.isinf(d) else round(d * 100) for d in nearest]
    return {
        "time_usec": time_usec,
        "sensor_type": MAV_DISTANCE_SENSOR_UNKNOWN,
        "distances": distances,
        "increment": round(width),
        "min_distance": round(min_distance * 100),
        "max_distance": round(max_distance * 100),
        "increment_f": width,
        "angle_offset": 0.0,
        "frame": MAV_FRAME_BODY_FRD,
    }
