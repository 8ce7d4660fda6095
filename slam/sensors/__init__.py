"""The registry of measurement kinds: one entry per sensor module, read by everything that
handles kinds (validation, reorder ties, the estimator's sensors, wire converters, key tables and
the daemon's subscriptions). docs/architecture.md: how to add a sensor."""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

from slam.measurements import Attitude, FeatureArray, GpsFix, ImuSample, Measurement, Odometry
from slam.sensors import ais, attitude, depth, features, gps, imu, odometry
from slam.sensors.base import Sensor


@dataclass(frozen=True)
class SensorKind:
    """One measurement kind.

    name: in counts, decisions and status; measurement: its dataclass (slam.measurements or
    the sensor module); schema: its wire schema; key: the key suffix it travels on under the
    vessel prefix, with `{field}` filled from the measurement; rank: ties in capture time are
    processed in rank order (inertial data first: it moves the state to the stamp);
    validate(config, measurement) raises Refusal; sensor: its part of the estimator; batch: the
    wire field under which one message carries many measurements of one frame (IMU samples);
    logs_use: whether each used measurement is logged as a decision (not 100 Hz samples).
    """

    name: str
    measurement: type
    schema: str
    key: str
    rank: int
    validate: Callable
    sensor: type[Sensor]
    batch: str | None = None
    logs_use: bool = True

    def key_of(self, item: object) -> str:
        """The key suffix of a measurement, or of its wire message (same field names)."""
        return self.key.format(**{name: getattr(item, name) for name in self._key_fields})

    @cached_property
    def _key_fields(self) -> tuple[str, ...]:
        # Parsed once: every admitted measurement asks for its key.
        return tuple(re.findall(r"\{(\w+)\}", self.key))


# In the order the estimator consults its sensors: motion (IMU, odometry) before keyframe
# factors (GPS, attitude, landmarks).
KINDS: tuple[SensorKind, ...] = (
    SensorKind(
        "imu",
        ImuSample,
        "asv.imu_batch/1",
        "sensors/imu",
        0,
        imu.validate,
        imu.ImuSensor,
        batch="samples",
        logs_use=False,
    ),
    SensorKind(
        "odometry",
        Odometry,
        "asv.odometry/1",
        "sensors/odom",
        2,
        odometry.validate,
        odometry.OdometrySensor,
    ),
    SensorKind("gps", GpsFix, "asv.gps_fix/1", "sensors/gps", 3, gps.validate, gps.GpsSensor),
    SensorKind(
        "attitude",
        Attitude,
        "asv.attitude/1",
        "sensors/attitude",
        1,
        attitude.validate,
        attitude.AttitudeSensor,
    ),
    SensorKind(
        "features",
        FeatureArray,
        "asv.feature_array/1",
        "features/{detector}",
        4,
        features.validate,
        features.FeatureSensor,
    ),
    SensorKind(
        "depth",
        depth.DepthSounding,
        "asv.depth/1",
        "sensors/depth",
        5,
        depth.validate,
        depth.DepthSensor,
    ),
    SensorKind(
        "ais", ais.AisReport, "asv.ais_target/1", "sensors/ais", 6, ais.validate, ais.AisSensor
    ),
)

_BY_TYPE = {kind.measurement: kind for kind in KINDS}
_BY_NAME = {kind.name: kind for kind in KINDS}


def kind_of(measurement: Measurement) -> SensorKind:
    try:
        return _BY_TYPE[type(measurement)]
    except KeyError:
        raise TypeError(f"not a measurement kind: {type(measurement).__name__}") from None


def kind_named(name: str) -> SensorKind:
    return _BY_NAME[name]
