"""MAVLink bridge latency: a stand-in autopilot streams a 45 s mission in real time (IMU 50 Hz,
AHRS 10 Hz, GPS 5 Hz) over UDP loopback to `slam bridge mavlink` and a real daemon; for each
GPS_RAW_INT it sends, the time to the next ODOMETRY it receives, and to the first ODOMETRY
whose pose is stamped at or after the fix (fixes after the first pose: before it, the
estimator is starting). Baseline, same process and machine: the same
mission published over Zenoh as JSON (the front-ends' path) to a fresh daemon, from each GPS fix
to the first pose sample stamped at or after it.

Run: `.venv/bin/python -m benchmarks.mavlink_bench`. Writes benchmarks/results/mavlink.md.
"""

from __future__ import annotations

import bisect
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from frontends.sim.simulator import Simulator
from slam.measurements import GpsFix
from tests.daemon_harness import PREFIX, DaemonProcess
from tests.factories import scenario, vessel
from transport.mavlink.autopilot import StandInAutopilot, boot_origin_of
from transport.service.pacing import Pacer
from transport.service.session import free_port
from transport.wire.schema import encode, from_measurement, key_for

RESULTS = Path(__file__).resolve().parent / "results" / "mavlink.md"


def _mission():
    legs = scenario().legs[:2]
    rates = {"imu": {"rate": 50.0}, "attitude": {"rate": 10.0}, "gps": {"rate": 5.0}}
    return Simulator(scenario(legs=legs, **rates), vessel()).run()


def _mavlink_latencies(run, folder: Path) -> tuple[list[float], list[float]]:
    port = free_port()
    with DaemonProcess(folder / "mavlink") as daemon:
        bridge = subprocess.Popen(
            [sys.executable, "-m", "transport.cli", "bridge", "mavlink", "--connect",
             f"udp:127.0.0.1:{port}", "--daemon", daemon.endpoint, "--prefix", PREFIX],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        autopilot = StandInAutopilot(f"udpout:127.0.0.1:{port}", run.measurements, speed=1.0)
        stop = threading.Event()
        thread = threading.Thread(target=autopilot.run, args=(stop,), daemon=True)
        thread.start()
        autopilot.done.wait(300)
        time.sleep(1.0)  # the last fixes' ODOMETRY: a fixed wait, in a benchmark only
        stop.set()
        thread.join(5)
        autopilot.close()
        bridge.terminate()
        bridge.wait(20)
    origin = boot_origin_of(run.measurements)
    odometry = [
        (at, m.time_usec / 1e6) for at, m in autopilot.received if m.get_type() == "ODOMETRY"
    ]
    arrivals = [at for at, _ in odometry]
    nearest, covering = [], []
    for stamp, sent in autopilot.sent_at.items():
        if not arrivals or sent < arrivals[0]:
            continue
        first = bisect.bisect_right(arrivals, sent)
        if first < len(odometry):
            nearest.append(odometry[first][0] - sent)
        boot = stamp - origin
        later = [at for at, pose_boot in odometry[first:] if pose_boot >= boot - 1e-6]
        if later:
            covering.append(later[0] - sent)
    return nearest, covering


def _json_latencies(run, folder: Path) -> list[float]:
    with DaemonProcess(folder / "json") as daemon:
        client = daemon.client
        poses: list[tuple[float, float]] = []
        subscriber = client.subscribe_pose(
            lambda pose: poses.append((time.monotonic(), pose.stamp))
        )
        publishers: dict = {}
        sent: dict[float, float] = {}
        pacer = Pacer(1.0)
        for measurement in run.measurements:
            pacer.wait(measurement.stamp)
            message = from_measurement(measurement)
            key = key_for(message)
            if key not in publishers:
                publishers[key] = client.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))
            if isinstance(measurement, GpsFix):
                sent[measurement.stamp] = time.monotonic()
        time.sleep(1.0)  # the last fixes' poses: a fixed wait, in a benchmark only
        subscriber.undeclare()
    latencies = []
    for stamp, at in sent.items():
        if not poses or at < poses[0][0]:
            continue
        later = [arrived for arrived, pose_stamp in poses if arrived > at and pose_stamp >= stamp]
        if later:
            latencies.append(later[0] - at)
    return latencies


def _row(name: str, values: list[float], sent: int) -> str:
    ms = np.array(values) * 1e3
    return (
        f"| {name} | {len(values)}/{sent} | {np.percentile(ms, 50):.1f} | "
        f"{np.percentile(ms, 95):.1f} | {ms.max():.1f} |"
    )


def main() -> None:
    run = _mission()
    fixes = sum(isinstance(m, GpsFix) for m in run.measurements)
    with tempfile.TemporaryDirectory() as folder:
        nearest, covering = _mavlink_latencies(run, Path(folder))
        baseline = _json_latencies(run, Path(folder))
    lines = [
        "# MAVLink bridge",
        "",
        "Command: `.venv/bin/python -m benchmarks.mavlink_bench` (the daemon, the bridge and the "
        "stand-in autopilot share this machine's two cores). A 45 s mission in real time over "
        "UDP loopback (IMU 50 Hz, AHRS 10 Hz, GPS 5 Hz); ODOMETRY at 10 Hz from the daemon's "
        "10 Hz pose stream, so a new pose waits up to 100 ms for its turn twice over.",
        "",
        "| from each GPS fix sent to | fixes | p50 ms | p95 ms | max ms |",
        "|---|---|---|---|---|",
        _row("the next ODOMETRY the autopilot receives", nearest, fixes),
        _row("the first ODOMETRY stamped at or after the fix", covering, fixes),
        _row(
            "baseline, JSON over Zenoh: the first pose sample stamped at or after it",
            baseline,
            fixes,
        ),
        "",
    ]
    RESULTS.write_text("\n".join(lines))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
