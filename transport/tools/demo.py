"""`slam demo`: the daemon and the simulated front-ends as separate processes on loopback, a
harbor scenario faster than real time, and the map queried as an autopilot would."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import gtsam
import numpy as np
from rich.console import Console
from rich.table import Table

from slam.evaluation import reframe, trajectory_errors
from slam.geodesy import Datum, LocalFrame
from transport.service.client import SlamClient
from transport.service.configfile import load_vessel
from transport.service.session import free_port
from transport.tools.simulate import load_scenario, simulate
from transport.wire import strict_json
from transport.wire.recording import RECORDING_NAME, read_messages


def _cli(*args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "transport.cli", *args],
        stdout=log.open("wb"),
        stderr=subprocess.STDOUT,
    )


def run_demo(scenario_name: str, out: Path, speed: float, foxglove: int | None = None) -> dict:
    """The main job; with `foxglove`, the daemon also serves the live view on that port."""
    scenario = load_scenario(scenario_name)
    vessel = load_vessel(scenario.vessel)
    out.mkdir(parents=True, exist_ok=True)
    run = simulate(scenario, vessel, out / "sim")
    recording = out / "sim" / RECORDING_NAME
    messages = sum(1 for _ in read_messages(recording))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = _cli(
        "run",
        "--config",
        scenario.vessel,
        "--data-dir",
        str(out / "daemon"),
        "--listen",
        endpoint,
        *([] if foxglove is None else ["--foxglove", str(foxglove)]),
        log=out / "daemon.log",
    )
    poses = []
    try:
        with SlamClient([endpoint], vessel.daemon.prefix) as client:
            client.wait_alive(timeout=30)
            subscription = client.subscribe_pose(poses.append)
            started = time.monotonic()
            publisher = _cli(
                "publish",
                str(recording),
                "--speed",
                str(speed),
                "--connect",
                endpoint,
                "--prefix",
                vessel.daemon.prefix,
                log=out / "publisher.log",
            )
            publisher.wait(timeout=scenario.duration / speed * 3 + 60)
            client.wait_caught_up(messages, timeout=120)
            elapsed = time.monotonic() - started
            snapshot = client.query("map", "trajectory=true;graph=true")
            status = client.status()
            subscription.undeclare()
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(timeout=30)
    return _report(scenario, run, snapshot, status, poses, elapsed, out)


def _report(scenario, run, snapshot, status, poses, elapsed, out: Path) -> dict:
    trajectory = [
        (row[0], gtsam.Pose3(gtsam.Rot3.Quaternion(row[7], row[4], row[5], row[6]), row[1:4]))
        for row in snapshot["trajectory"]
    ]
    truth_frame = LocalFrame(Datum(*scenario.datum))
    map_frame = LocalFrame(Datum(**snapshot["datum"]))
    errors = trajectory_errors(trajectory, run.truth_times, run.truth_poses, map_frame, truth_frame)
    # Ground truth drawn in the daemon's map frame (its datum is the first fix).
    truth = np.array([p.translation() for p in run.truth_poses[::10]])
    truth_xy = reframe(truth, truth_frame, map_frame)[:, :2]
    truth_objects = [
        {"position": reframe(np.array([o.position]), truth_frame, map_frame)[0].tolist()}
        for o in scenario.objects
    ]
    from transport.tools.render import render_map  # matplotlib: only here

    pictures = render_map(
        snapshot,
        out / "map",
        truth_xy,
        title=f"asv-slam: {scenario.name}",
        truth_objects=truth_objects,
    )
    metrics = _metrics(scenario, snapshot, status, errors, poses, elapsed, pictures)
    (out / "metrics.json").write_text(strict_json.dumps(metrics, indent=2))
    Console().print(_table(scenario, metrics))
    return metrics


def _metrics(scenario, snapshot, status, errors, poses, elapsed, pictures) -> dict:
    daemon = status["daemon"]
    landmarks = snapshot["landmarks"]
    return {
        "scenario": scenario.name,
        "inputs": status["estimator"]["mode"],
        "keyframes": snapshot["keyframes"],
        "horizontal_rmse_m": errors.horizontal_rmse,
        "final_error_m": float(np.linalg.norm(errors.position[-1, :2])),
        "max_heading_error_deg": errors.max_yaw_deg,
        "refusals": status["estimator"]["refusals"],
        "landmarks": {
            "static": sum(1 for lm in landmarks if lm["state"] == "static"),
            "moving": sum(1 for lm in landmarks if lm["state"] == "moving"),
            "true_static": sum(1 for o in scenario.objects if not any(o.velocity)),
        },
        "update_ms": daemon["update_ms"],
        "queue_max_depth": daemon["queue_max_depth"],
        "dropped": daemon["dropped"],
        "poses_received": len(poses),
        "speed_vs_real_time": scenario.duration / elapsed,
        "pictures": [str(p) for p in pictures],
    }


def _table(scenario, metrics: dict) -> Table:
    update = metrics["update_ms"]
    landmarks = metrics["landmarks"]
    table = Table(
        title=f"asv-slam demo: {scenario.name}, {scenario.duration:.0f} s "
        f"at {metrics['speed_vs_real_time']:.0f}x real time"
    )
    table.add_column("quantity")
    table.add_column("value")
    rows = [
        ("inputs used", metrics["inputs"]),
        ("keyframes", str(metrics["keyframes"])),
        ("drift: horizontal RMSE vs truth", f"{metrics['horizontal_rmse_m']:.3f} m"),
        ("drift: final position error", f"{metrics['final_error_m']:.3f} m"),
        ("max heading error", f"{metrics['max_heading_error_deg']:.2f} deg"),
        (
            "landmarks found",
            f"{landmarks['static']} static (world: {landmarks['true_static']}), "
            f"{landmarks['moving']} moving",
        ),
        ("refused measurements", strict_json.dumps(metrics["refusals"])),
        ("iSAM2 update p50 / p99", f"{update['p50']:.2f} / {update['p99']:.2f} ms"),
        ("queue max depth / drops", f"{metrics['queue_max_depth']} / {metrics['dropped'] or 0}"),
        ("pose messages received", str(metrics["poses_received"])),
        ("map picture", ", ".join(metrics["pictures"])),
    ]
    for row in rows:
        table.add_row(*row)
    return table
