"""The daemon: Zenoh in, one estimator worker, Zenoh out, every accepted input recorded first.

Zenoh callbacks only enqueue. The worker (the thread that calls `run`) owns the estimator: it
answers queries, decodes and records inputs, feeds them to the estimator, publishes refusals on
the diagnostics key, the pose at `pose_rate` and the status at `status_rate`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from slam.config import SlamConfig
from slam.estimator import Estimator
from slam.measurements import Decision
from transport.recording import RecordingWriter, read_messages
from transport.replay import ingest
from transport.schema import (
    DiagnosticMsg,
    FeatureArrayMsg,
    Message,
    SchemaError,
    decode_input,
    encode,
    key_for,
)
from transport.snapshot import (
    graph,
    landmark_entries,
    live_entries,
    map_snapshot,
    obstacles,
    pose_message,
)
from transport.zenoh_session import json_encoding, session_config

log = logging.getLogger(__name__)

SEGMENT_GLOB = "recording-*.jsonl"
# Key suffix each measurement kind arrives on (features: features/<detector>).
INPUT_KEYS = {
    "imu": "sensors/imu",
    "attitude": "sensors/attitude",
    "gps": "sensors/gps",
    "odometry": "sensors/odom",
}
ACCEPTED_ENCODINGS = ("application/json", "text/json", "zenoh/bytes", "zenoh/string", "text/plain")


@dataclass(frozen=True)
class _Input:
    key: str
    payload: bytes
    encoding: str
    received: float


def _landmark_changed(before: dict | None, after: dict) -> bool:
    if before is None or (before["state"], before["class"]) != (after["state"], after["class"]):
        return True
    moved = np.linalg.norm(np.subtract(after["position"], before["position"]))
    sped = np.linalg.norm(np.subtract(after["velocity"], before["velocity"]))
    return bool(moved > 0.01 or sped > 0.01)


def _percentiles(values) -> dict:
    if not values:
        return {"p50": None, "p99": None, "max": None}
    p50, p99, top = np.percentile(list(values), [50, 99, 100])
    return {"p50": float(p50), "p99": float(p99), "max": float(top)}


def segment_paths(data_dir: Path) -> list[Path]:
    return sorted(data_dir.glob(SEGMENT_GLOB))


class Daemon:
    """One vessel's SLAM service: `run(stop)` recovers and serves; `stop.set()` ends it cleanly."""

    def __init__(self, config: SlamConfig, data_dir: Path | None = None) -> None:
        self.config = config
        self.prefix = config.daemon.prefix.rstrip("/")
        self.data_dir = Path(data_dir or config.daemon.data_dir)
        self.estimator = Estimator(config)
        self.inputs: queue.Queue[_Input] = queue.Queue(maxsize=config.daemon.queues.inputs)
        self.queries: queue.Queue[tuple[str, zenoh.Query, float]] = queue.Queue(
            maxsize=config.daemon.queues.queries
        )
        self.dropped: Counter = Counter()
        self.counts: Counter = Counter()
        self.max_depth = 0
        self._published_landmarks: dict[int, dict] = {}
        self._changes_version = -1
        # Recent latencies (ms): callback -> input buffered; query wait and service in the worker.
        self.latencies: dict[str, deque] = {
            name: deque(maxlen=2000) for name in ("intake", "query_wait", "query_service")
        }
        self.recovered = 0
        self._published_decisions = 0
        self._reported_drops: Counter = Counter()
        self._writer: RecordingWriter | None = None
        self._session: zenoh.Session | None = None

    # ---------------------------------------------------------------- recovery and recording

    def recover(self) -> int:
        """Replay every recorded segment, in order, into a fresh estimator; returns messages."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        for segment in segment_paths(self.data_dir):
            for received, message in read_messages(segment):
                ingest(self.estimator, message, received)
                self.recovered += 1
        self._published_decisions = len(self.estimator.decisions)
        log.info(
            "recovered %d messages, %d keyframes from %s",
            self.recovered,
            self.estimator.num_keyframes,
            self.data_dir,
        )
        self._open_segment()
        return self.recovered

    def _open_segment(self) -> None:
        segments = segment_paths(self.data_dir)
        path = segments[-1] if segments else self.data_dir / "recording-000001.jsonl"
        if path.exists() and path.stat().st_size >= self.config.daemon.rotate_bytes:
            index = int(path.stem.split("-")[1]) + 1
            path = self.data_dir / f"recording-{index:06d}.jsonl"
        if self._writer is not None:
            self._writer.close()
        self._writer = RecordingWriter(path, self.config.vessel.name, self.config.daemon.fsync)

    def _record(self, message: Message, received: float) -> None:
        self._writer.write(message, received)
        if self._writer.path.stat().st_size >= self.config.daemon.rotate_bytes:
            self._open_segment()

    # ---------------------------------------------------------------- callbacks: enqueue only

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = _Input(
            str(sample.key_expr), sample.payload.to_bytes(), str(sample.encoding), time.time()
        )
        try:
            self.inputs.put_nowait(item)
        except queue.Full:
            self.dropped[item.key] += 1

    def _on_query(self, kind: str):
        def enqueue(query: zenoh.Query) -> None:
            try:
                self.queries.put_nowait((kind, query, time.monotonic()))
            except queue.Full:
                query.reply_err("busy: query queue full")
                self.dropped["queries"] += 1

        return enqueue

    # ---------------------------------------------------------------- worker

    def run(self, stop: threading.Event, ready: threading.Event | None = None) -> None:
        """Open the session (listening at once, so clients can connect and wait), recover from
        the recording, then serve: the liveliness token is declared only once recovered."""
        key = f"{self.prefix}/slam"
        with zenoh.open(session_config(self.config.zenoh)) as session:
            self._session = session
            self.recover()
            # indirect=False: run the (enqueue-only) callback on Zenoh's own receive thread.
            # The default hands each subscriber its own Python thread, which reorders samples
            # of different keys that arrived in order on the same link.
            on_sample = zenoh.handlers.Callback(self._on_sample, indirect=False)
            subscribers = [
                session.declare_subscriber(f"{self.prefix}/{inputs}/**", on_sample)
                for inputs in ("sensors", "features")
            ]
            queryables = [
                session.declare_queryable(f"{key}/{kind}", self._on_query(kind))
                for kind in ("pose", "map", "obstacles", "graph", "status")
            ]
            self._pose_pub = session.declare_publisher(
                f"{key}/pose", encoding=json_encoding("asv.pose/1")
            )
            self._diag_pub = session.declare_publisher(
                f"{key}/diagnostics", encoding=json_encoding("asv.diagnostic/1")
            )
            self._changes_pub = session.declare_publisher(
                f"{key}/map/changes", encoding=json_encoding("asv.map_changes/1")
            )
            self._status_pub = session.declare_publisher(
                f"{key}/status", encoding=json_encoding("asv.status/1")
            )
            token = session.liveliness().declare_token(f"{key}/alive")
            if ready is not None:
                ready.set()
            log.info("serving under %s/ on %s", self.prefix, self.config.zenoh.listen)
            try:
                self._loop(stop)
            finally:
                self._drain()
                token.undeclare()
                for subscriber in subscribers:
                    subscriber.undeclare()
                for queryable in queryables:
                    queryable.undeclare()
                self._publish_status()
                self._writer.close()
                log.info("stopped: %s", json.dumps(self.status()["daemon"]))

    def _loop(self, stop: threading.Event) -> None:
        pose_period = 1.0 / self.config.daemon.pose_rate
        status_period = 1.0 / self.config.daemon.status_rate
        changes_period = 1.0 / self.config.daemon.map_changes_rate
        next_pose = next_status = next_changes = time.monotonic()
        while not stop.is_set():
            # Priorities: queries, then intake (decode, record, buffer: cheap, and it is what
            # makes a new detection visible), then one estimation step at a time.
            self._answer_queries()
            if not self._take_input() and not self._estimate_step():
                with contextlib.suppress(queue.Empty):
                    self._handle(self.inputs.get(timeout=0.002))
            self._report_drops()
            now = time.monotonic()
            if now >= next_pose:
                self._publish_pose()
                next_pose = now + pose_period
            if now >= next_status:
                self._publish_status()
                next_status = now + status_period
            if now >= next_changes and self.estimator.updates != self._changes_version:
                self._publish_landmark_changes()
                next_changes = now + changes_period

    def _take_input(self) -> bool:
        try:
            item = self.inputs.get_nowait()
        except queue.Empty:
            return False
        self._handle(item)
        return True

    def _estimate_step(self) -> bool:
        """Process one measurement the reorder lag has released; False when none is ready."""
        processed = self.estimator.process_ready(limit=1)
        self._publish_refusals()
        return processed > 0

    def _drain(self) -> None:
        """Shutdown: everything already queued is still recorded and applied."""
        while self._take_input():
            pass
        while self._estimate_step():
            pass

    def _handle(self, item: _Input) -> None:
        self.max_depth = max(self.max_depth, self.inputs.qsize() + 1)
        self.counts["received"] += 1
        try:
            message = self._decode(item)
        except SchemaError as error:
            self._diagnose(item.key, item.received, "invalid_message", str(error), error.field)
            return
        self._record(message, item.received)
        decisions = ingest(self.estimator, message, item.received, process=False)
        if isinstance(message, FeatureArrayMsg) and decisions[0].accepted:
            self._publish_live(message)
        self.latencies["intake"].append((time.time() - item.received) * 1e3)
        self.counts["accepted"] += 1
        self._publish_refusals()

    def _decode(self, item: _Input) -> Message:
        if len(item.payload) > self.config.daemon.max_payload_bytes:
            raise SchemaError(
                "payload",
                f"{len(item.payload)} bytes exceeds {self.config.daemon.max_payload_bytes}",
            )
        mime = item.encoding.split(";")[0]
        if mime not in ACCEPTED_ENCODINGS:
            raise SchemaError("encoding", f"{item.encoding!r} is not JSON")
        message = decode_input(item.payload)
        expected = f"{self.prefix}/{key_for(message)}"
        if item.key != expected:
            raise SchemaError("schema", f"a {message.schema_} message belongs on {expected}")
        declared = item.encoding.split(";", 1)[1] if ";" in item.encoding else None
        if declared and declared != message.schema_:
            raise SchemaError(
                "encoding", f"declares schema {declared}, payload is {message.schema_}"
            )
        return message

    # ---------------------------------------------------------------- outputs

    def _diagnose(
        self,
        key: str,
        stamp: float,
        reason: str,
        detail: str,
        field: str | None = None,
        capture_stamp: float | None = None,
    ) -> None:
        self.counts[f"refused_{reason}"] += 1
        log.warning("refused %s: %s %s", key, reason, detail)
        diagnostic = DiagnosticMsg(
            stamp=stamp,
            key=key,
            reason=reason,
            field=field,
            detail=detail[:500],
            capture_stamp=capture_stamp,
        )
        self._diag_pub.put(encode(diagnostic))

    def _publish_refusals(self) -> None:
        decisions = self.estimator.decisions
        for decision in decisions[self._published_decisions :]:
            if not decision.accepted:
                self._diagnose(
                    self._input_key(decision),
                    time.time(),
                    decision.reason,
                    decision.detail,
                    capture_stamp=decision.stamp,
                )
        self._published_decisions = len(decisions)

    def _input_key(self, decision: Decision) -> str:
        """The key the refused measurement came in on."""
        if decision.kind == "features":
            return f"{self.prefix}/features/{decision.extra.get('detector', '*')}"
        return f"{self.prefix}/{INPUT_KEYS[decision.kind]}"

    def _report_drops(self) -> None:
        """A full queue refused messages in a callback: say so here, once per batch of drops."""
        for key, count in list(self.dropped.items()):
            new = count - self._reported_drops[key]
            if new > 0:
                self._diagnose(
                    key,
                    time.time(),
                    "queue_full",
                    f"{new} messages refused, input queue full "
                    f"({self.inputs.maxsize}); {count} in all",
                )
                self._reported_drops[key] = count

    def _publish_pose(self) -> None:
        estimate = self.estimator.predict(self.estimator.newest_stamp)
        if estimate is not None:
            self._pose_pub.put(encode(pose_message(self.estimator, estimate)))

    def _publish_live(self, message: FeatureArrayMsg) -> None:
        """A new detection frame, placed on arrival: pushed at once, for an autopilot that
        cannot wait the reorder lag (or poll for it)."""
        frame = [
            live
            for live in self.estimator.live_detections()
            if live.detector == message.detector and live.stamp == message.stamp
        ]
        if frame:
            self._put_changes(message.stamp, live=live_entries(self.estimator, frame))

    def _publish_landmark_changes(self) -> None:
        """Landmarks new, changed (state, class, moved > 1 cm, velocity) or removed since the last
        change message, at most `map_changes_rate` times a second."""
        self._changes_version = self.estimator.updates
        current = {entry["id"]: entry for entry in landmark_entries(self.estimator)}
        changed = [
            entry
            for lid, entry in current.items()
            if _landmark_changed(self._published_landmarks.get(lid), entry)
        ]
        removed = sorted(set(self._published_landmarks) - set(current))
        if changed or removed:
            self._put_changes(self.estimator.newest_stamp, landmarks=changed, removed=removed)
        self._published_landmarks = current

    def _put_changes(self, stamp: float, landmarks=(), removed=(), live=()) -> None:
        self._changes_pub.put(
            json.dumps(
                {
                    "schema": "asv.map_changes/1",
                    "stamp": stamp,
                    "frame_id": "map",
                    "keyframes": self.estimator.num_keyframes,
                    "landmarks": list(landmarks),
                    "removed": list(removed),
                    "live_detections": list(live),
                }
            )
        )

    def _publish_status(self) -> None:
        self._status_pub.put(json.dumps(self.status()))

    def status(self) -> dict:
        return {
            "schema": "asv.status/1",
            "stamp": time.time(),
            "estimator": self.estimator.status(),
            "daemon": {
                "queue_depth": self.inputs.qsize(),
                "queue_capacity": self.inputs.maxsize,
                "queue_max_depth": self.max_depth,
                "dropped": dict(self.dropped),
                "counts": dict(self.counts),
                "recovered_messages": self.recovered,
                "update_ms": self._update_percentiles(),
                **{f"{name}_ms": _percentiles(values) for name, values in self.latencies.items()},
                "recording": str(self._writer.path) if self._writer else None,
            },
        }

    def _update_percentiles(self) -> dict:
        return _percentiles([t.update_seconds * 1e3 for t in self.estimator.timings[-1000:]])

    def _answer_queries(self) -> None:
        while True:
            try:
                kind, query, enqueued = self.queries.get_nowait()
            except queue.Empty:
                return
            started = time.monotonic()
            try:
                self._answer(kind, query)
            finally:
                query.drop()
            self.latencies["query_wait"].append((started - enqueued) * 1e3)
            self.latencies["query_service"].append((time.monotonic() - started) * 1e3)

    def _answer(self, kind: str, query: zenoh.Query) -> None:
        parameters = query.parameters
        if kind == "pose":
            estimate = self.estimator.predict(self.estimator.newest_stamp)
            if estimate is None:
                query.reply_err("not initialized")
                return
            payload, schema = encode(pose_message(self.estimator, estimate)), "asv.pose/1"
        elif kind == "map":
            wanted = {
                name: parameters.get(name) in ("true", "1", "yes")
                for name in ("trajectory", "graph")
            }
            payload = json.dumps(
                map_snapshot(
                    self.estimator,
                    include_trajectory=wanted["trajectory"],
                    include_graph=wanted["graph"],
                )
            )
            schema = "asv.map/1"
        elif kind == "obstacles":
            selection = {name: parameters.get(name) for name in ("radius", "class")}
            selection = {name: value for name, value in selection.items() if value}
            payload, schema = json.dumps(obstacles(self.estimator, selection)), "asv.obstacles/1"
        elif kind == "graph":
            payload, schema = json.dumps(graph(self.estimator)), "asv.graph/1"
        else:
            payload, schema = json.dumps(self.status()), "asv.status/1"
        query.reply(query.key_expr, payload, encoding=json_encoding(schema))
