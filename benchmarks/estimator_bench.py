"""Estimator benchmark: update time as the graph grows, replay speed, accuracy against baselines.

Run: `.venv/bin/python -m benchmarks.estimator_bench` (pin to one core with `taskset -c 0`).
Writes benchmarks/results/estimator.md.
"""

from __future__ import annotations

import itertools
import os
import platform
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.evaluation import trajectory_errors
from slam.geodesy import Datum, LocalFrame
from slam.measurements import ImuSample
from slam.sensors.imu import imu_params
from transport.service.configfile import load_vessel
from transport.tools.replay import run_recording
from transport.tools.simulate import load_scenario, simulate
from transport.wire.recording import RECORDING_NAME

RESULTS = Path(__file__).resolve().parent / "results" / "estimator.md"
GROWTH_KEYFRAMES = 10_000


def update_time_growth() -> dict:
    """p50/p99 of the iSAM2 update per keyframe, per 1,000-keyframe band, up to 10,000: with
    the default window and with every keyframe kept (the unbounded graph, as before), on the
    same measurements; and the bounded run's marginalizations."""
    scenario = load_scenario("long-mission")
    scenario = scenario.model_copy(
        update={"gps": scenario.gps.model_copy(update={"rate": 10.0}), "legs": scenario.legs * 2}
    )
    config = load_vessel(scenario.vessel).model_copy(deep=True)
    config.estimator.keyframes.min_interval = 0.3
    run = Simulator(scenario, config).run()
    bounded = _grow(config, run.measurements)
    unbounded_config = config.model_copy(deep=True)
    unbounded_config.estimator.window = None
    unbounded = _grow(unbounded_config, run.measurements)
    return {
        "window": config.estimator.window,
        "bands": [
            (name, *a, *b)
            for (name, *a), (_, *b) in zip(*map(_bands, (bounded, unbounded)), strict=True)
        ],
        "marginalizations": bounded.history.marginalizations,
        "in_graph": (bounded.num_keyframes - bounded.history.first_kept, unbounded.num_keyframes),
        "minutes": (bounded.keyframe_stamps[-1] - bounded.keyframe_stamps[0]) / 60,
    }


def _grow(config, measurements) -> Estimator:
    estimator = Estimator(config)
    for measurement in measurements:
        estimator.add(measurement)
        if estimator.num_keyframes >= GROWTH_KEYFRAMES:
            break
    return estimator


def _bands(estimator: Estimator) -> list[tuple[str, float, float]]:
    times = np.array([t.update_seconds for t in estimator.timings]) * 1e3
    bands = []
    for start in range(0, min(len(times), GROWTH_KEYFRAMES), 1000):
        band = times[start : start + 1000]
        bands.append((f"{start}-{start + len(band)}", *np.percentile(band, [50, 99])))
    return bands


def dead_reckoning(estimator: Estimator, measurements: list) -> list[tuple[float, gtsam.Pose3]]:
    """IMU-only baseline: the estimator's first state integrated with no aiding at all."""
    first = estimator.filtered[0]
    params = imu_params(estimator.config, estimator.frames)
    pim = gtsam.PreintegratedCombinedMeasurements(params, gtsam.imuBias.ConstantBias())
    start = gtsam.NavState(first.pose, first.velocity)
    stamps = iter(estimator.keyframe_stamps)
    target = next(stamps)
    samples = [m for m in measurements if isinstance(m, ImuSample) and m.stamp >= first.stamp]
    out = []
    for sample, following in itertools.pairwise(samples):
        while target is not None and target <= sample.stamp:
            out.append((target, pim.predict(start, gtsam.imuBias.ConstantBias()).pose()))
            target = next(stamps, None)
        pim.integrateMeasurement(sample.accel, sample.gyro, following.stamp - sample.stamp)
    return out


def batch_optimum(estimator: Estimator) -> tuple[list[tuple[float, gtsam.Pose3]], float, float]:
    """LM on every factor iSAM2 holds, from iSAM2's estimate; with both graph errors."""
    graph, initial = estimator.factor_graph()
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-9)
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    trajectory = [(s, result.atPose3(X(k))) for k, s in enumerate(estimator.keyframe_stamps)]
    return trajectory, graph.error(initial), graph.error(result)


def long_mission() -> dict:
    """The 1-hour replay with the default window; the same recording unbounded for the batch
    optimum (on every factor) and the unbounded smoothed figure."""
    scenario = load_scenario("long-mission")
    config = load_vessel(scenario.vessel)
    unbounded_config = config.model_copy(deep=True)
    unbounded_config.estimator.window = None
    with tempfile.TemporaryDirectory() as folder:
        run = simulate(scenario, config, Path(folder))
        started = time.process_time()
        result = run_recording(Path(folder) / RECORDING_NAME, config)
        cpu = time.process_time() - started
        unbounded = run_recording(Path(folder) / RECORDING_NAME, unbounded_config).estimator
    estimator = result.estimator
    truth = LocalFrame(Datum(*scenario.datum))

    def rmse(trajectory):
        errors = trajectory_errors(
            trajectory, run.truth_times, run.truth_poses, estimator.local_frame, truth
        )
        return errors.horizontal_rmse, errors.rmse_3d

    started = time.perf_counter()
    batch, isam_cost, batch_cost = batch_optimum(unbounded)
    batch_seconds = time.perf_counter() - started
    return {
        "duration": scenario.duration,
        "keyframes": estimator.num_keyframes,
        "wall": result.summary["timings"]["wall_seconds"],
        "cpu": cpu,
        "speed": result.summary["timings"]["speed_vs_real_time"],
        "refusals": result.summary["status"]["refusals"],
        "isam_smoothed": rmse(estimator.trajectory()),
        "unbounded_smoothed": rmse(unbounded.trajectory()),
        "isam_real_time": rmse(estimator.filtered_trajectory()),
        "batch": rmse(batch),
        "batch_seconds": batch_seconds,
        "isam_cost": isam_cost,
        "batch_cost": batch_cost,
        "dead_reckoning": rmse(dead_reckoning(estimator, run.measurements)),
        "gps_sigma": scenario.gps.sigmas(),
    }


ROW_NAMES = {
    "isam_smoothed": "iSAM2, smoothed (final; older than the window: as last smoothed)",
    "unbounded_smoothed": "iSAM2 unbounded (every keyframe kept), smoothed",
    "isam_real_time": "iSAM2, real-time (each keyframe as first estimated)",
    "batch": "batch Levenberg-Marquardt, same graph (the limit)",
    "dead_reckoning": "IMU-only dead reckoning",
}


def _rmse_rows(mission: dict) -> list[str]:
    return [
        f"| {name} | {mission[key][0]:.3f} | {mission[key][1]:.3f} |"
        for key, name in ROW_NAMES.items()
    ]


def report(growth: dict, mission: dict) -> str:
    ratio = mission["isam_smoothed"][0] / mission["batch"][0]
    restarts = np.array([seconds for _, seconds in growth["marginalizations"]]) * 1e3
    lines = [
        "# Estimator benchmark",
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, gtsam {version('gtsam')}. "
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.estimator_bench` (one core).",
        "",
        "## iSAM2 update per keyframe as the graph grows",
        "",
        "long-mission legs twice over, GPS 10 Hz, IMU 100 Hz, AHRS 10 Hz, keyframe min_interval "
        f"0.3 s ({growth['minutes']:.0f} minutes); time of `isam.update` plus the newest state's "
        f"marginals. Bounded: the default window ({growth['window']:.0f} s, docs/estimator.md); "
        "unbounded: every keyframe kept, on the same measurements in the same process.",
        "",
        "| keyframes | bounded p50 ms | bounded p99 ms | unbounded p50 ms | unbounded p99 ms |",
        "|---|---|---|---|---|",
        *[
            f"| {name} | {a:.2f} | {b:.2f} | {c:.2f} | {d:.2f} |"
            for name, a, b, c, d in growth["bands"]
        ],
        "",
        f"Keyframes in the graph at the end: {growth['in_graph'][0]} bounded, "
        f"{growth['in_graph'][1]} unbounded. {len(restarts)} marginalizations (each restarts "
        f"iSAM2 on the window), median {np.median(restarts) if len(restarts) else 0:.0f} ms, "
        f"longest {restarts.max() if len(restarts) else 0:.0f} ms.",
        "",
        "## 1-hour replay (`long-mission`)",
        "",
        f"{mission['keyframes']} keyframes; recording decoded and replayed through "
        "`transport.tools.replay.run_recording` (the daemon's intake path).",
        "",
        "| quantity | value |",
        "|---|---|",
        f"| wall time | {mission['wall']:.1f} s |",
        f"| CPU time | {mission['cpu']:.1f} s |",
        f"| speed | {mission['speed']:.1f}x real time (goal >= 50x) |",
        f"| refusals | {mission['refusals']} |",
        "",
        "## Accuracy against ground truth (long-mission, GPS sigma "
        f"{mission['gps_sigma'][0]} m horizontal, two outages of 60 and 90 s)",
        "",
        "| estimate | horizontal RMSE m | 3-D RMSE m |",
        "|---|---|---|",
        *_rmse_rows(mission),
        "",
        f"iSAM2 / batch horizontal RMSE: {ratio:.3f} (goal <= 1.05). "
        f"Batch solve took {mission['batch_seconds']:.1f} s. Graph error (the cost both "
        f"minimise): iSAM2 {mission['isam_cost']:.1f}, batch {mission['batch_cost']:.1f} "
        f"({100 * (mission['isam_cost'] / mission['batch_cost'] - 1):.2f}% above the optimum). "
        "The real-time RMSE includes the two outages, where the estimate coasts on the IMU.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    growth = update_time_growth()
    mission = long_mission()
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(growth, mission))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
