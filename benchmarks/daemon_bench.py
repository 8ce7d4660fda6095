"""Daemon benchmark: sustained real-time load (IMU 500 Hz, GPS 20 Hz, LiDAR features 10 Hz, camera
features 30 Hz) with CPU, memory and queue depth; feature publish -> map latency; query latency
at 1,000 and 10,000 keyframes. The daemon runs as its own process pinned to core 0, the load on
core 1. Run: `.venv/bin/python -m benchmarks.daemon_bench`. Writes benchmarks/results/daemon.md.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gtsam
import numpy as np

from benchmarks import resident_mb
from tests.daemon_harness import DaemonProcess
from transport.service.client import SlamClient
from transport.service.configfile import load_vessel
from transport.service.session import json_encoding
from transport.tools.simulate import load_scenario, simulate
from transport.wire.recording import RECORDING_NAME, read_messages
from transport.wire.schema import FeatureArrayMsg, ImuBatchMsg, encode, key_for
from transport.wire.tum import read_tum

RESULTS = Path(__file__).resolve().parent / "results" / "daemon.md"
PREFIX = "asv/nautilus"
TICKS = os.sysconf("SC_CLK_TCK")
READING = [
    "## Reading the latency rows",
    "",
    "The daemon is two processes: the Zenoh-facing one decodes, records and admits each input, "
    "places a new detection frame with the estimator's latest results and pushes it; the "
    "estimator process runs the iSAM2 updates and sends its results back after them. gtsam "
    "holds Python's GIL through each update, so in one process a frame that arrived during an "
    "update waited for it; now it waits only for the other process's share of the core. CPU "
    "and RSS are those of both processes (and multiprocessing's resource tracker).",
    "",
]


def start_daemon(
    data_dir: Path, config: str = "nautilus", ready_s: float = 600, code: Path | None = None
) -> DaemonProcess:
    """The daemon on core 0 (its estimator process too), as the tests run it; `ready_s` for it
    to come up (a recovery from a long recording); `code`: the checkout it runs (this one)."""
    daemon = DaemonProcess(data_dir, config=config, cpus="0", ready_timeout=ready_s, cwd=code)
    return daemon.start()


def cpu_seconds(daemon: DaemonProcess) -> float:
    """CPU time of the daemon's processes (a process that ended stops counting)."""
    return sum(_process_cpu(pid) for pid in daemon.processes())


def _process_cpu(pid: int) -> float:
    """User and system CPU seconds of one process."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def rss_mb(daemon: DaemonProcess) -> float:
    return sum(resident_mb(pid) for pid in daemon.processes())


def _received(line: str) -> float:
    return float(line.split('"received":')[1].split(",")[0])


def write_head(sim: Path, data: Path, cut) -> tuple[float, int]:
    """The simulated recording's lines received up to `cut(first, last)` (of its receive
    times) into the daemon's data folder, for it to recover; returns the cut and the lines."""
    header, *body = (sim / RECORDING_NAME).read_text().splitlines(keepends=True)
    until = cut(_received(body[0]), _received(body[-1]))
    kept = [line for line in body if _received(line) <= until]
    data.mkdir(parents=True)
    (data / "recording-000001.jsonl").write_text(header + "".join(kept))
    return until, len(kept)


def publish_paced(
    daemon: DaemonProcess,
    messages: list[tuple[float, object]],
    published: dict[tuple[str, float], float],
    every_second=None,
) -> None:
    """Publish at the pace of the recorded receive times; note each feature frame's publish time."""
    start = messages[0][0]
    with SlamClient([daemon.endpoint], PREFIX) as publisher:
        publishers = {}
        origin = time.monotonic()
        next_sample = origin
        for received, message in messages:
            delay = origin + (received - start) - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            key = key_for(message)
            if key not in publishers:
                publishers[key] = publisher.session.declare_publisher(
                    f"{PREFIX}/{key}", encoding=json_encoding(message.schema_)
                )
            publishers[key].put(encode(message))
            if isinstance(message, FeatureArrayMsg):
                published[(message.detector, message.stamp)] = time.monotonic()
            if every_second is not None and time.monotonic() >= next_sample:
                every_second()
                next_sample += 1.0


def buoy_frames(sim: Path, stamps: np.ndarray, latency: float = 0.05) -> list[tuple[float, object]]:
    """Camera frames of three buoys placed ahead of the vessel at the first stamp, seen from the
    simulator's true poses: (receive time, feature array) with the detector's `latency`."""
    times, poses = read_tum(sim / "ground_truth.tum")
    camera = load_vessel("nautilus").vessel.frames["camera"]
    mount = gtsam.Pose3(
        gtsam.Rot3.Quaternion(camera.rotation_xyzw[3], *camera.rotation_xyzw[:3]),
        np.asarray(camera.translation),
    )
    start = poses[int(np.searchsorted(times, stamps[0]))]
    buoys = [
        start.transformFrom(np.array(offset)) for offset in ([30, 12, 0], [45, -8, 0], [20, -20, 0])
    ]
    frames = []
    for stamp in stamps:
        truth = poses[min(int(np.searchsorted(times, stamp)), len(poses) - 1)]
        sensor = truth.compose(mount)
        features = [
            {
                "class": "buoy",
                "position": sensor.transformTo(buoy).tolist(),
                "covariance": (np.eye(3) * 0.3**2).tolist(),
                "confidence": 0.9,
            }
            for buoy in buoys
        ]
        message = FeatureArrayMsg.model_validate(
            {
                "stamp": float(stamp),
                "detector": "camera_objects",
                "frame_id": "camera",
                "features": features,
            }
        )
        frames.append((float(stamp) + latency, message))
    return frames


def live_tail(daemon: DaemonProcess, sim: Path, after: float, seconds: float = 30.0) -> dict:
    """Continue the mission the daemon recovered, in real time, with buoy frames at 10 Hz."""
    tail = [
        (r, m)
        for r, m in read_messages(sim / RECORDING_NAME)
        if after < r <= after + seconds and not isinstance(m, FeatureArrayMsg)
    ]
    stamps = [m.samples[-1].stamp for _, m in tail if isinstance(m, ImuBatchMsg)]
    stamps = np.arange(stamps[0] + 0.5, stamps[-1] - 0.5, 0.1)
    messages = sorted(tail + buoy_frames(sim, stamps), key=lambda item: item[0])
    published: dict[tuple[str, float], float] = {}
    probe = MapProbe(daemon.client, daemon.endpoint)
    publish_paced(daemon, messages, published)
    time.sleep(1.5)  # the reorder lag: the last frames reach the graph
    probe.stop()
    return probe.latencies(published)


def _poll_map(endpoint: str, stop, results, poll_after: float | None) -> None:
    """The autopilot: its own process (as on the vessel, and so that the publisher's Python
    does not delay it). It notes when each feature frame first shows: pushed on
    slam/map/changes, among the live detections of a map query polled every 5 ms from
    `poll_after` seconds on, never when None (both by detector and stamp), and as a landmark's
    last_seen."""
    live: dict[tuple[str, float], float] = {}
    pushed: dict[tuple[str, float], float] = {}
    committed: dict[float, float] = {}

    def on_change(change: dict) -> None:
        now = time.monotonic()
        for detection in change["live_detections"]:
            pushed.setdefault((detection["detector"], detection["stamp"]), now)

    with SlamClient([endpoint], PREFIX) as client:
        subscription = client.subscribe_map_changes(on_change)
        stop.wait(poll_after)  # None: pushed changes only, never polled
        while poll_after is not None and not stop.is_set():
            snapshot = client.map()
            now = time.monotonic()  # CLOCK_MONOTONIC: the same clock in every process
            for detection in snapshot.get("live_detections", []):
                live.setdefault((detection["detector"], detection["stamp"]), now)
            for landmark in snapshot.get("landmarks", []):
                committed.setdefault(landmark["last_seen"], now)
            time.sleep(0.005)  # the autopilot's query period
        subscription.undeclare()
    results.put((pushed, live, committed))


class MapProbe:
    def __init__(self, client: SlamClient, endpoint: str, poll_after: float | None = 0.0) -> None:
        context = multiprocessing.get_context("spawn")
        self._stop = context.Event()
        self._results = context.Queue()
        self._process = context.Process(
            target=_poll_map, args=(endpoint, self._stop, self._results, poll_after)
        )
        self._process.start()
        client.wait_alive(30)
        self.pushed: dict = {}
        self.live: dict = {}
        self.committed: dict = {}

    def stop(self) -> None:
        self._stop.set()
        self.pushed, self.live, self.committed = self._results.get(timeout=60)
        self._process.join(timeout=60)

    def latencies(self, published: dict[tuple[str, float], float]) -> dict:
        """p50, p99 (ms) and frames seen: live by (detector, stamp); committed by stamp, from
        the first frame published with it."""
        first: dict[float, float] = {}
        for (_, stamp), when in sorted(published.items(), key=lambda item: item[1]):
            first.setdefault(stamp, when)
        result = {}
        for name, visible, sent in (
            ("pushed", self.pushed, published),
            ("live", self.live, published),
            ("committed", self.committed, first),
        ):
            ms = np.array([visible[k] - sent[k] for k in sent if k in visible]) * 1e3
            result[name] = (
                float(np.percentile(ms, 50)) if len(ms) else float("nan"),
                float(np.percentile(ms, 99)) if len(ms) else float("nan"),
                len(ms),
            )
        result["frames"] = len(published)
        return result


STALL_PROBE = """
import json, time
gaps, t = [], time.perf_counter()
end = t + {seconds}
while t < end:
    time.sleep(0.001)
    now = time.perf_counter()
    gaps.append(now - t)
    t = now
gaps.sort()
print(json.dumps({{"p99": gaps[int(len(gaps) * 0.99)] * 1e3, "max": gaps[-1] * 1e3,
                  "over_10ms_per_minute": sum(g > 0.01 for g in gaps) * 60 / {seconds}}}))
"""


def scheduler_stalls(seconds: float = 30.0) -> dict:
    """How late a 1 ms sleep wakes on core 0 of this machine with nothing else running: the
    floor under any latency measured here (a virtual machine's host takes its core away now
    and then)."""
    probe = STALL_PROBE.format(seconds=seconds)
    out = subprocess.run(
        ["taskset", "-c", "0", sys.executable, "-c", probe], capture_output=True, check=True
    )
    return json.loads(out.stdout)


def _cpu_percent(samples: list[tuple[float, float]]) -> float:
    """CPU use between the first and last (wall, cpu seconds) sample."""
    (wall0, cpu0), (wall1, cpu1) = samples[0], samples[-1]
    return 100 * (cpu1 - cpu0) / (wall1 - wall0)


def _sustained_scenario():
    """The three-docks harbor at a heavy vessel's rates, with a dozen buoys added."""
    scenario = load_scenario("thesis-three-docks")
    detectors = dict(scenario.detectors)
    detectors["lidar_docks"] = detectors["lidar_docks"].model_copy(update={"rate": 10.0})
    detectors["camera_objects"] = detectors["camera_objects"].model_copy(update={"rate": 30.0})
    return scenario.model_copy(
        update={
            "vessel": "nautilus",
            "imu": scenario.imu.model_copy(update={"rate": 500.0}),
            "gps": scenario.gps.model_copy(update={"rate": 20.0}),
            "detectors": detectors,
            "objects": [*scenario.objects, *load_scenario("cluttered-buoys").objects[:12]],
        }
    )


def _input_rates(messages: list, seconds: float) -> dict[str, float]:
    """Measurements per second by schema (an IMU batch counts its samples)."""
    counts: dict[str, int] = {}
    for _, message in messages:
        samples = len(message.samples) if hasattr(message, "samples") else 1
        counts[message.schema_] = counts.get(message.schema_, 0) + samples
    return {schema: count / seconds for schema, count in counts.items()}


def sustained_load(
    folder: Path, seconds: float = 90.0, config: str = "nautilus", code: Path | None = None
) -> dict:
    """The sustained load on a daemon of `config` (a vessel name or TOML path), running the
    code of checkout `code` (this one by default)."""
    scenario = _sustained_scenario()
    if not (folder / "sim" / RECORDING_NAME).exists():
        simulate(scenario, load_vessel("nautilus"), folder / "sim")
    messages = [(r, m) for r, m in read_messages(folder / "sim" / RECORDING_NAME)]
    start = messages[0][0]
    messages = [(r, m) for r, m in messages if r - start <= seconds]
    daemon = start_daemon(folder / f"daemon-{Path(config).stem}", config, code=code)
    published: dict[tuple[str, float], float] = {}
    # The first half with the autopilot subscribed to map changes only: the input load of the
    # goal. The second half with it also polling the map every 5 ms.
    probe = MapProbe(daemon.client, daemon.endpoint, poll_after=seconds / 2)
    cpu0, wall0 = cpu_seconds(daemon), time.monotonic()
    rss, depth, cpu = [], [], [(wall0, cpu0)]

    zenoh_cpu0 = _process_cpu(daemon.process.pid)

    def sample_daemon() -> None:
        rss.append(rss_mb(daemon))
        depth.append(daemon.client.status()["daemon"]["queue_depth"])
        cpu.append((time.monotonic(), cpu_seconds(daemon)))

    publish_paced(daemon, messages, published, every_second=sample_daemon)
    cpu.append((time.monotonic(), cpu_seconds(daemon)))
    zenoh_cpu = _process_cpu(daemon.process.pid) - zenoh_cpu0
    wall = cpu[-1][0] - wall0
    # Halves, with a second of margin for the poller to start.
    middle = wall0 + seconds / 2
    pushed_only = [c for c in cpu if c[0] <= middle]
    polled = [c for c in cpu if c[0] >= middle + 1]
    time.sleep(1.5)  # let the last second of the reorder buffer drain before the final probe
    probe.stop()
    status = daemon.client.status()
    daemon.stop()
    return {
        "seconds": wall,
        "cpu_percent": _cpu_percent(cpu),
        "cpu_percent_push_only": _cpu_percent(pushed_only),
        "cpu_percent_polled": _cpu_percent(polled),
        "cpu_percent_zenoh_process": 100 * zenoh_cpu / wall,
        "rss_mb_max": max(rss),
        "rss_mb_first": rss[0],
        "queue_depth_max": max(depth),
        "queue_max_depth_seen": status["daemon"]["queue_max_depth"],
        "dropped": status["daemon"]["dropped"],
        "rates": _input_rates(messages, seconds),
        "latency_halves": [
            probe.latencies({k: t for k, t in published.items() if t < middle}),
            probe.latencies({k: t for k, t in published.items() if t >= middle}),
        ],
        "keyframes": status["estimator"]["keyframes"],
        "inside": {
            name: status["daemon"][f"{name}_ms"]
            for name in ("intake", "query_wait", "query_service", "update")
        },
    }


def query_latency(folder: Path, keyframes: int) -> dict:
    """Recover a daemon onto a long recording, then time autopilot queries against it."""
    scenario = load_scenario("long-mission")
    legs = scenario.legs * 2
    scenario = scenario.model_copy(
        update={"legs": legs, "gps": scenario.gps.model_copy(update={"outages": []})}
    )
    vessel = load_vessel("nautilus")
    sim = folder / f"sim-{keyframes}"
    simulate(scenario, vessel, sim)
    data = folder / f"daemon-{keyframes}"
    # As many seconds as give `keyframes` keyframes (about 0.6 s each at 5 Hz GPS).
    cut, _ = write_head(sim, data, lambda first, last: first + keyframes * 0.6)
    daemon = start_daemon(data)
    results = {"keyframes": daemon.client.status()["estimator"]["keyframes"]}
    results["latency"] = live_tail(daemon, sim, after=cut)
    for what, parameters in (
        ("pose", ""),
        ("obstacles", "radius=200"),
        ("status", ""),
        ("map", ""),
        ("map", "trajectory=true"),
    ):
        times = []
        for _ in range(50):
            started = time.perf_counter()
            daemon.client.query(what, parameters)
            times.append(time.perf_counter() - started)
        name = what + (f"?{parameters}" if parameters else "")
        results[name] = (
            float(np.percentile(times, 50)) * 1e3,
            float(np.percentile(times, 99)) * 1e3,
        )
    daemon.stop()
    return results


def _ms(stats: dict) -> str:
    return f"{stats['p50']:.1f} / {stats['p99']:.1f} / {stats['max']:.1f} ms"


def _latency_row(run: str, keyframes: int, latency: dict, polled: bool = True) -> str:
    """`polled=False`: the autopilot did not poll the map, which is how it sees `live` and
    `committed`."""
    cells = [
        f"{latency[name][0]:.1f} / {latency[name][1]:.1f} ({latency[name][2]} / "
        f"{latency['frames']})"
        if polled or name == "pushed"
        else "not polled"
        for name in ("pushed", "live", "committed")
    ]
    return f"| {run} | {keyframes} | {cells[0]} | {cells[1]} | {cells[2]} | p99 < 25 ms |"


def report(load: dict, queries: list[dict]) -> str:
    lines = [
        "# Daemon benchmark",
        "",
        "Command: `.venv/bin/python -m benchmarks.daemon_bench`. The daemon (its Zenoh-facing "
        "process and its estimator process) is pinned to core 0 (`taskset -c 0`); the publisher "
        "and the autopilot are two more processes (on the other core).",
        "",
        *_load_section(load),
        *_latency_section(load, queries),
        *_query_section(queries),
    ]
    stalls = load["stalls"]
    lines += [
        "",
        *READING,
        "The machine's own floor: a 1 ms sleep on core 0 with nothing else running woke "
        f"p99 {stalls['p99']:.1f} ms late, at worst {stalls['max']:.0f} ms, and "
        f"{stalls['over_10ms_per_minute']:.0f} times a minute more than 10 ms late "
        "(`scheduler_stalls`, 30 s). At 40 frames a second, stalls like these alone reach "
        "the p99 of a run.",
        "",
    ]
    return "\n".join(lines)


def _load_section(load: dict) -> list[str]:
    rates = ", ".join(
        f"{k.split('/')[0].removeprefix('asv.')} {v:.0f}/s" for k, v in load["rates"].items()
    )
    return [
        f"## Sustained real-time load ({load['seconds']:.0f} s)",
        "",
        f"Input: {rates} (IMU samples counted individually, sent in batches of 10).",
        "",
        "| quantity | value | goal |",
        "|---|---|---|",
        "| daemon CPU (one core, both processes), inputs and map changes pushed (first half) "
        f"| {load['cpu_percent_push_only']:.1f}% | < 50% |",
        "| the same, with the map also polled every 5 ms (second half) "
        f"| {load['cpu_percent_polled']:.1f}% | |",
        f"| the same, whole run | {load['cpu_percent']:.1f}% | |",
        f"| daemon RSS first / max | {load['rss_mb_first']:.0f} / {load['rss_mb_max']:.0f} MB | |",
        f"| queue depth max (sampled / seen by daemon) | {load['queue_depth_max']} / "
        f"{load['queue_max_depth_seen']} | bounded |",
        f"| dropped | {load['dropped'] or 0} | 0 |",
        f"| keyframes at end | {load['keyframes']} | |",
        *[
            f"| daemon {label}, p50 / p99 / max | {_ms(load['inside'][name])} | |"
            for name, label in (
                ("intake", "receive callback -> input buffered"),
                ("query_wait", "query wait"),
                ("query_service", "query service"),
                ("update", "iSAM2 update"),
            )
        ],
        "",
    ]


def _latency_section(load: dict, queries: list[dict]) -> list[str]:
    return [
        "## Feature publish -> seen by the autopilot (p50 / p99 ms, frames seen / published)",
        "",
        "`pushed`: the frame's detections arrive on `slam/map/changes` (placed with the "
        "IMU-propagated pose and associated on arrival). `polled`: they show among the "
        "`live_detections` of a map query polled every 5 ms (the poll period and round trip "
        "add up to about 10 ms; under the sustained load, its second half only). "
        "`committed`: the frame is in the graph (a landmark's `last_seen`), after the "
        "reorder lag (`estimator.lag`, 1.0 s) that keeps late and "
        "shuffled delivery exact. Frames without detections never show and are not counted. "
        "The autopilot is its own process.",
        "",
        "| run | keyframes | pushed | polled | committed | goal |",
        "|---|---|---|---|---|---|",
        _latency_row(
            "sustained load, first half (map not polled)",
            load["keyframes"],
            load["latency_halves"][0],
            polled=False,
        ),
        _latency_row(
            "sustained load, second half (map polled)", load["keyframes"], load["latency_halves"][1]
        ),
        *[_latency_row("recovered + 30 s live", q["keyframes"], q["latency"]) for q in queries],
        "",
    ]


def _query_section(queries: list[dict]) -> list[str]:
    lines = [
        "## Query latency (round trip, client and daemon on loopback)",
        "",
        "| query | "
        + " | ".join(f"{q['keyframes']} keyframes p50 / p99 ms" for q in queries)
        + " |",
        "|---|" + "---|" * len(queries),
    ]
    names = [k for k in queries[0] if k not in ("keyframes", "latency")]
    for name in names:
        cells = " | ".join(f"{q[name][0]:.2f} / {q[name][1]:.2f}" for q in queries)
        lines.append(f"| `{name}` | {cells} |")
    return lines


def main() -> None:
    stalls = scheduler_stalls()
    with tempfile.TemporaryDirectory() as folder:
        load = sustained_load(Path(folder))
        load["stalls"] = stalls
        queries = [query_latency(Path(folder), n) for n in (1000, 10000)]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(load, queries))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
