"""Real daemon processes on 127.0.0.1 for end-to-end tests and benchmarks: free ports (retried
when another process takes one first), readiness from the liveliness token, conditions polled
with a deadline (never a fixed sleep)."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from transport.service.client import DaemonUnavailable, SlamClient
from transport.service.session import free_port

PREFIX = "asv/nautilus"


def run_cli(*args: str, timeout: float = 120) -> str:
    """`slam ARGS...` as its own process; its stdout (a failure raises)."""
    return subprocess.run(
        [sys.executable, "-m", "transport.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=True,
    ).stdout


def wait_until(predicate, timeout: float = 30.0, what: str = "condition", every: float = 0.02):
    """`predicate()` once it is true, asked `every` s until `timeout` s have passed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(every)  # polling interval of a condition with a deadline
    raise TimeoutError(f"{what} not reached within {timeout} s")


class DaemonProcess:
    """`slam run` in a subprocess, with a client connected to it. `cpus`: pin it (and its
    estimator process) to these cores, as `taskset -c` takes them (benchmarks); `cwd`: run the
    code of that checkout (a benchmark's baseline revision)."""

    def __init__(
        self,
        data_dir: Path,
        config: str = "nautilus",
        port: int | None = None,
        client_settings: dict | None = None,
        log_format: str = "text",
        cpus: str | None = None,
        ready_timeout: float = 30.0,
        cwd: Path | None = None,
    ) -> None:
        self.cwd = cwd
        self.fixed_port = port
        self.port = port or free_port()
        self.log_format = log_format
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.data_dir = data_dir
        self.config = config
        self.client_settings = client_settings
        self.cpus = cpus
        self.ready_timeout = ready_timeout
        self.process: subprocess.Popen | None = None
        self.client: SlamClient | None = None
        self.log_path = data_dir.parent / f"daemon-{data_dir.name}.log"

    def start(self, endpoint: str | None = None, attempts: int = 3) -> DaemonProcess:
        """Start and wait until alive; on a free port taken meanwhile, again on another."""
        for attempt in range(attempts):
            if endpoint is None and attempt and self.fixed_port is None:
                self.port = free_port()
                self.endpoint = f"tcp/127.0.0.1:{self.port}"
            self._spawn(endpoint or self.endpoint)
            try:
                self._connect()
                return self
            except _ExitedEarly:
                if attempt == attempts - 1:
                    raise
        return self

    def _spawn(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.log = open(self.log_path, "ab")  # noqa: SIM115
        pinned = ["taskset", "-c", self.cpus] if self.cpus else []
        self.process = subprocess.Popen(
            [
                *pinned,
                sys.executable,
                "-m",
                "transport.cli",
                "--log-format",
                self.log_format,
                "run",
                "--config",
                self.config,
                "--data-dir",
                str(self.data_dir),
                "--listen",
                self.endpoint,
            ],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            cwd=self.cwd,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def _connect(self) -> None:
        try:
            self.client = SlamClient([self.endpoint], PREFIX, self.client_settings)
            wait_until(
                lambda: self.process.poll() is not None or self._alive(),
                self.ready_timeout,
                "daemon alive",
            )
        except BaseException:
            # A daemon that never came up must not outlive the test, nor its estimator process
            # (orphaned, it went on replaying the recording on the benchmark's core).
            for pid in reversed(self.processes()):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            self.process.wait()
            raise
        if self.process.poll() is not None:
            self.client.close()
            self.log.close()
            raise _ExitedEarly(f"daemon exited with {self.process.returncode}")

    def _alive(self) -> bool:
        try:
            self.client.wait_alive(timeout=0.5)
        except DaemonUnavailable:
            return False
        return True

    def processes(self) -> list[int]:
        """The daemon and every process it started (the estimator, multiprocessing's tracker)."""
        family, index = [self.process.pid], 0
        while index < len(family):
            family += _children_of(family[index])
            index += 1
        return family

    def children(self) -> list[int]:
        """The processes the daemon started (its estimator, multiprocessing's tracker)."""
        return _children_of(self.process.pid)

    def estimator_pid(self, timeout: float = 60.0) -> int:
        """The estimator process, waited for: the watchdog may be between two of them (a loaded
        machine can starve a 3 s watchdog) or the new one may not yet have exec'd."""
        found: list[int] = []

        def present() -> bool:
            found[:] = [pid for pid in self.children() if _is_spawned_child(pid)]
            return bool(found)

        wait_until(present, timeout, "an estimator process")
        return found[0]

    def received(self) -> int:
        return self.client.received()

    def wait_received(self, count: int, timeout: float = 60.0) -> None:
        """`count` inputs received and everything the reorder lag released processed."""
        self.client.wait_caught_up(count, timeout)

    def kill(self, signum: int = signal.SIGKILL) -> int:
        self.process.send_signal(signum)
        code = self.process.wait(timeout=30)
        self.client.close()
        self.log.close()
        return code

    def stop(self) -> None:
        """SIGTERM: the daemon drains what it received, then exits."""
        if self.process is not None and self.process.poll() is None:
            self.kill(signal.SIGTERM)

    def __enter__(self) -> DaemonProcess:
        # `DaemonProcess(...).start()` in a with statement is started already: a second start
        # would spawn another daemon on the same port and orphan the first.
        if self.process is not None and self.process.poll() is None:
            return self
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


PROBE = f"{PREFIX}/sensors/probe"


def listen_diagnostics(daemon: DaemonProcess, publisher: SlamClient):
    """(diagnostics list, subscription): subscribed, and known to the daemon, since a probe's
    diagnostic came back (the probes themselves cleared)."""
    diagnostics: list[dict] = []
    subscription = daemon.client.subscribe_diagnostics(diagnostics.append)

    def answered() -> bool:
        publisher.session.put(PROBE, b"probe")
        return any(d["key"] == PROBE for d in diagnostics)

    wait_until(answered, 20, "diagnostics subscription")
    diagnostics.clear()
    return diagnostics, subscription


class _ExitedEarly(RuntimeError):
    """The daemon process ended before it came up (e.g. its port was taken)."""


def _children_of(pid: int) -> list[int]:
    tasks = Path(f"/proc/{pid}/task").glob("*/children")
    return [int(child) for task in tasks for child in _read_or_empty(task).split()]


def _read_or_empty(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:  # the process or thread ended between the listing and the read
        return ""


def _is_spawned_child(pid: int) -> bool:
    return "spawn_main" in _read_or_empty(Path(f"/proc/{pid}/cmdline"))


def process_running(pid: int) -> bool:
    """Whether process `pid` is alive (a zombie is not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"
