"""What the daemon shows beyond its own Zenoh keys: the ROS 2 outputs (`[ros2].outputs`) and the
Foxglove live view (`daemon.foxglove_port`, served; `daemon.view_mcap`, recorded in the data
folder), fed from one place in the daemon's worker."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from transport.ros2.outputs import RosPublishers
from transport.service.config import ServiceConfig
from transport.wire.schema import DiagnosticMsg, PoseMsg

log = logging.getLogger(__name__)


class Outlets:
    def __init__(self, session: zenoh.Session, config: ServiceConfig, data_dir: Path) -> None:
        self.ros = RosPublishers(session, config)
        self.view = None
        daemon = config.daemon
        if daemon.foxglove_port is not None or daemon.view_mcap:
            from transport.view.live_view import LiveView  # the SDK's server: only when asked

            name = f"asv-slam {daemon.prefix}"
            mcap = None
            if daemon.view_mcap:
                data_dir.mkdir(parents=True, exist_ok=True)
                mcap = data_dir / f"view-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.mcap"
            self.view = LiveView(daemon.foxglove_host, daemon.foxglove_port, name, mcap)
        self.graph: dict | None = None  # the newest topological map from the estimator
        self.drawer = Drawer()
        self.drawer.start()

    @property
    def shows_map(self) -> bool:
        """Whether the live view runs, and wants the map's entries as they change."""
        return self.view is not None

    @property
    def view_url(self) -> str | None:
        return None if self.view is None else self.view.url

    @property
    def wants_graph(self) -> bool:
        """Whether anything here draws the topological map (only the estimator process has
        it: the daemon asks for it)."""
        return self.ros.wants_markers or self.shows_map

    def put_pose(self, pose: PoseMsg) -> None:
        self.ros.put(pose)
        self._show("put_pose", pose)

    def put_graph(self, graph: dict) -> None:
        """A newer topological map: the markers drawn from it, and the view's path (with the
        next `put_map`)."""
        self.graph = graph
        if self.ros.wants_markers:
            self.drawer.post("markers", lambda: self.ros.put_markers(graph))

    def put_map(self, stamp: float, landmarks: list, live: list) -> None:
        """The live view's scene: the map's entries now, the newest graph's path (none before
        the first input: nothing to show, and no time to show it at)."""
        if self.shows_map and math.isfinite(stamp):
            graph = self.graph
            self.drawer.post(
                "scene", lambda: self._show("put_scene", stamp, graph, landmarks, live)
            )

    def put_diagnostic(self, diagnostic: DiagnosticMsg) -> None:
        self._show("put_diagnostic", diagnostic.model_dump())

    def put_status(self, status: dict) -> None:
        self._show("put_status", status)

    def close(self) -> None:
        self.drawer.close()
        self._show("close")

    def _show(self, method: str, *args) -> None:
        """A call on the live view. The view is for people watching; navigation must not stop
        for it: if it fails, it is logged and switched off, and the daemon goes on."""
        if self.view is None:
            return
        try:
            getattr(self.view, method)(*args)
        except Exception as error:  # the SDK's errors, or a bug in drawing
            log.error("the Foxglove live view failed (%s: %s); it is off", method, error)
            view, self.view = self.view, None
            with contextlib.suppress(Exception):
                view.close()


class Drawer(threading.Thread):
    """Draws what follows the map on a thread of its own, only the newest of each kind: a
    marker array or a scene of a large map takes tens of ms to build in Python, and the daemon's
    worker must not hold queries and intake for it (it gives the GIL back every few ms)."""

    def __init__(self) -> None:
        super().__init__(name="outlets-drawer", daemon=True)
        self._pending: dict[str, Callable[[], None]] = {}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = False

    def post(self, kind: str, job: Callable[[], None]) -> None:
        """`job` replaces any of its `kind` not drawn yet."""
        with self._lock:
            self._pending[kind] = job
        self._wake.set()

    def run(self) -> None:
        while True:
            self._wake.wait()
            with self._lock:
                jobs, self._pending = self._pending, {}
                self._wake.clear()
            for kind, job in jobs.items():
                try:
                    job()
                except Exception:  # a drawing bug must not end the thread
                    log.exception("drawing the %s failed", kind)
            if self._closing:
                return

    def close(self) -> None:
        """Draws what is pending, then ends."""
        self._closing = True
        self._wake.set()
        self.join(timeout=10)
