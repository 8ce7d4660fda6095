"""A small client for the daemon: wait for it, query it, subscribe to its pose, publish to it."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from slam.errors import SlamError
from transport.service.pacing import Pacer
from transport.service.session import client_config, json_encoding
from transport.wire import strict_json
from transport.wire.recording import read_messages
from transport.wire.schema import PoseMsg, encode, key_for


class DaemonUnavailable(SlamError):
    """No daemon answered under the prefix in time."""


class SlamClient:
    """`with SlamClient(["tcp/127.0.0.1:7447"], "asv/nautilus") as client: client.pose()`."""

    def __init__(self, connect: list[str], prefix: str, settings: dict | None = None) -> None:
        self.prefix = prefix.rstrip("/")
        self.session = zenoh.open(client_config(connect, settings))

    def __enter__(self) -> SlamClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.session.close()

    def wait_alive(self, timeout: float = 10.0, who: str = "slam") -> None:
        """Block until a liveliness token is visible: the daemon's (`slam/alive`, its readiness
        signal) or a front-end's (`who="frontends/<detector>"`, subscribed to its input)."""
        deadline = time.monotonic() + timeout
        key = f"{self.prefix}/{who}/alive"
        while time.monotonic() < deadline:
            replies = self.session.liveliness().get(key, timeout=min(1.0, timeout))
            if any(reply.ok is not None for reply in replies):
                return
        raise DaemonUnavailable(f"nothing alive at {key} after {timeout} s")

    def received(self) -> int:
        """Inputs the daemon has received (from every publisher, this one among them)."""
        return self.status()["daemon"]["counts"].get("received", 0)

    def wait_received(self, received: int, timeout: float) -> int:
        """Wait up to `timeout` s for the daemon to have received `received` inputs; returns
        how many it has."""
        deadline = time.monotonic() + timeout
        count = self.received()
        while count < received and time.monotonic() < deadline:
            time.sleep(0.02)  # polling a remote process: there is no event to wait on
            count = self.received()
        return count

    def wait_caught_up(self, received: int, timeout: float = 60.0) -> dict:
        """Block until the daemon has received `received` inputs and processed every one the
        reorder lag releases; returns that status."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            status = self.status()
            if (
                status["daemon"]["counts"].get("received", 0) >= received
                and status["estimator"]["caught_up"]
                and status["daemon"]["queue_depth"] == 0
            ):
                return status
            time.sleep(0.02)  # polling a remote process: there is no event to wait on
        raise DaemonUnavailable(f"daemon did not catch up on {received} inputs in {timeout} s")

    def query(self, what: str, parameters: str = "", timeout: float = 5.0) -> dict:
        selector = f"{self.prefix}/slam/{what}" + (f"?{parameters}" if parameters else "")
        for reply in self.session.get(selector, timeout=timeout):
            if reply.ok is not None:
                return strict_json.loads(reply.ok.payload.to_bytes())
            raise SlamError(f"{selector}: {reply.err.payload.to_string()}")
        raise DaemonUnavailable(f"no reply to {selector} within {timeout} s")

    def pose(self) -> PoseMsg:
        return PoseMsg.model_validate(self.query("pose"))

    def map(self, trajectory: bool = False, timeout: float = 5.0) -> dict:
        return self.query("map", "trajectory=true" if trajectory else "", timeout)

    def status(self) -> dict:
        return self.query("status")

    def subscribe_pose(self, callback: Callable[[PoseMsg], None]) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(PoseMsg.model_validate_json(sample.payload.to_bytes()))

        return self.session.declare_subscriber(f"{self.prefix}/slam/pose", on_sample)

    def subscribe_diagnostics(self, callback: Callable[[dict], None]) -> zenoh.Subscriber:
        return self._subscribe_json("slam/diagnostics", callback)

    def subscribe_map_changes(self, callback: Callable[[dict], None]) -> zenoh.Subscriber:
        """`asv.map_changes/1`: live detections as they arrive, landmark changes as they
        happen (docs/protocol.md)."""
        return self._subscribe_json("slam/map/changes", callback)

    def _subscribe_json(self, key: str, callback: Callable[[dict], None]) -> zenoh.Subscriber:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(strict_json.loads(sample.payload.to_bytes()))

        return self.session.declare_subscriber(f"{self.prefix}/{key}", on_sample)

    def input_publisher(self, key: str, schema: str) -> zenoh.Publisher:
        """A publisher for `<prefix>/<key>` (e.g. "sensors/gps"). BLOCK: a congested link slows
        the sender instead of dropping measurements."""
        return self.session.declare_publisher(
            f"{self.prefix}/{key}",
            encoding=json_encoding(schema),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )

    def publish_recording(
        self, recording: Path, speed: float = 1.0, start: int = 0, stop: int | None = None
    ) -> int:
        """Play messages [start, stop) of a recording into the daemon, paced by their receive
        times divided by `speed` (0: as fast as possible). Returns the messages sent."""
        publishers: dict[str, zenoh.Publisher] = {}
        sent = 0
        pacer = Pacer(speed)
        for index, (received, message) in enumerate(read_messages(recording)):
            if index < start:
                continue
            if stop is not None and index >= stop:
                break
            pacer.wait(received)
            key = key_for(message)
            if key not in publishers:
                publishers[key] = self.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))
            sent += 1
        return sent
