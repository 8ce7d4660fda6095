"""Real daemon processes on 127.0.0.1 for end-to-end tests: free ports, readiness from the
liveliness token, conditions polled with a deadline (never a fixed sleep)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from transport.client import SlamClient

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


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until(predicate, timeout: float = 30.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)  # polling interval of a condition with a deadline
    raise TimeoutError(f"{what} not reached within {timeout} s")


class DaemonProcess:
    """`slam run` in a subprocess, with a client connected to it."""

    def __init__(
        self,
        data_dir: Path,
        config: str = "nautilus",
        port: int | None = None,
        client_settings: dict | None = None,
        log_format: str = "text",
    ) -> None:
        self.port = port or free_port()
        self.log_format = log_format
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.data_dir = data_dir
        self.config = config
        self.client_settings = client_settings
        self.process: subprocess.Popen | None = None
        self.client: SlamClient | None = None
        self.log_path = data_dir.parent / f"daemon-{self.port}.log"

    def start(self, endpoint: str | None = None) -> DaemonProcess:
        self.endpoint = endpoint or self.endpoint
        self.log = open(self.log_path, "ab")  # noqa: SIM115
        self.process = subprocess.Popen(
            [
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
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            self.client = SlamClient([self.endpoint], PREFIX, self.client_settings)
            self.client.wait_alive(timeout=30)
        except BaseException:
            self.process.kill()  # a daemon that never came up must not outlive the test
            self.process.wait()
            raise
        return self

    def children(self) -> list[int]:
        """The processes the daemon started (its estimator, multiprocessing's tracker)."""
        tasks = Path(f"/proc/{self.process.pid}/task").glob("*/children")
        return [int(pid) for task in tasks for pid in task.read_text().split()]

    def estimator_pid(self) -> int:
        for pid in self.children():
            if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text():
                return pid
        raise LookupError("no estimator process")

    def received(self) -> int:
        return self.client.status()["daemon"]["counts"].get("received", 0)

    def wait_received(self, count: int, timeout: float = 60.0) -> None:
        """`count` inputs received and everything the reorder lag released processed."""
        self.client.wait_caught_up(count, timeout)

    def kill(self, signum: int = signal.SIGKILL) -> int:
        self.process.send_signal(signum)
        code = self.process.wait(timeout=30)
        self.client.close()
        self.log.close()
        return code

    def __enter__(self) -> DaemonProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        if self.process is not None and self.process.poll() is None:
            self.kill(signal.SIGTERM)
