"""A marina of 1,000 objects: the 1,000-buoy field of the landmark benchmark replayed whole.

`buoy_field_scenario(1000)`: 1,000 buoys 12 m apart on a 384 m square, surveyed in ten lines
(1,580 s of mission; RTK GPS, IMU, AHRS, camera and LiDAR detectors), simulated once and then
replayed into one estimator per window length. Per run: CPU time and the speed against real
time, the iSAM2 update's p50 / p99 / max and a feature frame's p50 / p99 (association and its
factors), the longest marginalization of keyframes leaving the window (a restart of iSAM2, not
in the update times), how the association's landmark offsets were taken (joint marginal or
conservative estimate: docs/landmarks.md), association accuracy over the newest 100,000
associations (the decision history kept) and the map's RMSE against the true buoys. The same
runs on the 100-buoy field, with the unbounded graph beside them: what the window costs in map
accuracy.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.marina_bench` (`--windows 600 120 60`, in s).
Writes benchmarks/results/marina.md.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.landmark_bench import buoy_field_scenario
from frontends.sim.scoring import association_accuracy, score_map
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from tests.factories import with_estimator
from transport.service.configfile import load_vessel

RESULTS = Path(__file__).resolve().parent / "results" / "marina.md"


def timed_replay(run, config, window: float | None) -> tuple[Estimator, float, np.ndarray]:
    """A simulated run replayed into a new estimator at `window` s: the estimator, its CPU
    seconds and each feature frame's milliseconds."""
    estimator = Estimator(with_estimator(config, window=window))
    frames = []
    started = time.process_time()
    for measurement in run.measurements:
        began = time.perf_counter()
        estimator.add(measurement)
        if isinstance(measurement, FeatureArray):
            frames.append(time.perf_counter() - began)
    estimator.flush()
    return estimator, time.process_time() - started, np.array(frames) * 1e3


def replay(run, config, window: float | None) -> dict:
    estimator, cpu, frames = timed_replay(run, config, window)
    updates = np.array([t.update_seconds for t in estimator.timings]) * 1e3
    accuracy, associated = association_accuracy(estimator, run)
    score = score_map(estimator, run)
    counts = estimator.ledger.counts
    return {
        "window": "all" if window is None else f"{window:.0f}",
        "qr": estimator.graph.refactorizations,
        "cpu": cpu,
        "speed": (run.measurements[-1].stamp - run.measurements[0].stamp) / cpu,
        "keyframes": estimator.num_keyframes,
        "update": np.percentile(updates, [50, 99, 100]),
        "frame": np.percentile(frames, [50, 99]),
        "marginalization": max((s for _, s in estimator.history.marginalizations), default=0.0),
        "joint": counts["landmark_offsets_joint"],
        "conservative": counts["landmark_offsets_conservative"],
        "accuracy": accuracy,
        "associated": associated,
        "mapped": len(estimator.mapped_landmarks()),
        "rmse": score.rmse,
        "false": len(score.unmatched_landmarks),
        "duplicates": len(score.duplicates),
    }


def _table(rows: list[dict]) -> list[str]:
    lines = [
        "| window s | CPU s | x real time | keyframes | update p50 / p99 / max ms "
        "| frame p50 / p99 ms | longest marginalization s | QR refactorizations "
        "| offsets joint / conservative | association | mapped | false / duplicate | map RMSE m |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        update, frame = r["update"], r["frame"]
        lines.append(
            f"| {r['window']} | {r['cpu']:.0f} | {r['speed']:.1f} | {r['keyframes']} "
            f"| {update[0]:.2f} / {update[1]:.1f} / {update[2]:.0f} "
            f"| {frame[0]:.2f} / {frame[1]:.2f} | {r['marginalization']:.2f} | {r['qr']} "
            f"| {r['joint']} / {r['conservative']} "
            f"| {100 * r['accuracy']:.2f}% of {r['associated']} | {r['mapped']} "
            f"| {r['false']} / {r['duplicates']} | {r['rmse']:.3f} |"
        )
    return lines


def report(rows: list[dict], field: list[dict], simulated: float) -> str:
    lines = [
        "# A marina of 1,000 objects",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.marina_bench` (one core). "
        + (__doc__ or "").split("\n\n")[1].replace("\n", " "),
        f"The simulation took {simulated:.0f} s and is not in the times.",
        "",
        *_table(rows),
        "",
        "iSAM2 factors with Cholesky, QR only where Cholesky cannot (docs/estimator.md, "
        '"Factorization"). With QR throughout (ef9392c), the 600 s window took 1,378 CPU s at '
        "an update p99 of 2,477 ms (max 3,525), the 60 s window 230 s at 34.7 ms (max 86).",
        "",
        "## The window's cost in accuracy: the 100-buoy field",
        "",
        "`buoy_field_scenario(100)`, the same runs and the unbounded graph (window `all`).",
        "",
        *_table(field),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--windows", type=float, nargs="+", default=[600.0, 120.0, 60.0])
    parser.add_argument("--count", type=int, default=1000)
    args = parser.parse_args()
    started = time.perf_counter()
    run, config = _simulated(args.count)
    simulated = time.perf_counter() - started
    field, field_config = _simulated(100)
    field_rows = [replay(field, field_config, window) for window in [None, *args.windows]]
    rows = []
    for window in args.windows:
        rows.append(replay(run, config, window))
        text = report(rows, field_rows, simulated)
        RESULTS.write_text(text)
        print(text, flush=True)


def _simulated(count: int):
    scenario = buoy_field_scenario(count)
    config = load_vessel(scenario.vessel)
    return Simulator(scenario, config).run(), config


if __name__ == "__main__":
    main()
