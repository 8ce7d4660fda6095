"""`slam bridge mavlink`: the autopilot's link (pymavlink) on one side, the daemon (Zenoh) on
the other.

In: GPS, AHRS and IMU messages (transport.mavlink.inbound) published to the daemon as any
front-end's. Out: HEARTBEAT as a companion computer (1 Hz), TIMESYNC requests (until
SYSTEM_TIME gives the autopilot's Unix time), ODOMETRY from the daemon's pose stream at
`mavlink.odometry_rate`, and OBSTACLE_DISTANCE_3D for the nearest mapped, AIS-only and live
obstacles at `mavlink.obstacle_rate` (transport.mavlink.outbound).

The Zenoh side only hands samples over (the pose to a one-slot queue; the obstacles query runs
in its own thread); the MAVLink loop does the rest.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from slam.errors import SlamError
from transport.mavlink.inbound import MavlinkInput
from transport.mavlink.link import open_link
from transport.mavlink.outbound import obstacle_fields, odometry_fields
from transport.service.client import SlamClient
from transport.service.config import ServiceConfig
from transport.wire.schema import PoseMsg, encode, from_measurement, key_for

log = logging.getLogger(__name__)

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
TIMESYNC_INTERVAL = 1.0  # s between TIMESYNC requests while no SYSTEM_TIME has come
LIVE_OBSTACLE_IDS = 32767  # a live detection not yet mapped: counted down from here
MAV_CMD_SET_MESSAGE_INTERVAL = 511
RATE_SLACK = 0.8  # of a period: ODOMETRY may leave this early
MESSAGE_IDS = {
    "HIGHRES_IMU": 105,
    "SCALED_IMU": 26,
    "ATTITUDE": 30,
    "ATTITUDE_QUATERNION": 31,
    "GPS_RAW_INT": 24,
    "GPS_INPUT": 232,
    "SYSTEM_TIME": 2,
}


def open_bridge_link(spec: str, config: ServiceConfig):
    """The autopilot's link, with the bridge's own ids on it."""
    return open_link(spec, config.mavlink.system_id, config.mavlink.component_id)


@dataclass
class _Clocks:
    odometry: float = 0.0
    heartbeat: float = 0.0
    timesync: float = 0.0
    asked: float = -1e9


@dataclass
class MavlinkBridge:
    config: ServiceConfig
    link: object  # a pymavlink connection
    client: SlamClient
    counts: Counter = field(default_factory=Counter)

    def __post_init__(self) -> None:
        self.input = MavlinkInput(self.config, uere=self.config.mavlink.uere)
        self.counts = self.input.counts
        self._poses: queue.Queue[PoseMsg] = queue.Queue(maxsize=1)
        self._obstacles: queue.Queue[tuple[PoseMsg, dict]] = queue.Queue(maxsize=1)
        self._publishers: dict = {}
        self._clocks = _Clocks()
        self._last_pose: PoseMsg | None = None
        self._resets = 0

    def run(self, stop: threading.Event) -> dict:
        """Bridge until `stop` is set; returns the counts."""
        subscriber = self.client.subscribe_pose(self._offer_pose)
        worker = threading.Thread(target=self._query_obstacles, args=(stop,), daemon=True)
        worker.start()
        try:
            while not stop.is_set():
                message = self.link.recv_match(blocking=True, timeout=0.02)
                if message is not None:
                    self._take(message)
                self._send_due(time.monotonic())
        finally:
            subscriber.undeclare()
            worker.join(timeout=2.0)
        return dict(self.counts)

    # ------------------------------------------------------------------ in

    def _take(self, message) -> None:
        kind = message.get_type()
        if kind == "BAD_DATA":
            self.counts["bad_data"] += 1
            return
        if kind == "HEARTBEAT" and message.autopilot != MAV_AUTOPILOT_INVALID:
            self._ask_for_messages(message.get_srcSystem(), message.get_srcComponent())
        for measurement in self.input.feed(message):
            try:
                wire = from_measurement(measurement)
            except ValueError as error:  # a value the schema refuses: counted, not sent
                self.counts["refused_by_schema"] += 1
                log.warning("not sent, the schema refuses it: %s", str(error).splitlines()[:2])
                continue
            key = key_for(wire)
            if key not in self._publishers:
                self._publishers[key] = self.client.input_publisher(key, wire.schema_)
            self._publishers[key].put(encode(wire))
            self.counts["published"] += 1

    def _ask_for_messages(self, system: int, component: int) -> None:
        """The autopilot is heard: ask it for the messages the estimator needs at their rates
        (again every 5 s until it sends them: a command may be lost)."""
        now = time.monotonic()
        wanted = self.config.mavlink.message_rates
        if now - self._clocks.asked < 5.0 or all(self.counts[name] for name in wanted):
            return
        self._clocks.asked = now
        for name, rate in wanted.items():
            self.link.mav.command_long_send(
                system, component, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                MESSAGE_IDS[name], 1e6 / rate, 0, 0, 0, 0, 0,
            )  # fmt: skip

    def _offer_pose(self, pose: PoseMsg) -> None:
        """Zenoh's callback: keep the newest pose for the loop."""
        with contextlib.suppress(queue.Empty):
            self._poses.get_nowait()
        self._poses.put_nowait(pose)

    def _query_obstacles(self, stop: threading.Event) -> None:
        """At the obstacle rate, the daemon's obstacles around the newest pose."""
        period = 1.0 / self.config.mavlink.obstacle_rate
        radius = self.config.mavlink.max_distance
        while not stop.wait(period):
            pose = self._last_pose
            if pose is None:
                continue
            try:
                reply = self.client.query("obstacles", f"radius={radius}", timeout=period)
            except SlamError as error:
                self.counts["obstacle_query_failed"] += 1
                log.debug("obstacles query: %s", error)
                continue
            with contextlib.suppress(queue.Empty):
                self._obstacles.get_nowait()
            self._obstacles.put_nowait((pose, reply))

    # ------------------------------------------------------------------ out

    def _send_due(self, now: float) -> None:
        mav = self.link.mav
        if now - self._clocks.heartbeat >= 1.0:
            self._clocks.heartbeat = now
            mav.heartbeat_send(
                MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
            )
        if (
            self.input.time_base.source != "system_time"
            and now - self._clocks.timesync >= TIMESYNC_INTERVAL
        ):
            self._clocks.timesync = now
            mav.timesync_send(*self.input.timesync_request())
        self._send_odometry(now)
        try:
            pose, reply = self._obstacles.get_nowait()
        except queue.Empty:
            return
        self._send_obstacles(pose, reply)

    def _send_odometry(self, now: float) -> None:
        try:
            pose = self._poses.get_nowait()
        except queue.Empty:
            return
        last = self._last_pose
        if last is not None and pose.keyframe < last.keyframe:
            self._resets += 1  # the estimator started again: the autopilot must re-anchor
        self._last_pose = pose
        # The rate with slack: poses come at the same rate with jitter, and one a little early
        # would otherwise wait a whole period.
        if now - self._clocks.odometry < RATE_SLACK / self.config.mavlink.odometry_rate:
            return
        self._clocks.odometry = now
        fields = odometry_fields(pose, self._autopilot_usec(pose.stamp), self._resets)
        self.link.mav.odometry_send(**fields)
        self.counts["odometry_sent"] += 1

    def _send_obstacles(self, pose: PoseMsg, reply: dict) -> None:
        entries = list(reply["obstacles"])
        new = [d for d in reply.get("live_detections", []) if d.get("landmark") is None]
        entries += [{**d, "id": LIVE_OBSTACLE_IDS - i} for i, d in enumerate(new)]
        mavlink = self.config.mavlink
        boot = self.input.time_base.boot(pose.stamp)
        time_boot_ms = 0 if boot is None else int(boot * 1000) % 2**32  # uint32 on the wire
        for fields in obstacle_fields(
            pose,
            entries,
            time_boot_ms,
            mavlink.obstacles,
            mavlink.min_distance,
            mavlink.max_distance,
        ):
            self.link.mav.obstacle_distance_3d_send(**fields)
            self.counts["obstacles_sent"] += 1

    def _autopilot_usec(self, stamp: float) -> int:
        """A capture stamp in the autopilot's time since boot (as its own messages carry),
        else in Unix time."""
        boot = self.input.time_base.boot(stamp)
        return round((stamp if boot is None else boot) * 1e6)
