"""The daemon on a marina: a buoy field's survey recovered from its recording, then its last
minute live, at the pace it was recorded, with the field's own camera and LiDAR detections.

Per field (100 and 1,000 buoys, `benchmarks.landmark_bench.buoy_field_scenario`): how long the
daemon took to come up on the recording, then over the live minute the daemon's CPU (both
processes, one core), the pushed latency of a detection frame (publish -> its detections on
`slam/map/changes`, seen by an autopilot in its own process), the cost of a result snapshot
(taken in the estimator process, applied in the Zenoh-facing one: it should not grow with the
map), the iSAM2 update and the receive callback. The daemon and its estimator process on
core 0, the publisher and the autopilot on core 1.

Run: `.venv/bin/python -m benchmarks.daemon_marina_bench` (`--buoys 100 1000`, `--live 60`).
Writes benchmarks/results/daemon_marina.md.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from benchmarks.daemon_bench import (
    MapProbe,
    _cpu_percent,
    _ms,
    cpu_seconds,
    publish_paced,
    rss_mb,
    start_daemon,
)
from benchmarks.landmark_bench import buoy_field_scenario
from tests.daemon_harness import wait_until
from transport.service.configfile import load_vessel
from transport.tools.simulate import simulate
from transport.wire.recording import RECORDING_NAME, read_messages
from transport.wire.schema import FeatureArrayMsg

RESULTS = Path(__file__).resolve().parent / "results" / "daemon_marina.md"


def _split_recording(sim: Path, data: Path, live: float) -> tuple[float, int]:
    """The recording up to `live` s before its end into the daemon's data directory (what it
    recovers); returns where the cut is (receive time) and how many lines it kept."""
    lines = (sim / RECORDING_NAME).read_text().splitlines(keepends=True)
    header, body = lines[0], lines[1:]

    def received(line: str) -> float:
        return float(line.split('"received":')[1].split(",")[0])

    cut = received(body[-1]) - live
    kept = [line for line in body if received(line) <= cut]
    data.mkdir(parents=True)
    (data / "recording-000001.jsonl").write_text(header + "".join(kept))
    return cut, len(kept)


def _recovered(daemon) -> int:
    status = daemon.client.status()
    return status["daemon"]["recovered_messages"] if status["estimator"]["caught_up"] else 0


def marina_daemon(folder: Path, buoys: int, live: float) -> dict:
    scenario = buoy_field_scenario(buoys)
    sim = folder / f"sim-{buoys}"
    simulate(scenario, load_vessel(scenario.vessel), sim)
    cut, recovered = _split_recording(sim, folder / f"daemon-{buoys}", live)
    started = time.monotonic()
    daemon = start_daemon(folder / f"daemon-{buoys}")
    wait_until(lambda: _recovered(daemon) >= recovered, 3600, "the recording recovered")
    came_up = time.monotonic() - started
    landmarks_before = len(daemon.client.map(timeout=60)["landmarks"])
    tail = [(r, m) for r, m in read_messages(sim / RECORDING_NAME) if r > cut]
    probe = MapProbe(daemon.client, daemon.endpoint, poll_after=None)
    published: dict[tuple[str, float], float] = {}
    cpu, rss = [(time.monotonic(), cpu_seconds(daemon))], []

    def sample_daemon() -> None:
        cpu.append((time.monotonic(), cpu_seconds(daemon)))
        rss.append(rss_mb(daemon))

    publish_paced(daemon, tail, published, every_second=sample_daemon)
    cpu.append((time.monotonic(), cpu_seconds(daemon)))
    daemon.client.wait_caught_up(len(tail), timeout=120)
    probe.stop()
    seeing = {
        (m.detector, m.stamp) for _, m in tail if isinstance(m, FeatureArrayMsg) and m.features
    }
    published = {key: at for key, at in published.items() if key in seeing}  # the others never show
    status = daemon.client.status()
    landmarks = len(daemon.client.map(timeout=60)["landmarks"])
    daemon.stop()
    return {
        "buoys": buoys,
        "came_up": came_up,
        "recovered": recovered,
        "landmarks_before": landmarks_before,
        "landmarks": landmarks,
        "live": cpu[-1][0] - cpu[0][0],
        "cpu_percent": _cpu_percent(cpu),
        "rss_mb_max": max(rss),
        "latency": probe.latencies(published),
        "inside": {
            name: status["daemon"][f"{name}_ms"]
            for name in ("snapshot", "snapshot_apply", "update", "intake")
        },
        "refusals": status["estimator"]["refusals"],
    }


def report(rows: list[dict], live: float) -> str:
    lines = [
        "# The daemon on a marina",
        "",
        "Command: `.venv/bin/python -m benchmarks.daemon_marina_bench`. "
        + __doc__.split("\n\n")[1].replace("\n", " "),
        "",
        f"The live part is the survey's last {live:.0f} s: RTK GPS, IMU, AHRS and the camera and "
        "LiDAR buoy detections as the simulator recorded them, published at their receive "
        "times. Default vessel config (`nautilus`: a 600 s window).",
        "",
        "| quantity | " + " | ".join(f"{row['buoys']} buoys" for row in rows) + " | goal |",
        "|---|" + "---|" * len(rows) + "---|",
    ]
    cells = {
        "daemon up on the recording (recovered lines)": lambda r: (
            f"{r['came_up']:.0f} s ({r['recovered']:,})"
        ),
        "landmarks mapped, recovered / after the live part": lambda r: (
            f"{r['landmarks_before']} / {r['landmarks']}"
        ),
        "daemon CPU, one core, both processes (live part)": lambda r: f"{r['cpu_percent']:.1f}%",
        "daemon RSS max": lambda r: f"{r['rss_mb_max']:.0f} MB",
        "pushed p50 / p99 ms (frames seen / published with detections)": lambda r: (
            f"{r['latency']['pushed'][0]:.1f} / {r['latency']['pushed'][1]:.1f} "
            f"({r['latency']['pushed'][2]} / {r['latency']['frames']})"
        ),
        "snapshot taken, p50 / p99 / max": lambda r: _ms(r["inside"]["snapshot"]),
        "snapshot applied, p50 / p99 / max": lambda r: _ms(r["inside"]["snapshot_apply"]),
        "iSAM2 update, p50 / p99 / max": lambda r: _ms(r["inside"]["update"]),
        "receive callback -> buffered, p50 / p99 / max": lambda r: _ms(r["inside"]["intake"]),
        "refusals": lambda r: ", ".join(f"{k} {v}" for k, v in r["refusals"].items()) or "none",
    }
    goals = {
        "daemon CPU, one core, both processes (live part)": "< 50%",
        "pushed p50 / p99 ms (frames seen / published with detections)": "p99 < 25 ms",
        "snapshot taken, p50 / p99 / max": "independent of the map's size",
        "snapshot applied, p50 / p99 / max": "independent of the map's size",
    }
    for name, cell in cells.items():
        lines.append(
            f"| {name} | " + " | ".join(cell(row) for row in rows) + f" | {goals.get(name, '')} |"
        )
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--buoys", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--live", type=float, default=60.0, help="seconds played live")
    arguments = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        rows = [marina_daemon(Path(folder), n, arguments.live) for n in arguments.buoys]
    RESULTS.write_text(report(rows, arguments.live))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
