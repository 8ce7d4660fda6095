"""The daemon on a marina: a buoy field's survey recovered from its recording, then its last
minute live, at the pace it was recorded, with the field's own camera and LiDAR detections.

Per field (100 and 1,000 buoys, `benchmarks.landmark_bench.buoy_field_scenario`): how long the
daemon took to come up on the recording, then over the live minute the daemon's CPU (both
processes, one core), the pushed latency of a detection frame (publish -> its detections on
`slam/map/changes`, seen by an autopilot in its own process), the cost of a result snapshot
(taken in the estimator process, applied in the Zenoh-facing one: it should not grow with the
map), the iSAM2 update and the receive callback, for each window asked for (`estimator.window`,
600 s by default). The daemon and its estimator process on core 0, the publisher and the
autopilot on core 1.

Run: `.venv/bin/python -m benchmarks.daemon_marina_bench` (`--buoys 100 1000`,
`--windows 600`, `--live 60`, `--out benchmarks/results/daemon_marina.md`).
"""

from __future__ import annotations

import argparse
import os
import sys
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
    write_head,
)
from benchmarks.landmark_bench import buoy_field_scenario
from tests.daemon_harness import wait_until
from tests.factories import with_estimator
from transport.service.configfile import dump_toml, load_vessel
from transport.tools.simulate import simulate
from transport.wire.recording import RECORDING_NAME, read_messages
from transport.wire.schema import FeatureArrayMsg

RESULTS = Path(__file__).resolve().parent / "results" / "daemon_marina.md"


def _recovered(daemon, lines: int) -> bool:
    status = daemon.client.status()
    return status["estimator"]["caught_up"] and status["daemon"]["recovered_messages"] >= lines


def marina_daemon(folder: Path, buoys: int, window: float, live: float) -> dict:
    scenario = buoy_field_scenario(buoys)
    config = load_vessel(scenario.vessel)
    sim = folder / f"sim-{buoys}"
    if not (sim / RECORDING_NAME).exists():
        simulate(scenario, config, sim)
    data = folder / f"daemon-{buoys}-{window:.0f}"
    cut, recovered = write_head(sim, data, lambda first, last: last - live)
    config_path = folder / f"window-{window:.0f}.toml"
    config_path.write_text(dump_toml(with_estimator(config, window=window)))
    started = time.monotonic()
    # The 1,000-buoy survey's recovery took 546 s once: near the default limit.
    daemon = start_daemon(data, str(config_path), ready_s=1800)
    try:
        # Asked once a second: a status query is work for the core the recovery runs on.
        wait_until(lambda: _recovered(daemon, recovered), 3600, "the recording recovered", 1.0)
        came_up = time.monotonic() - started
        tail = [(r, m) for r, m in read_messages(sim / RECORDING_NAME) if r > cut]
        measured = _live_part(daemon, tail)
    finally:
        daemon.stop()
    return {
        "buoys": buoys,
        "window": window,
        "came_up": came_up,
        "recovered": recovered,
        **measured,
    }


def _live_part(daemon, tail: list) -> dict:
    """The recording's tail published at its pace into the recovered daemon."""
    landmarks_before = len(daemon.client.map(timeout=60)["landmarks"])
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
    return {
        "landmarks_before": landmarks_before,
        "landmarks": len(daemon.client.map(timeout=60)["landmarks"]),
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


def report(rows: list[dict], live: float, options: str = "") -> str:
    lines = [
        "# The daemon on a marina",
        "",
        f"Command: `.venv/bin/python -m benchmarks.daemon_marina_bench{options}`. "
        + __doc__.split("\n\n")[1].replace("\n", " "),
        "",
        f"The live part is the survey's last {live:.0f} s: RTK GPS, IMU, AHRS and the camera and "
        "LiDAR buoy detections as the simulator recorded them, published at their receive "
        "times. The vessel config `nautilus`, with the window of each column.",
        "",
        "| quantity | "
        + " | ".join(f"{row['buoys']} buoys, {row['window']:.0f} s window" for row in rows)
        + " | goal |",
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
    parser.add_argument("--windows", type=float, nargs="+", default=[600.0])
    parser.add_argument("--live", type=float, default=60.0, help="seconds played live")
    parser.add_argument("--out", type=Path, default=RESULTS, help="the report's file")
    arguments = parser.parse_args()
    os.sched_setaffinity(0, {1})  # the publisher and the autopilot (spawned) off the daemon's core
    with tempfile.TemporaryDirectory() as folder:
        rows = [
            marina_daemon(Path(folder), buoys, window, arguments.live)
            for buoys in arguments.buoys
            for window in arguments.windows
        ]
    options = "".join(f" {argument}" for argument in sys.argv[1:])
    arguments.out.write_text(report(rows, arguments.live, options))
    print(arguments.out.read_text())


if __name__ == "__main__":
    main()
