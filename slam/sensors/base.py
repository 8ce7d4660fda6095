"""What a sensor module is: its part of the estimator, and the small context it is handed.

A sensor (one per measurement kind, `slam.sensors.<kind>`) processes its measurements in capture
order (refusing one by raising `Refusal`), may measure the motion between two keyframes or
predict the state past the latest one, and adds its factors when a keyframe is made. It reaches
the rest of the estimator only through `Context`, and the graph only through the `Interval` and
`Keyframe` it is given.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import gtsam
import numpy as np

from slam.config import SlamConfig
from slam.geodesy import Datum, LocalFrame
from slam.measurements import Attitude, GpsFix, ImuSample, Measurement
from slam.validation import SENSOR_FAILURE

if TYPE_CHECKING:
    from slam.graph import Graph
    from slam.intake import Ledger
    from slam.placement import PoseEstimate
    from slam.sensors.imu import ImuSensor

log = logging.getLogger(__name__)


@dataclass
class Startup:
    """What the sensors have seen before the first keyframe can be placed."""

    imu: list[ImuSample] = field(default_factory=list)
    attitude: Attitude | None = None
    fixes: list[tuple[GpsFix, np.ndarray]] = field(default_factory=list)  # fix, antenna in map
    first_stamp: float | None = None
    # What the start waits for, for status ("waiting for heading: 1.5 of 4.2 m travelled, ...").
    waiting: str = "waiting for a measurement that places the vessel (GPS, IMU, AHRS, odometry)"

    def keep_imu(self, sample: ImuSample, most: int) -> None:
        self.imu.append(sample)
        del self.imu[:-most]


@dataclass
class Georeference:
    """The map frame's tie to WGS84: a configured datum, or the first fix's."""

    local_frame: LocalFrame | None = None
    by_gps: bool = False  # tied by GPS fixes, not only by a configured datum
    configured: bool = False  # the datum is the config's (else the first fix's)

    @classmethod
    def from_config(cls, config: SlamConfig) -> Georeference:
        datum = config.datum
        if datum.latitude_deg is None:
            return cls()
        frame = LocalFrame(Datum(datum.latitude_deg, datum.longitude_deg, datum.altitude_m))
        return cls(frame, configured=True)


@dataclass
class Interval:
    """The motion between keyframes `start` and `end`: where sensors add what measured it."""

    start: int
    end: int
    start_stamp: float
    end_stamp: float
    factors: gtsam.NonlinearFactorGraph
    values: gtsam.Values  # of the new keyframe's variables
    start_pose: gtsam.Pose3  # the latest estimate of keyframe `start`, base_link in map


@dataclass
class Keyframe:
    """A new keyframe's update: its index and stamp (s since epoch), the state predicted for it,
    and the new factors and values that sensors add to."""

    index: int
    stamp: float
    predicted: gtsam.NavState
    factors: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    # position among `factors` -> (builder, arguments) of each factor gtsam cannot serialize
    recipes: dict[int, tuple] = field(default_factory=dict)

    def add_rebuildable(self, build, *args) -> None:
        """Add the factor `build(*args)` (a module-level function, picklable arguments) for a
        factor gtsam cannot serialize (a CustomFactor, PoseRotationPrior3D): a checkpoint
        stores the recipe and builds it again."""
        self.recipes[self.factors.size()] = (build, args)
        self.factors.add(build(*args))


def rotation_prior(key: int, rotation: gtsam.Rot3, covariance: np.ndarray) -> gtsam.NonlinearFactor:
    """The orientation of pose `key` near `rotation` (covariance about base_link axes)."""
    return gtsam.PoseRotationPrior3D(
        key, rotation, gtsam.noiseModel.Gaussian.Covariance(covariance)
    )


class Context(Protocol):
    """What a sensor may read and do in the estimator (the estimator implements it)."""

    config: SlamConfig
    frames: dict[str, gtsam.Pose3]
    ledger: Ledger
    startup: Startup
    georeference: Georeference
    now: float  # capture time (s since epoch) of the measurement being processed
    imu: ImuSensor  # the preintegration since the latest keyframe
    bias: gtsam.imuBias.ConstantBias  # of the latest keyframe
    velocity_covariance: np.ndarray  # (m/s)^2, of the latest keyframe

    @property
    def initialized(self) -> bool: ...

    @property
    def keyframe(self) -> int: ...

    @property
    def keyframe_stamp(self) -> float: ...

    def latest(self) -> PoseEstimate | None: ...

    def predicted(self, latest: PoseEstimate | None = None) -> gtsam.NavState: ...

    def bring_to(self, stamp: float) -> None: ...

    def add_update(self, stamp: float) -> None: ...


class Sensor:
    """One measurement kind's part of the estimator; each method's default does nothing."""

    # Whether processing one of its measurements may make a keyframe (features time their own).
    makes_keyframes = True

    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph: Graph) -> None:
        self.config = config
        self.frames = frames
        self.graph = graph

    def queued(self, measurement: Measurement) -> None:
        """One of its measurements was admitted into the reorder buffer (not yet processed)."""

    def process(self, measurement: Measurement, context: Context) -> None:
        """Take one measurement in capture order; raise `Refusal` to refuse it."""

    def start(self, stamp: float, bias: gtsam.imuBias.ConstantBias) -> None:
        """The first keyframe is placed at `stamp`."""

    def predict(
        self, latest: PoseEstimate, now: float, bias: gtsam.imuBias.ConstantBias
    ) -> gtsam.NavState | None:
        """The state carried from the latest keyframe to `now`, if this sensor measured it."""
        return None

    def motion_factors(self, interval: Interval) -> bool:
        """Add what this sensor measured between two keyframes; returns whether it did."""
        return False

    def keyframe_factors(self, keyframe: Keyframe, context: Context) -> None:
        """Add this sensor's factors on a new keyframe (or on an update at the newest one)."""

    def factors_placed(self, result: gtsam.ISAM2Result, offset: int) -> None:
        """The update took the factors this sensor added: `result` says where in iSAM2, and
        `offset` where its first factor sits among the accepted ones."""

    def update_failed(self) -> None:
        """The update that carried this sensor's factors failed and was dropped."""

    def renumbered(self, renumbering: np.ndarray, summary: dict[int, int]) -> None:
        """The graph restarted (a rebuild, or old keyframes marginalized): the factor at index i
        is now at `renumbering[i]` (-1: marginalized), and `summary` gives for each variable the
        marginalized factors touched the index of the summary factor that holds it now."""

    def keyframe_done(self, stamp: float, bias: gtsam.imuBias.ConstantBias) -> None:
        """The update at `stamp` succeeded: start accumulating towards the next keyframe."""

    def paces_keyframes(self, stamp: float) -> bool:
        """Whether keyframes should sit on this sensor's measurements around `stamp`."""
        return False

    def map_layers(self, trajectory: list[tuple[float, gtsam.Pose3]]) -> dict[str, list]:
        """Extra layers this sensor serves with the trajectory in the map (name -> entries)."""
        return {}


def keyframe_done_all(
    sensors, stamp: float, bias: gtsam.imuBias.ConstantBias, ledger: Ledger
) -> None:
    """Each sensor starts its next interval after an update. The update stands whatever one of
    them does: the others have already moved on to the new keyframe, so rolling it back would
    leave them (and the graph) out of step."""
    for sensor in sensors:
        try:
            sensor.keyframe_done(stamp, bias)
        except Exception as error:  # a sensor module's bug: reported, contained
            name = type(sensor).__name__
            log.error("%s failed after the update at %.3f", name, stamp, exc_info=error)
            ledger.failure(stamp, SENSOR_FAILURE, f"{name}: {type(error).__name__}: {error}")
