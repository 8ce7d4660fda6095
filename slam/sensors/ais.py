"""AIS (Automatic Identification System): what other stations broadcast about themselves.

A report (`AisReport`, one decoded AIS message; `frontends.ais` decodes them) is about one station,
by its MMSI: a position report (types 1, 2, 3 class A; 18, 19 class B; 27 long range), static
data (5 class A; 24 class B: name, call sign, ship type, the antenna's offsets to bow, stern,
port and starboard) or an aid to navigation (21: a charted buoy, beacon or light).

The sensor keeps the latest of each station (`AisTargets`) in WGS84 and places it in the map
frame only when asked, so targets heard before the map is georeferenced are not lost. A vessel is
predicted between its reports at its course and speed over ground; aids to navigation stay at
their charted position. Reports constrain no pose: an AIS position is the other station's own
GNSS, a few metres off, and says nothing about ours. `AisIdentities` says which mapped vessel
(a camera or LiDAR track) each station is, and which stations' reported positions nothing the
sensors see confirms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from slam.config import SlamConfig
from slam.geodesy import LocalFrame
from slam.landmarks import MOVING, STATIC, LandmarkBook
from slam.measurements import spec
from slam.sensors.base import Context, Sensor
from slam.validation import FUTURE_TIMESTAMP, Refusal

POSITION_TYPES = frozenset({1, 2, 3, 18, 19, 27})
STATIC_TYPES = frozenset({5, 24})
AID_TYPE = 21
REPORT_TYPES = POSITION_TYPES | STATIC_TYPES | {AID_TYPE}
CLASS_B_TYPES = frozenset({18, 19, 24})
OWN_SHIP = "own_ship"
STATIC_FIELDS = ("name", "callsign", "ship_type", "to_bow_m", "to_stern_m", "to_port_m",
                 "to_starboard_m")  # fmt: skip
_UNASSIGNABLE = 1e12
AT_REST_STATUS = frozenset({1, 5})  # navigation status: at anchor, moored
MAX_FIX_AHEAD = 2.0  # s a station's fix may seem to follow its reception (the two clocks)


@dataclass(frozen=True)
class AisReport:
    """One decoded AIS message about station `mmsi`: the fields its message type carries, None
    for the others and for what the station marks as not available.

    stamp: when this vessel's receiver heard it, s since epoch. fix_stamp: when the station
    fixed the position it reports (s since epoch, from the report's UTC second), None when the
    report has no time of its own: a report may be heard seconds after its fix (a repeater, a
    busy channel), and the station is predicted from its fix, not from its reception.
    position_accuracy_high: the station's accuracy flag (True: better than 10 m, e.g. DGNSS).
    speed_mps, course_deg, heading_deg: speed and course over ground, true heading (degrees
    clockwise from true north). to_*_m: the station's GNSS antenna to its bow, stern, port and
    starboard (m). ship_type, navigation_status, aid_type: the ITU-R M.1371 codes.
    """

    stamp: float
    mmsi: int = spec(ge=1, le=999_999_999)
    message_type: int = spec(ge=1, le=27)
    fix_stamp: float | None = spec(None, ge=0)
    latitude_deg: float | None = spec(None, ge=-90, le=90)
    longitude_deg: float | None = spec(None, ge=-180, le=180)
    position_accuracy_high: bool | None = None
    speed_mps: float | None = spec(None, ge=0, le=53)
    course_deg: float | None = spec(None, ge=0, le=360)
    heading_deg: float | None = spec(None, ge=0, le=360)
    navigation_status: int | None = spec(None, ge=0, le=15)
    name: str | None = spec(None, max_length=40)
    callsign: str | None = spec(None, max_length=7)
    ship_type: int | None = spec(None, ge=0, le=255)
    to_bow_m: float | None = spec(None, ge=0, le=511)
    to_stern_m: float | None = spec(None, ge=0, le=511)
    to_port_m: float | None = spec(None, ge=0, le=63)
    to_starboard_m: float | None = spec(None, ge=0, le=63)
    aid_type: int | None = spec(None, ge=0, le=31)
    virtual_aid: bool | None = None
    off_position: bool | None = None

    @property
    def has_position(self) -> bool:
        return self.latitude_deg is not None and self.longitude_deg is not None

    @property
    def fixed_at(self) -> float:
        """When its position was fixed (s since epoch): its own time, else its reception."""
        return self.stamp if self.fix_stamp is None else self.fix_stamp


def validate(config: SlamConfig, report: AisReport) -> None:
    if report.message_type not in REPORT_TYPES:
        raise Refusal("unknown_message_type", f"AIS message type {report.message_type}")
    if report.mmsi == config.ais.own_mmsi:
        raise Refusal(OWN_SHIP, f"MMSI {report.mmsi} is this vessel's own")
    if report.message_type in POSITION_TYPES | {AID_TYPE} and not report.has_position:
        raise Refusal("no_position", f"AIS type {report.message_type} without a position")
    if report.fix_stamp is not None and report.fix_stamp > report.stamp + MAX_FIX_AHEAD:
        raise Refusal(
            FUTURE_TIMESTAMP,
            f"fixed at {report.fix_stamp:.3f}, {report.fix_stamp - report.stamp:.3f} s after "
            "it was heard",
            "fix_stamp",
        )


@dataclass
class AisTarget:
    """What one station has told about itself: its newest position report and static data."""

    mmsi: int
    position: AisReport | None = None
    static: dict = field(default_factory=dict)  # name, callsign, ship_type, to_*_m
    reports: int = 0
    heard: float = -math.inf  # the newest report's reception, s since epoch

    @property
    def is_aid(self) -> bool:
        return self.position is not None and self.position.message_type == AID_TYPE

    def take(self, report: AisReport) -> None:
        self.reports += 1
        self.heard = max(self.heard, report.stamp)
        for name in STATIC_FIELDS:
            if getattr(report, name) is not None:
                self.static[name] = getattr(report, name)
        newer = self.position is None or report.fixed_at >= self.position.fixed_at
        if report.has_position and newer:  # a late report of an older fix changes nothing
            self.position = report


def _velocity_enu(report: AisReport) -> np.ndarray:
    """East, north, up velocity from speed and course over ground (m/s)."""
    if report.speed_mps is None or report.course_deg is None:
        return np.zeros(3)
    course = math.radians(report.course_deg)
    return report.speed_mps * np.array([math.sin(course), math.cos(course), 0.0])


@dataclass(frozen=True)
class PlacedTarget:
    """A station in the map frame at `stamp`: its hull centre (the antenna moved by its offsets
    to bow, stern, port and starboard, along its heading), and where its antenna is."""

    target: AisTarget
    stamp: float
    position: np.ndarray  # m, map; z = 0 (the water plane)
    covariance: np.ndarray  # m^2, 3x3
    velocity: np.ndarray  # m/s, map
    velocity_covariance: np.ndarray  # (m/s)^2, 3x3
    antenna: np.ndarray  # m, map

    @property
    def mmsi(self) -> int:
        return self.target.mmsi

    @property
    def age(self) -> float:
        return max(0.0, self.stamp - self.target.position.fixed_at)


class AisTargets:
    """The stations heard, by MMSI; placed in the map frame on request."""

    def __init__(self, config: SlamConfig) -> None:
        self.config = config.ais
        self.targets: dict[int, AisTarget] = {}
        self._antennas: dict[int, tuple] = {}  # MMSI -> (report, local frame, antenna in map)
        self._pruned_at = 64  # stations after the last pruning (at least)

    def take(self, report: AisReport) -> None:
        self.targets.setdefault(report.mmsi, AisTarget(report.mmsi)).take(report)
        self._bound(report.stamp)

    def merge(self, targets: dict[int, AisTarget], stamp: float) -> None:
        """Stations as another holder of them has them now (the live map's copy)."""
        self.targets.update(targets)
        self._bound(stamp)

    def _bound(self, stamp: float) -> None:
        """Forget the stations unheard for twice the timeout, whenever the table has doubled
        since the last time (amortized: a day in a port hears thousands)."""
        if len(self.targets) <= 2 * self._pruned_at:
            return
        horizon = stamp - 2 * self.config.target_timeout
        for mmsi in [m for m, target in self.targets.items() if target.heard < horizon]:
            del self.targets[mmsi]
            self._antennas.pop(mmsi, None)
        self._pruned_at = max(len(self.targets), 64)

    def placed(self, local_frame: LocalFrame, stamp: float) -> list[PlacedTarget]:
        """Each station with a position not older than the timeout at `stamp`, at `stamp` (a
        vessel carried along its course and speed since its report; an aid at its charted
        position)."""
        return [
            self._place(target, local_frame, stamp)
            for target in self.targets.values()
            if target.position is not None
            and stamp - target.position.fixed_at <= self.config.target_timeout
        ]

    def _place(self, target: AisTarget, local_frame: LocalFrame, stamp: float) -> PlacedTarget:
        report = target.position
        age = max(0.0, stamp - report.fixed_at)
        antenna = self._antenna(report, local_frame)
        sigma = (
            self.config.high_accuracy_sigma
            if report.position_accuracy_high
            else self.config.low_accuracy_sigma
        )
        if target.is_aid:
            zero = np.zeros((3, 3))
            covariance = np.diag([sigma**2, sigma**2, 0.0])
            return PlacedTarget(target, stamp, antenna, covariance, np.zeros(3), zero, antenna)
        velocity, velocity_covariance = self._velocity(report)
        centre, offset_variance = self._hull_offset(target, report)
        position = antenna + centre + velocity * age
        variance = sigma**2 + offset_variance
        if self._at_rest(report):
            # It stays (a moored or anchored station reports every 3 min), and once it gets
            # under way it reports every few seconds: its spread does not grow with the age.
            variance += self.config.rest_sigma**2
            covariance = np.diag([variance, variance, 0.0])
            return PlacedTarget(
                target, stamp, position, covariance, velocity, velocity_covariance, antenna
            )
        # Carried forward at constant velocity: the velocity's spread over the age, and what an
        # unknown acceleration makes of it (the constant-velocity model's position variance).
        variance += (self.config.acceleration_sigma * age**2 / 2) ** 2
        covariance = np.diag([variance, variance, 0.0]) + velocity_covariance * age**2
        velocity_covariance = velocity_covariance + np.diag(
            [(self.config.acceleration_sigma * age) ** 2] * 2 + [0.0]
        )
        carried = antenna + velocity * age
        return PlacedTarget(
            target, stamp, position, covariance, velocity, velocity_covariance, carried
        )

    def _antenna(self, report: AisReport, local_frame: LocalFrame) -> np.ndarray:
        """Where a report puts the antenna in the map (on the water plane: AIS gives no height,
        and the map's z = 0 is the datum's); converted once per report."""
        kept = self._antennas.get(report.mmsi)
        if kept is not None and kept[0] is report and kept[1] is local_frame:
            return kept[2]
        antenna = local_frame.to_map(
            report.latitude_deg, report.longitude_deg, local_frame.datum.altitude_m
        )
        antenna[2] = 0.0
        self._antennas[report.mmsi] = (report, local_frame, antenna)
        return antenna

    def _at_rest(self, report: AisReport) -> bool:
        speed = report.speed_mps
        return report.navigation_status in AT_REST_STATUS or (
            speed is not None and speed <= self.config.speed_sigma
        )

    def _velocity(self, report: AisReport) -> tuple[np.ndarray, np.ndarray]:
        """Velocity over ground and its covariance: the speed's sigma along the course, the
        course's across it."""
        speed_sigma = self.config.speed_sigma
        if self._at_rest(report):
            return np.zeros(3), np.diag([speed_sigma**2] * 2 + [0.0])  # no course to speak of
        if report.speed_mps is None or report.course_deg is None:
            return np.zeros(3), np.diag([self.config.unknown_speed_sigma**2] * 2 + [0.0])
        velocity = _velocity_enu(report)
        course = math.radians(report.course_deg)
        along = np.array([math.sin(course), math.cos(course)])
        across = np.array([-along[1], along[0]])
        cross_sigma = math.hypot(
            report.speed_mps * math.radians(self.config.course_sigma_deg), speed_sigma
        )
        horizontal = speed_sigma**2 * np.outer(along, along) + cross_sigma**2 * np.outer(
            across, across
        )
        covariance = np.zeros((3, 3))
        covariance[:2, :2] = horizontal
        return velocity, covariance

    @staticmethod
    def _hull_offset(target: AisTarget, report: AisReport) -> tuple[np.ndarray, float]:
        """From the antenna to the hull's centre (map axes), and the variance left where the
        direction the hull points is unknown."""
        static = target.static
        if "to_bow_m" not in static:
            return np.zeros(3), 0.0
        forward = (static["to_bow_m"] - static["to_stern_m"]) / 2
        left = (static["to_port_m"] - static["to_starboard_m"]) / 2
        direction = report.heading_deg if report.heading_deg is not None else report.course_deg
        if direction is None:
            return np.zeros(3), (forward**2 + left**2) / 2
        yaw = math.radians(direction)
        ahead = np.array([math.sin(yaw), math.cos(yaw), 0.0])
        port = np.array([-math.cos(yaw), math.sin(yaw), 0.0])
        return forward * ahead + left * port, 0.0


def target_class(target: AisTarget) -> str:
    if target.is_aid:
        return "aid_to_navigation"
    if target.position is not None and target.position.message_type in CLASS_B_TYPES:
        return "vessel_class_b"
    return "vessel_class_a"


def identity(target: AisTarget) -> dict:
    """What a station says it is: MMSI, class and its static data."""
    report = target.position
    entry = {"mmsi": target.mmsi, "class": target_class(target), **target.static}
    if report is not None:
        entry["navigation_status"] = report.navigation_status
        if target.is_aid:
            entry.update(
                aid_type=report.aid_type,
                virtual_aid=report.virtual_aid,
                off_position=report.off_position,
            )
    return entry


@dataclass(frozen=True)
class VesselEstimate:
    """A mapped vessel as the sensors see it (a moving track, or a moored vessel's landmark)."""

    landmark: int
    position: np.ndarray
    covariance: np.ndarray
    velocity: np.ndarray
    velocity_covariance: np.ndarray


class AisIdentities:
    """Which AIS station each mapped vessel is, kept from one frame to the next.

    Each time: the stations' hull centres and velocities against the vessels' (Hungarian on the
    Mahalanobis distance of position and velocity together, gated; the pairing of the frame
    before wins ties, so an identity does not flicker between two close vessels). A station the
    sensors should see (within `verification_range` of this vessel) that no vessel matches for
    `verification_time` is `suspect`: its reported position is not where anything is, and the
    sensors' vessels are not moved onto it.
    """

    def __init__(self, config: SlamConfig) -> None:
        self.config = config.ais
        self.of_landmark: dict[int, int] = {}  # landmark id -> MMSI
        self.unconfirmed_since: dict[int, float] = {}  # MMSI -> since when, in range
        self.suspect: set[int] = set()

    @property
    def of_station(self) -> dict[int, int]:
        return {mmsi: landmark for landmark, mmsi in self.of_landmark.items()}

    def update(
        self,
        targets: list[PlacedTarget],
        vessels: list[VesselEstimate],
        marks: list[VesselEstimate],
        own_position: np.ndarray | None,
        stamp: float,
    ) -> None:
        """`vessels`: the map's vessels; `marks`: its static landmarks an aid to navigation may
        be (`ais.charted_classes`)."""
        stations = [t for t in targets if not t.target.is_aid]
        aids = [t for t in targets if t.target.is_aid and _physical(t.target.position)]
        self.of_landmark = self._match(stations, vessels) | self._match(aids, marks)
        matched = set(self.of_landmark.values())
        for target in stations:
            self._verify(target, target.mmsi in matched, own_position, stamp)

    def _match(self, stations: list[PlacedTarget], vessels: list[VesselEstimate]) -> dict:
        if not stations or not vessels:
            return {}
        # Every pair at once, position and velocity: (vessels, stations, 4).
        offset = np.concatenate(
            [
                np.array([v.position[:2] for v in vessels])[:, None]
                - np.array([t.position[:2] for t in stations])[None],
                np.array([v.velocity[:2] for v in vessels])[:, None]
                - np.array([t.velocity[:2] for t in stations])[None],
            ],
            axis=2,
        )
        spread = np.zeros((len(vessels), len(stations), 4, 4))
        spread[..., :2, :2] = (
            np.array([v.covariance[:2, :2] for v in vessels])[:, None]
            + np.array([t.covariance[:2, :2] for t in stations])[None]
        )
        spread[..., 2:, 2:] = (
            np.array([v.velocity_covariance[:2, :2] for v in vessels])[:, None]
            + np.array([t.velocity_covariance[:2, :2] for t in stations])[None]
        )
        distance = np.einsum(
            "ijk,ijk->ij", offset, np.linalg.solve(spread, offset[..., None])[..., 0]
        )
        # Negative log-likelihood: a vague prediction (an old report) does not win a vessel
        # from a precise one; the pairing of the time before is favoured.
        cost = distance + np.linalg.slogdet(spread)[1]
        before = self.of_landmark
        for i, vessel in enumerate(vessels):
            for j, station in enumerate(stations):
                if before.get(vessel.landmark) == station.mmsi:
                    cost[i, j] -= 2 * math.log(self.config.identity_bonus)
        cost[distance > chi2.ppf(self.config.gate_probability, 4)] = _UNASSIGNABLE
        rows, cols = linear_sum_assignment(cost)
        return {
            vessels[i].landmark: stations[j].mmsi
            for i, j in zip(rows, cols, strict=True)
            if cost[i, j] < _UNASSIGNABLE
        }

    def _verify(
        self, target: PlacedTarget, matched: bool, own_position: np.ndarray | None, stamp: float
    ) -> None:
        mmsi = target.mmsi
        if matched:
            self.unconfirmed_since.pop(mmsi, None)
            self.suspect.discard(mmsi)
            return
        in_range = own_position is not None and (
            np.linalg.norm(target.position[:2] - own_position[:2]) <= self.config.verification_range
        )
        if not in_range:
            self.unconfirmed_since.pop(mmsi, None)
            return
        since = self.unconfirmed_since.setdefault(mmsi, stamp)
        if stamp - since >= self.config.verification_time:
            self.suspect.add(mmsi)


def _physical(report: AisReport) -> bool:
    """An aid that is there (not virtual) and on station (not reporting itself off it)."""
    return not report.virtual_aid and not report.off_position


def vessel_estimates(
    book: LandmarkBook, mapped: dict[int, tuple[np.ndarray, np.ndarray]], stamp: float, config
) -> list[VesselEstimate]:
    """The map's vessels at `stamp`: moving tracks predicted to it, moored ones where mapped."""
    return _estimates(book, mapped, stamp, config, lambda name: name.startswith("vessel"))


def mark_estimates(
    book: LandmarkBook, mapped: dict[int, tuple[np.ndarray, np.ndarray]], config
) -> list[VesselEstimate]:
    """The map's static landmarks of the classes an aid to navigation may be (buoys)."""
    classes, still = set(config.ais.charted_classes), np.diag([config.ais.speed_sigma**2] * 2 + [0])
    return [
        VesselEstimate(landmark.id, *mapped[landmark.id], np.zeros(3), still)
        for landmark in book.live(STATIC)
        if landmark.object_class in classes and landmark.id in mapped
    ]


def _estimates(book, mapped, stamp: float, config, wanted) -> list[VesselEstimate]:
    still = np.diag([config.ais.speed_sigma**2] * 2 + [0.0])
    vessels = []
    for landmark in book.live():
        if not wanted(landmark.object_class):
            continue
        if landmark.state == MOVING:
            state, covariance = book.track_at(landmark, stamp)
            vessels.append(
                VesselEstimate(
                    landmark.id, state[:3], covariance[:3, :3], state[3:], covariance[3:, 3:]
                )
            )
        elif landmark.state == STATIC and landmark.id in mapped:
            position, covariance = mapped[landmark.id]
            vessels.append(VesselEstimate(landmark.id, position, covariance, np.zeros(3), still))
    return vessels


class AisSensor(Sensor):
    makes_keyframes = False  # others' positions never time our keyframes

    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self.targets = AisTargets(config)

    def process(self, report: AisReport, context: Context) -> None:
        self.targets.take(report)
        context.ledger.accept(report)
