"""Simulated AIS: what this vessel's receiver hears from the scenario's transponders, as the
front-end (frontends.ais) would decode it: position reports at their stations' intervals with
their GNSS error, static data, and the scenario's late reports."""

from __future__ import annotations

import math

import numpy as np

from frontends.nmea import KNOT
from frontends.sim.scenario import AisTransponder, Scenario, WorldObject
from slam.geodesy import LocalFrame
from slam.sensors.ais import AisReport

_AT_REST = 0.5 * KNOT  # m/s: a station this slow reports at its anchored interval


def simulate_ais(
    scenario: Scenario, local_frame: LocalFrame, rng: np.random.Generator
) -> list[tuple[float, AisReport]]:
    """(arrival time, report) pairs of every transponder, in no particular order."""
    objects = {obj.id: obj for obj in scenario.objects}
    heard = []
    for transponder in scenario.ais.transponders:
        obj = objects[transponder.object_id]
        if transponder.aid_type is None:
            heard += _static(scenario, transponder, obj, rng)
        heard += _positions(scenario, transponder, obj, local_frame, rng)
    return heard


def _speed(obj: WorldObject, t: float) -> float:
    return float(np.hypot(*obj.velocity[:2])) if t >= obj.moving_from else 0.0


def _positions(
    scenario: Scenario,
    transponder: AisTransponder,
    obj: WorldObject,
    local_frame: LocalFrame,
    rng: np.random.Generator,
) -> list[tuple[float, AisReport]]:
    # A transponder reports at the interval its speed asks for, at once when that changes (a
    # moored boat that casts off reports under way within seconds).
    last = -math.inf
    heard = []
    for t in np.arange(float(rng.uniform(0.0, min(transponder.interval, 10.0))), scenario.duration):
        under_way = _speed(obj, t) > _AT_REST
        if t - last >= (transponder.interval if under_way else transponder.anchored_interval):
            heard.append(_position_report(scenario, transponder, obj, local_frame, rng, t))
            last = t
    return heard


def _position_report(scenario, transponder, obj, local_frame, rng, t: float):
    yaw = math.radians(obj.yaw_deg)
    forward, left = transponder.antenna
    ahead, port = (
        np.array([math.cos(yaw), math.sin(yaw)]),
        np.array([-math.sin(yaw), math.cos(yaw)]),
    )
    antenna = np.array(obj.position_at(t))[:2] + forward * ahead + left * port
    antenna += np.array(transponder.position_offset[:2])
    antenna += rng.normal(0.0, transponder.position_sigma, 2) if transponder.position_sigma else 0
    lat, lon, _ = local_frame.to_wgs84(np.array([*antenna, 0.0]))
    speed = _speed(obj, t)
    course = math.degrees(math.atan2(obj.velocity[0], obj.velocity[1])) % 360 if speed else None
    fixed = scenario.start_time + math.floor(t)  # a report's time is its whole UTC second
    delay = transponder.delay + sum(
        late.delay
        for late in scenario.ais.late_reports
        if late.mmsi == transponder.mmsi and abs(late.start - t) < transponder.interval / 2
    )
    if transponder.aid_type is not None:
        aid = {"message_type": 21, "aid_type": transponder.aid_type, "name": transponder.name}
        report = AisReport(
            stamp=fixed + delay, fix_stamp=fixed, mmsi=transponder.mmsi, latitude_deg=lat,
            longitude_deg=lon, position_accuracy_high=True, virtual_aid=False,
            off_position=False, **aid,
        )  # fmt: skip
        return report.stamp, report
    report = AisReport(
        stamp=fixed + delay,
        fix_stamp=fixed,
        mmsi=transponder.mmsi,
        message_type=1 if transponder.ais_class == "A" else 18,
        latitude_deg=lat,
        longitude_deg=lon,
        position_accuracy_high=transponder.position_sigma <= 5.0,
        speed_mps=round(speed / KNOT, 1) * KNOT,
        course_deg=None if course is None else round(course, 1),
        heading_deg=float(round(90.0 - obj.yaw_deg) % 360),
        navigation_status=0 if speed > _AT_REST else 5,  # under way / moored
    )
    return report.stamp, report


def _static(scenario, transponder, obj, rng) -> list[tuple[float, AisReport]]:
    """Static data (type 5, or 24 for class B), first within a minute, then every interval."""
    forward, left = transponder.antenna
    dimensions = {
        "to_bow_m": float(round(obj.length / 2 - forward)),
        "to_stern_m": float(round(obj.length / 2 + forward)),
        "to_port_m": float(round(obj.width / 2 - left)),
        "to_starboard_m": float(round(obj.width / 2 + left)),
    }
    heard = []
    t = float(rng.uniform(0.0, min(60.0, transponder.static_interval)))
    while t < scenario.duration:
        stamp = scenario.start_time + t + transponder.delay
        report = AisReport(
            stamp=stamp,
            mmsi=transponder.mmsi,
            message_type=5 if transponder.ais_class == "A" else 24,
            name=transponder.name or None,
            ship_type=transponder.ship_type or None,
            **dimensions,
        )
        heard.append((stamp, report))
        t += transponder.static_interval
    return heard
