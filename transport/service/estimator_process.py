"""The estimator in its own process, beside the daemon's Zenoh-facing one.

gtsam holds Python's GIL through every iSAM2 update (a spinning thread got about 2% of its
normal count during a 0.76 s optimize), so in one process a detection or query that arrives
during an update waits for it. Here the estimator owns a process: it recovers from the
recording, takes the admitted measurements in arrival order, processes them in capture order
exactly as `slam replay` does, and sends back after its updates an `EstimatorSnapshot` (at most
`daemon.snapshot_rate` a second), every refusal, and the answers to the queries only it can give
(the trajectory and the graph).

What the two processes say to each other: `transport.service.messages`.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import queue
import signal
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from slam.estimator import Estimator
from slam.live import MapSender, snapshot_of
from slam.validation import POISON
from transport.service.checkpoint import checkpoint_paths, load_checkpoint, write_checkpoint
from transport.service.config import ServiceConfig
from transport.service.logs import JsonFormatter, configure_logging
from transport.service.messages import (
    Failed,
    FromEstimator,
    Inputs,
    Query,
    Recovered,
    Refusals,
    Reply,
    Results,
    Stop,
    Stopped,
)
from transport.service.quarantine import Quarantine
from transport.service.views import graph, map_snapshot
from transport.wire import strict_json
from transport.wire.recording import read_messages, recorded_lines

log = logging.getLogger(__name__)

SEGMENT_GLOB = "recording-*.jsonl"
TAKE_BATCH = 200  # inputs moved into the estimator between two chances to report


def segment_paths(data_dir: Path) -> list[Path]:
    return sorted(data_dir.glob(SEGMENT_GLOB))


def recover(
    estimator: Estimator,
    data_dir: Path,
    quarantine: Quarantine,
    limit: int | None = None,
    start: int = 0,
) -> int:
    """Replay the recorded segments in order into `estimator`, from message `start` (those
    before it are already in, from a checkpoint) to `limit` (or the end), skipping what is
    quarantined; returns where it stopped (messages from the first)."""
    position = 0
    for segment in segment_paths(data_dir):
        if position < start:  # in the checkpoint, wholly or in part: counted, not decoded
            lines = recorded_lines(segment)
            if position + lines <= start:
                position += lines
                continue
        skip = max(0, start - position)
        position += skip
        for received, message in read_messages(segment, skip=skip):
            if limit is not None and position >= limit:
                return position
            quarantine.feed(estimator, received, message)
            position += 1
    return position


def recorded(data_dir: Path) -> int:
    """The messages recorded in the data folder (whole lines)."""
    return sum(recorded_lines(segment) for segment in segment_paths(data_dir))


def percentiles(values) -> dict:
    """p50, p99 and max of `values` (None when there are none), as status reports them."""
    if not values:
        return {"p50": None, "p99": None, "max": None}
    p50, p99, top = np.percentile(list(values), [50, 99, 100])
    return {"p50": float(p50), "p99": float(p99), "max": float(top)}


def _timings_ms(estimator: Estimator, snapshots_ms: deque) -> dict[str, dict]:
    """Percentiles of the newest 1,000 iSAM2 updates and of the snapshots taken recently."""
    updates = itertools.islice(reversed(estimator.timings), 1000)
    return {
        "update": percentiles([t.update_seconds * 1e3 for t in updates]),
        "snapshot": percentiles(snapshots_ms),
    }


class _Worker:
    """The estimator side: one loop, one estimator."""

    def __init__(self, config: ServiceConfig, inbox, outbox, parent: int) -> None:
        self.config = config
        self.estimator = Estimator(config)
        self.inbox, self.outbox, self.parent = inbox, outbox, parent
        self.consumed = 0
        self.reported = 0  # decisions already sent
        self.period = 1.0 / config.daemon.snapshot_rate
        self.sent: tuple = ()  # (map_version, processed_until, consumed) of the last snapshot
        self.sent_at = float("-inf")
        self.snapshots_ms: deque = deque(maxlen=1000)  # what taking a snapshot costs, recently
        self.timings_ms = _timings_ms(self.estimator, self.snapshots_ms)
        self.timed_at = float("-inf")
        self.map_sent: tuple = ()  # map_version of the last snapshot with the map
        self.sender = MapSender()  # the map goes as changes to what the daemon holds
        self.checkpointed = (time.monotonic(), 0)  # (when, messages taken) of the last checkpoint

    def start(self, data_dir: Path, limit: int | None) -> None:
        self.data_dir = data_dir
        self.quarantine = Quarantine(data_dir)
        start = self._restore(data_dir, limit)
        self.recovered = recover(self.estimator, data_dir, self.quarantine, limit, start)
        if self.recovered > start:  # so that the next restart need not replay it again
            self._checkpoint()
        self.reported = self.estimator.ledger.decided
        log.info(
            "recovered %d messages (%d from a checkpoint; %d quarantined measurements skipped), "
            "%d keyframes",
            self.recovered,
            start,
            len(self.quarantine),
            self.estimator.num_keyframes,
        )
        snapshot = snapshot_of(self.estimator, self.sender)
        self.map_sent = self.estimator.map_version
        replayed = self.recovered - start
        self.outbox.put(Recovered(self.recovered, snapshot, self.estimator.pending(), replayed))
        self._mark_sent()

    def _restore(self, data_dir: Path, limit: int | None) -> int:
        """The newest usable checkpoint as the estimator; returns the messages it had taken."""
        if not checkpoint_paths(data_dir):  # nothing to restore: the recording is not read twice
            return 0
        available = recorded(data_dir) if limit is None else min(limit, recorded(data_dir))
        checkpoint = load_checkpoint(data_dir, self.config, available)
        if checkpoint is None:
            return 0
        self.estimator = checkpoint.estimator
        log.info("restored %s: %d messages taken", checkpoint.path.name, checkpoint.taken)
        return checkpoint.taken

    def _checkpoint(self) -> None:
        taken = self.recovered + self.consumed
        self.checkpointed = (time.monotonic(), taken)
        try:
            write_checkpoint(
                self.data_dir, self.estimator, taken, self.config.daemon.checkpoints_kept
            )
        except OSError as error:  # a full disk: recovery replays more, nothing else is lost
            log.error("checkpoint at %d messages not written: %s", taken, error)

    def _checkpoint_due(self) -> bool:
        interval = self.config.daemon.checkpoint_interval
        at, taken = self.checkpointed
        return (
            interval is not None
            and time.monotonic() - at >= interval
            and self.recovered + self.consumed > taken
        )

    def loop(self) -> None:
        while os.getppid() == self.parent:  # a killed daemon takes its estimator with it
            busy = self._take(block=False)
            if busy is None:
                return
            processed = self.estimator.process_ready(limit=1)
            self._report()
            if self._checkpoint_due():
                self._checkpoint()
            if not busy and not processed and self._take(block=True) is None:
                return
        log.warning("daemon process gone; estimator stops")

    def _take(self, block: bool) -> bool | None:
        """Move what the inbox holds into the estimator, a bounded batch at a time (results go
        out between batches, so a burst of inputs is no silence), or wait a little for it when
        idle. Returns whether anything came, or None on stop."""
        came = False
        for _ in range(TAKE_BATCH):
            try:
                item = self.inbox.get(timeout=self._wait()) if block else self.inbox.get_nowait()
            except queue.Empty:
                return came
            block = False
            match item:
                case Inputs(measurements, received):
                    for measurement in measurements:
                        self.estimator.queue(measurement, received_at=received)
                    self.consumed += 1
                case Query(request, kind, parameters):
                    self._answer(request, kind, parameters)
                case Stop():
                    self._stop()
                    return None
            came = True
        return came

    def _wait(self) -> float:
        # Idle: wake for the snapshot still owed, else now and then to notice a dead parent.
        if self._changed():
            return max(0.0, self.sent_at + self.period - time.monotonic())
        return 0.2

    def _changed(self) -> bool:
        return self._version() != self.sent

    def _version(self) -> tuple:
        return (self.estimator.map_version, self.estimator.processed_until, self.consumed)

    def _report(self) -> None:
        ledger = self.estimator.ledger
        if ledger.decided > self.reported:
            refused = [d for d in ledger.since(self.reported) if not d.accepted]
            self.reported = ledger.decided
            if refused:
                self.outbox.put(Refusals(refused))
            poison = [d for d in refused if d.reason == POISON]
            if poison:
                self._quarantine(poison)
        if self._changed() and time.monotonic() >= self.sent_at + self.period:
            self._send_snapshot()

    def _quarantine(self, poison: list) -> None:
        """Quarantine what broke the estimator and roll back for real: a new estimator from
        the recording without it, in the state every restart and replay will reach."""
        for decision in poison:
            self.quarantine.add(decision)
        self.estimator = Estimator(self.config)
        taken = self.recovered + self.consumed
        recover(self.estimator, self.data_dir, self.quarantine, limit=taken)
        self.reported = self.estimator.ledger.decided
        self.map_sent = ()
        self.sender = MapSender()  # a new estimator: its landmark ids are its own

    def _send_snapshot(self) -> None:
        version = self.estimator.map_version
        started = time.perf_counter()
        snapshot = snapshot_of(self.estimator, self.sender, with_map=version != self.map_sent)
        self.snapshots_ms.append((time.perf_counter() - started) * 1e3)
        self.map_sent = version
        if time.monotonic() - self.timed_at >= 1.0:
            self.timings_ms = _timings_ms(self.estimator, self.snapshots_ms)
            self.timed_at = time.monotonic()
        self.outbox.put(Results(snapshot, self.consumed, self.timings_ms))
        self._mark_sent()

    def _mark_sent(self) -> None:
        self.sent = self._version()
        self.sent_at = time.monotonic()

    def _answer(self, request: int, kind: str, parameters: dict) -> None:
        if kind == "graph":
            payload = graph(self.estimator)
        else:
            payload = map_snapshot(self.estimator, **parameters)
        self.outbox.put(Reply(request, strict_json.dumps(payload)))

    def _stop(self) -> None:
        """Everything received is applied before the estimator stops (not flushed: the reorder
        lag still holds what a restart would hold too, after replaying the recording)."""
        while self.estimator.process_ready(limit=1):
            pass
        self._report()
        self._send_snapshot()
        self.outbox.put(Stopped(self.consumed))


def _main(
    config: ServiceConfig,
    data_dir: Path,
    limit: int | None,
    inbox,
    outbox,
    parent: int,
    level: int,
    json_lines: bool,
) -> None:
    # Ctrl-C and `systemctl stop` signal the whole group: the daemon stops this process itself,
    # once everything it received is forwarded.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    os.nice(config.daemon.estimator_nice)
    configure_logging(level, json_lines)
    try:
        worker = _Worker(config, inbox, outbox, parent)
        worker.start(data_dir, limit)
        worker.loop()
    except Exception as error:  # the daemon reports it and stops; a restart recovers
        log.exception("estimator failed")
        outbox.put(Failed(f"{type(error).__name__}: {error}"))


def _logs_json() -> bool:
    """Whether this process logs JSON lines (the estimator process then does too)."""
    return any(isinstance(h.formatter, JsonFormatter) for h in logging.getLogger().handlers)


class EstimatorProcess:
    """The daemon's handle on its estimator process, which recovers the first `limit` recorded
    messages (all, by default) before it takes new ones."""

    def __init__(self, config: ServiceConfig, data_dir: Path, limit: int | None = None) -> None:
        # spawn, not fork: the daemon has Zenoh's threads running when it starts this.
        context = multiprocessing.get_context("spawn")
        self.inbox = context.Queue()
        self.outbox = context.Queue()
        self.process = context.Process(
            target=_main,
            args=(
                config,
                data_dir,
                limit,
                self.inbox,
                self.outbox,
                os.getpid(),
                logging.getLogger().getEffectiveLevel(),
                _logs_json(),
            ),
            name="asv-slam-estimator",
            daemon=True,
        )
        self.forwarded = 0
        self._requests = 0
        # Filled by a relay thread: polling a multiprocessing queue costs a system call and a
        # selector each time, and the daemon's worker looks for results on every turn.
        self._events: queue.Queue[FromEstimator] = queue.Queue()
        self._relay = threading.Thread(
            target=self._relay_events, name="estimator-events", daemon=True
        )

    def start(self) -> None:
        self.process.start()
        self._relay.start()

    def _relay_events(self) -> None:
        while True:
            try:
                event = self.outbox.get(timeout=0.5)
            except queue.Empty:
                if not self.process.is_alive():
                    return
                continue
            self._events.put(event)
            if isinstance(event, Stopped | Failed):
                return

    def send(self, measurements: list, received: float) -> None:
        self.inbox.put(Inputs(measurements, received))
        self.forwarded += 1

    def request(self, kind: str, parameters: dict | None = None) -> int:
        self._requests += 1
        self.inbox.put(Query(self._requests, kind, parameters or {}))
        return self._requests

    def events(self, timeout: float | None = None) -> list[FromEstimator]:
        """What the estimator sent since the last call (waiting up to `timeout` for the first)."""
        events = []
        try:
            first = self._events.get(timeout=timeout) if timeout else self._events.get_nowait()
            events.append(first)
            while True:
                events.append(self._events.get_nowait())
        except queue.Empty:
            pass
        return events

    def stop(self) -> None:
        self.inbox.put(Stop())

    def alive(self) -> bool:
        return self.process.is_alive()

    def abandon(self) -> None:
        """Kill the process and let go of what was still queued for it (the recording has it):
        a queue's feeder thread would otherwise wait at exit for a reader that is gone."""
        self.process.kill()
        self.inbox.cancel_join_thread()
        self.join(timeout=5.0)
        self.inbox.close()

    def join(self, timeout: float) -> None:
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
        if self._relay.is_alive():
            self._relay.join(timeout=1.0)
