"""docs/autopilot.md's client, run as the page shows it (its Python block, unchanged) against a
live daemon: it reads the pose, the map changes and the obstacles, and says so when the daemon
dies."""

import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.daemon_harness import PREFIX, DaemonProcess, wait_until
from tests.factories import harbor_with_landmarks
from transport.service.client import SlamClient

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # a real daemon process
GUIDE = Path(__file__).parents[1] / "docs" / "autopilot.md"


def _the_client() -> str:
    (block, *_) = re.findall(r"```python\n(.*?)```", GUIDE.read_text(), re.S)
    return block


def test_the_guides_client_reads_the_map_and_notices_the_daemon_die(tmp_path):
    script = tmp_path / "autopilot_client.py"
    script.write_text(_the_client())
    recording, count = harbor_with_landmarks(tmp_path / "sim")
    lines: list[str] = []
    with DaemonProcess(tmp_path / "data") as daemon, SlamClient([daemon.endpoint], PREFIX) as feed:
        client = subprocess.Popen(
            [sys.executable, str(script), daemon.endpoint, PREFIX],
            stdout=subprocess.PIPE,
            text=True,
        )

        def read() -> None:
            for line in client.stdout:  # each as it comes: extend() would wait for the end
                lines.append(line)

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        try:
            wait_until(lambda: "daemon alive\n" in lines, 30, "the client to find the daemon")
            feed.publish_recording(recording, speed=0.0)
            daemon.wait_received(count, timeout=120)
            mapped = len(daemon.client.query("obstacles", "radius=200")["obstacles"])
            assert mapped > 0
            wait_until(
                lambda: any(f"obstacles within 200 m: {mapped}," in line for line in lines),
                30,
                "the client's obstacle query",
            )
            daemon.kill()
            assert client.wait(timeout=30) == 0
        finally:
            client.kill()
        reader.join(timeout=5)
    assert any(line.startswith("pose ") for line in lines)
    changes = [int(m) for line in lines for m in re.findall(r"map changes: (\d+) messages", line)]
    assert changes and changes[-1] > 0
    assert lines[-1].strip() == "daemon lost: stop trusting its map"
