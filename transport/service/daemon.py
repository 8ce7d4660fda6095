"""The daemon: Zenoh in, the estimator in its own process, Zenoh out, every input recorded first.

Zenoh callbacks only enqueue. The worker (the thread that calls `run`) answers queries, decodes
and records inputs, admits them as the estimator will (`slam.live.LiveMap`) and forwards them
to the estimator process (`transport.service.estimator_process`). It serves the map, pose and
obstacles from the estimator's latest results plus what it has admitted since, so an iSAM2
update in the other process never delays a query or the push of a new detection. It publishes
the estimator's refusals on the diagnostics key, the pose at `pose_rate` and the status at
`status_rate`.
"""

from __future__ import annotations

import contextlib
import json
import logging
import queue
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from slam.errors import DaemonError
from slam.live import LiveMap
from slam.measurements import Decision
from slam.sensors import KINDS
from slam.validation import DUPLICATE
from transport.ros2 import messages as ros2
from transport.service.config import ServiceConfig
from transport.service.duplicates import RecentMessages
from transport.service.estimator_process import EstimatorProcess, percentiles, segment_paths
from transport.service.inputs import Input, InputQueue
from transport.service.messages import (
    Failed,
    FromEstimator,
    Recovered,
    Refusals,
    Reply,
    Results,
    Stopped,
)
from transport.service.outlets import Outlets
from transport.service.session import json_encoding, session_config
from transport.service.views import (
    EntryCache,
    EntryIndex,
    PublishedLandmarks,
    landmark_entries,
    live_entries,
    map_snapshot,
    obstacle_entries,
    obstacles,
    pose_message,
)
from transport.wire import strict_json
from transport.wire.recording import RecordingWriter
from transport.wire.schema import (
    DiagnosticMsg,
    FeatureArrayMsg,
    Message,
    SchemaError,
    capture_stamp,
    decode_input,
    encode,
    key_for,
    to_measurements,
)

log = logging.getLogger(__name__)

ACCEPTED_ENCODINGS = ("application/json", "text/json", "zenoh/bytes", "zenoh/string", "text/plain")


class Daemon:
    """One vessel's SLAM service: `run(stop)` recovers and serves; `stop.set()` ends it cleanly."""

    def __init__(self, config: ServiceConfig, data_dir: Path | None = None) -> None:
        self.config = config
        self.prefix = config.daemon.prefix.rstrip("/")
        # ROS 2 topics (zenoh-bridge-ros2dds or rmw_zenoh keys): key -> input kind
        self._ros_topics = ros2.topic_keys(config)
        self._ros_frames = config.ros2.frames
        self.data_dir = Path(data_dir or config.daemon.data_dir)
        self.live = LiveMap(config)
        self.entries = EntryCache()  # static landmarks' entries, made again when they change
        self.estimator = EstimatorProcess(config, self.data_dir)
        queues = config.daemon.queues
        self.inputs = InputQueue(queues.inputs, queues.input_bytes)
        self.queries: queue.Queue[tuple[str, zenoh.Query, float]] = queue.Queue(
            maxsize=config.daemon.queues.queries
        )
        # Twice the reorder lag: a duplicate any older is refused as too old.
        self._recent = RecentMessages(2 * config.estimator.lag)
        self.dropped: Counter = Counter()
        self.counts: Counter = Counter()
        self.max_depth = 0
        self._published = PublishedLandmarks(self.entries)  # what slam/map/changes told
        self._changes_version = -1
        # Recent latencies (ms): callback -> input buffered; query wait and service in the
        # worker; an estimator snapshot applied to the live map.
        self.latencies: dict[str, deque] = {
            name: deque(maxlen=2000)
            for name in ("intake", "query_wait", "query_service", "snapshot_apply")
        }
        self.recovered = 0
        self.replayed = 0  # of the recovered, those replayed after the checkpoint it started from
        self._consumed = 0  # inputs the estimator process has taken in
        self._estimator_ms: dict[str, dict] = {
            "update": percentiles([]),
            "snapshot": percentiles([]),
        }
        self._waiting: dict[int, tuple[zenoh.Query, str, float, float]] = {}
        self._graph_request: int | None = None  # the graph asked for the markers and the view
        self._graph_version = -1
        self._reported_drops: Counter = Counter()
        self._writer: RecordingWriter | None = None
        self._progress_at = time.monotonic()  # the estimator process's last word
        self._degraded: str | None = None  # why the estimator is being restarted
        self._session: zenoh.Session | None = None
        self._live_view: str | None = None  # the Foxglove view's URL, when it runs
        self._built: tuple[tuple | None, dict] = (None, {})  # (map version, built from it)

    # ---------------------------------------------------------------- recovery and recording

    def recover(self) -> int:
        """Start the estimator process, which replays every recorded segment, and resume from
        where it stands; returns the messages replayed."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.estimator.start()
        while True:
            for event in self.estimator.events(timeout=0.5):
                if isinstance(event, Recovered):
                    self.recovered, self.replayed = event.messages, event.replayed
                    self._progress_at = time.monotonic()
                    self.live.resume(event.snapshot, event.pending)
                    log.info(
                        "recovered %d messages, %d keyframes from %s",
                        self.recovered,
                        self.live.num_keyframes,
                        self.data_dir,
                    )
                    self._open_segment()
                    return self.recovered
                self._on_estimator_event(event)
            if not self.estimator.alive():
                raise DaemonError("the estimator process ended during recovery")

    def _open_segment(self) -> None:
        segments = segment_paths(self.data_dir)
        path = segments[-1] if segments else self.data_dir / "recording-000001.jsonl"
        if path.exists() and path.stat().st_size >= self.config.daemon.rotate_bytes:
            index = int(path.stem.split("-")[1]) + 1
            path = self.data_dir / f"recording-{index:06d}.jsonl"
        if self._writer is not None:
            self._writer.close()
        self._writer = RecordingWriter(path, self.config.vessel.name, self.config.daemon.fsync)

    def _record(self, message: Message, received: float, encoded: str) -> None:
        self._writer.write(message, received, encoded)
        if self._writer.size >= self.config.daemon.rotate_bytes:
            self._open_segment()

    # ---------------------------------------------------------------- callbacks: enqueue only

    def _on_sample(self, sample: zenoh.Sample) -> None:
        item = Input(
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
            try:
                self.recover()
            except BaseException:
                self.estimator.join(timeout=1.0)
                raise
            # indirect=False: run the (enqueue-only) callback on Zenoh's own receive thread.
            # The default hands each subscriber its own Python thread, which reorders samples
            # of different keys that arrived in order on the same link.
            on_sample = zenoh.handlers.Callback(self._on_sample, indirect=False)
            # Every key under the kinds' roots, known or not: a message on an unknown key is
            # diagnosed, not unheard.
            roots = sorted({kind.key.split("/")[0] for kind in KINDS})
            subscribers = [
                session.declare_subscriber(f"{self.prefix}/{root}/**", on_sample) for root in roots
            ]
            subscribers += [session.declare_subscriber(key, on_sample) for key in self._ros_topics]
            queryables = [
                session.declare_queryable(f"{key}/{kind}", self._on_query(kind))
                for kind in ("pose", "map", "obstacles", "graph", "status")
            ]
            self._pose_pub = session.declare_publisher(
                f"{key}/pose", encoding=json_encoding("asv.pose/1")
            )
            self._outlets = Outlets(session, self.config, self.data_dir)
            self._live_view = self._outlets.view_url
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
                token.undeclare()
                for subscriber in subscribers:
                    subscriber.undeclare()
                self._drain()
                for queryable in queryables:
                    queryable.undeclare()
                self._publish_status()
                self._outlets.close()
                self._writer.close()
                log.info("stopped: %s", strict_json.dumps(self.status()["daemon"]))

    def _loop(self, stop: threading.Event) -> None:
        pose_period = 1.0 / self.config.daemon.pose_rate
        status_period = 1.0 / self.config.daemon.status_rate
        changes_period = 1.0 / self.config.daemon.map_changes_rate
        next_pose = next_status = next_changes = time.monotonic()
        while not stop.is_set():
            # Priorities: queries, then intake (decode, record, admit, forward: what makes a new
            # detection visible), then the estimator's results.
            self._answer_queries()
            if not self._take_input() and not self._take_results():
                with contextlib.suppress(queue.Empty):
                    self._handle(self.inputs.get(timeout=0.002))
            self._report_drops()
            now = time.monotonic()
            if now >= next_pose:
                self._publish_pose()
                next_pose = now + pose_period
            if now >= next_status:
                self._check_estimator()
                self._publish_status()
                next_status = now + status_period
            if now >= next_changes:
                # Each at most `map_changes_rate` times a second, when the map has changed.
                published = self._publish_landmark_changes()
                asked = self._ask_for_graph()
                next_changes = now + changes_period if published or asked else now

    def _check_estimator(self) -> None:
        """The watchdog: an estimator process that ended, or that has made no progress for
        `watchdog_timeout` with inputs waiting, is restarted from the recording."""
        if not self.estimator.alive():
            self._restart_estimator("the estimator process ended")
            return
        backlog = self.estimator.forwarded - self._consumed
        silent = time.monotonic() - self._progress_at
        # A restarted process replays the whole recording before its first word: it has ten
        # times as long (on a loaded machine the replay took longer than the watchdog's time).
        limit = self.config.daemon.watchdog_timeout * (10 if self._degraded else 1)
        if backlog > 0 and silent > limit:
            self._restart_estimator(f"no progress for {silent:.1f} s, {backlog} inputs waiting")

    def _restart_estimator(self, reason: str) -> None:
        """Meanwhile queries answer from the last results (`stale` in status), inputs are
        recorded and queued for the new process, which first recovers all recorded before."""
        log.error("estimator restarted: %s", reason)
        self.counts["estimator_restarts"] += 1
        self._degraded = reason
        self._diagnose(f"{self.prefix}/slam/estimator", time.time(), "estimator_restarted", reason)
        self.estimator.abandon()
        for query, *_ in self._waiting.values():
            query.reply_err("the estimator restarted; ask again")
            query.drop()
        self._waiting.clear()
        self._graph_request = None
        recorded = self.recovered + self.counts["accepted"]
        self.estimator = EstimatorProcess(self.config, self.data_dir, limit=recorded)
        self.estimator.start()
        self._consumed, self._progress_at = 0, time.monotonic()

    def _take_input(self) -> bool:
        try:
            item = self.inputs.get_nowait()
        except queue.Empty:
            return False
        self._handle(item)
        return True

    def _take_results(self) -> bool:
        events = self.estimator.events()
        for event in events:
            self._on_estimator_event(event)
        return bool(events)

    def _on_estimator_event(self, event: FromEstimator) -> None:
        self._progress_at = time.monotonic()
        match event:
            case Recovered(messages, snapshot, _, replayed):  # a restarted estimator process
                log.warning(
                    "estimator process back: %d messages recovered, %d replayed", messages, replayed
                )
                self.replayed = replayed
                self._degraded = None
                self.live.update(snapshot)
            case Results(snapshot, consumed, timings_ms):
                self._consumed, self._estimator_ms = consumed, timings_ms
                started = time.perf_counter()
                self.live.update(snapshot)
                self.latencies["snapshot_apply"].append((time.perf_counter() - started) * 1e3)
            case Refusals(decisions):
                for decision in decisions:
                    self._diagnose(
                        self._input_key(decision),
                        time.time(),
                        decision.reason,
                        decision.detail,
                        decision.extra.get("field"),
                        capture_stamp=decision.stamp,
                    )
            case Reply(request, payload) if request == self._graph_request:
                self._graph_request = None
                self._outlets.put_graph(json.loads(payload))
                self._show_map()
            case Reply(request, payload):
                query, schema, enqueued, started = self._waiting.pop(request)
                query.reply(query.key_expr, payload, encoding=json_encoding(schema))
                query.drop()
                self._note_query(enqueued, started)
            case Stopped(consumed):
                self._consumed = consumed
            case Failed(error):
                self._restart_estimator(f"the estimator failed: {error}")

    def _drain(self) -> None:
        """Shutdown: everything already queued is still recorded and applied."""
        while self._take_input():
            pass
        if not self.estimator.alive():
            return
        self.estimator.stop()
        deadline = time.monotonic() + 60.0
        stopped = False
        while not stopped and time.monotonic() < deadline and self.estimator.alive():
            for event in self.estimator.events(timeout=0.5):
                self._on_estimator_event(event)
                stopped |= isinstance(event, Stopped)
        self.estimator.join(timeout=5.0)

    def _handle(self, item: Input) -> None:
        self.max_depth = max(self.max_depth, self.inputs.qsize() + 1)
        self.counts["received"] += 1
        try:
            if item.key in self._ros_topics:
                messages = ros2.decode(item.payload, self._ros_topics[item.key], self._ros_frames)
            else:
                messages = [self._decode(item)]
        except SchemaError as error:
            self._diagnose(item.key, item.received, "invalid_message", str(error), error.field)
            return
        for message in messages:
            self._take(item, message)

    def _take(self, item: Input, message: Message) -> None:
        """One decoded input message: deduplicated, recorded, admitted, sent on."""
        encoded, stamp = encode(message), capture_stamp(message)  # once: dedup and recording
        if self._recent.seen_before(item.key, encoded, stamp):
            detail = f"the same {message.schema_} message at {stamp:.6f} came before"
            self._diagnose(item.key, item.received, DUPLICATE, detail, capture_stamp=stamp)
            return
        self._record(message, item.received, encoded)
        measurements = to_measurements(message)
        decisions = [self.live.admit(m, item.received) for m in measurements]
        self.estimator.send(measurements, item.received)
        if isinstance(message, FeatureArrayMsg) and decisions[0].accepted:
            self._publish_live(message)
        self.latencies["intake"].append((time.time() - item.received) * 1e3)
        self.counts["accepted"] += 1

    def _decode(self, item: Input) -> Message:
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
        log.warning(
            "refused %s: %s %s",
            key,
            reason,
            detail,
            extra={"key": key, "reason": reason, "field": field, "capture_stamp": capture_stamp},
        )
        diagnostic = DiagnosticMsg(
            stamp=stamp,
            key=key,
            reason=reason,
            field=field,
            detail=detail[:500],
            capture_stamp=capture_stamp,
        )
        self._diag_pub.put(encode(diagnostic))
        self._outlets.put_diagnostic(diagnostic)

    def _input_key(self, decision: Decision) -> str:
        """The key the refused measurement came in on (the estimator's own, for a failure that
        was no one input's)."""
        return f"{self.prefix}/{decision.key or 'slam/estimator'}"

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
                    f"({self.inputs.maxsize} messages, {self.inputs.max_bytes} bytes); "
                    f"{count} in all",
                )
                self._reported_drops[key] = count

    def _publish_pose(self) -> None:
        estimate = self.live.predict(self.live.newest_stamp)
        if estimate is None:
            return
        try:
            message = pose_message(self.live, estimate)
        except ValueError as error:  # pydantic's: a non-finite pose is never published
            key = f"{self.prefix}/slam/estimator"
            self._diagnose(key, time.time(), "non_finite_estimate", str(error).splitlines()[0])
            return
        self._pose_pub.put(encode(message))
        self._outlets.put_pose(message)

    def _publish_live(self, message: FeatureArrayMsg) -> None:
        """A new detection frame, placed on arrival: pushed at once, for an autopilot that
        cannot wait the reorder lag (or poll for it)."""
        frame = [
            live
            for live in self.live.live_detections()
            if live.detector == message.detector and live.stamp == message.stamp
        ]
        if frame:
            self._put_changes(message.stamp, live=live_entries(self.live, frame))

    def _publish_landmark_changes(self) -> bool:
        """Landmarks new, changed or removed since the last change message
        (`views.PublishedLandmarks`); returns whether there was a new map to compare."""
        if self.live.updates == self._changes_version:
            return False
        self._changes_version = self.live.updates
        changed, removed = self._published.changes(self.live, self.live.take_changed())
        if changed or removed:
            self._put_changes(self.live.newest_stamp, landmarks=changed, removed=removed)
        self._show_map(list(self._published.entries.values()) if self._outlets.shows_map else None)
        return True

    def _show_map(self, landmarks: list[dict] | None = None) -> None:
        """The live view's scene, when it runs: the map's entries now (`landmarks`, if made
        already) and its live detections."""
        if self._outlets.shows_map:
            if landmarks is None:
                landmarks = landmark_entries(self.live, cache=self.entries)
            self._outlets.put_map(self.live.newest_stamp, landmarks, live_entries(self.live))

    def _ask_for_graph(self) -> bool:
        """The topological map for the ROS 2 markers comes from the estimator process (the graph
        is only there): one request at a time, each for a newer map than the last; returns
        whether one was sent."""
        wanted = self._outlets.wants_graph and self._graph_request is None
        if not wanted or self._graph_version == self.live.updates:
            return False
        self._graph_version = self.live.updates
        self._graph_request = self.estimator.request("graph")
        return True

    def _put_changes(self, stamp: float, landmarks=(), removed=(), live=()) -> None:
        self._changes_pub.put(
            strict_json.dumps(
                {
                    "schema": "asv.map_changes/1",
                    "stamp": stamp,
                    "frame_id": "map",
                    "keyframes": self.live.num_keyframes,
                    "landmarks": list(landmarks),
                    "removed": list(removed),
                    "live_detections": list(live),
                }
            )
        )

    def _publish_status(self) -> None:
        status = self.status()
        self._status_pub.put(strict_json.dumps(status))
        self._outlets.put_status(status)

    def status(self) -> dict:
        backlog = self.estimator.forwarded - self._consumed
        estimator = self.live.status()
        # Caught up: the estimator has taken in everything forwarded and processed all it can.
        estimator["caught_up"] = (
            bool(estimator.get("caught_up")) and backlog == 0 and self._degraded is None
        )
        # Stale: the results served are older than the watchdog allows, or being rebuilt.
        age = time.monotonic() - self._progress_at
        estimator["stale"] = self._degraded is not None or (
            backlog > 0 and age > self.config.daemon.watchdog_timeout
        )
        estimator["results_age_s"] = age
        return {
            "schema": "asv.status/1",
            "stamp": time.time(),
            "estimator": estimator,
            "daemon": {
                "degraded": self._degraded,
                "queue_depth": self.inputs.qsize(),
                "queue_capacity": self.inputs.maxsize,
                "queue_bytes": self.inputs.bytes,
                "queue_max_depth": self.max_depth,
                "estimator_backlog": backlog,
                "dropped": dict(self.dropped),
                "counts": dict(self.counts),
                "recovered_messages": self.recovered,
                "replayed_messages": self.replayed,
                **{f"{name}_ms": values for name, values in self._estimator_ms.items()},
                **{f"{name}_ms": percentiles(values) for name, values in self.latencies.items()},
                "recording": str(self._writer.path) if self._writer else None,
                "live_view": self._live_view,
            },
        }

    def _per_map_version(self, name: str, build: Callable[[], Any]) -> Any:
        """What queries build from the map (its JSON reply, the obstacles' index), built once
        per map version: an autopilot polling an unchanged map gets what it got before."""
        version = self.live.map_version()
        if self._built[0] != version:
            self._built = (version, {})
        built = self._built[1]
        if name not in built:
            built[name] = build()
        return built[name]

    def _answer_queries(self) -> None:
        while True:
            try:
                kind, query, enqueued = self.queries.get_nowait()
            except queue.Empty:
                return
            started = time.monotonic()
            forwarded = False
            try:
                forwarded = self._answer(kind, query, enqueued, started)
            finally:
                if not forwarded:
                    query.drop()
            if not forwarded:
                self._note_query(enqueued, started)

    def _note_query(self, enqueued: float, started: float) -> None:
        """A query answered now: its wait in the worker and its service time (ms)."""
        self.latencies["query_wait"].append((started - enqueued) * 1e3)
        self.latencies["query_service"].append((time.monotonic() - started) * 1e3)

    def _answer(self, kind: str, query: zenoh.Query, enqueued: float, started: float) -> bool:
        """Reply from the latest results, or hand the query to the estimator process (the
        trajectory and the graph are only there); returns whether it was handed on."""
        parameters = query.parameters
        if kind == "pose":
            estimate = self.live.predict(self.live.newest_stamp)
            if estimate is None:
                query.reply_err("not initialized")
                return False
            payload, schema = encode(pose_message(self.live, estimate)), "asv.pose/1"
        elif kind == "map":
            wanted = {
                f"include_{name}": parameters.get(name) in ("true", "1", "yes")
                for name in ("trajectory", "graph")
            }
            if any(wanted.values()):
                self._waiting[self.estimator.request("map", wanted)] = (
                    query,
                    "asv.map/1",
                    enqueued,
                    started,
                )
                return True
            payload = self._per_map_version(
                "map", lambda: strict_json.dumps(map_snapshot(self.live, cache=self.entries))
            )
            schema = "asv.map/1"
        elif kind == "obstacles":
            selection = {name: parameters.get(name) for name in ("radius", "class")}
            selection = {name: value for name, value in selection.items() if value}
            index = self._per_map_version(
                "obstacles", lambda: EntryIndex(obstacle_entries(self.live, cache=self.entries))
            )
            reply = obstacles(self.live, selection, index=index)
            payload, schema = strict_json.dumps(reply), "asv.obstacles/1"
        elif kind == "graph":
            self._waiting[self.estimator.request("graph")] = (
                query,
                "asv.graph/1",
                enqueued,
                started,
            )
            return True
        else:
            payload, schema = strict_json.dumps(self.status()), "asv.status/1"
        query.reply(query.key_expr, payload, encoding=json_encoding(schema))
        return False
