"""A long patrol: update time and memory of the bounded estimator hour after hour.

The `long-mission` scenario's legs (an hour) repeated to `--hours` (GPS 10 Hz, IMU 100 Hz,
AHRS 10 Hz, keyframes at least 0.3 s apart, the default 600 s window), simulated first and
then replayed into one estimator. Every hour of mission: the iSAM2 update's p50 and p99 over
the last 1,000 keyframes, the keyframes in the graph, and the process's resident memory grown
since the replay began (the simulated measurements are all in memory before it; what grows
after is the estimator's).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.patrol_bench --hours 12`. Writes
benchmarks/results/patrol.md.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np

from benchmarks import resident_mb
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "patrol.md"
MARK = 3600.0  # s of mission between rows


def patrol(hours: float) -> list[dict]:
    scenario = load_scenario("long-mission")
    repeats = max(1, math.ceil(hours * 3600 / sum(leg.duration for leg in scenario.legs)))
    scenario = scenario.model_copy(
        update={
            "gps": scenario.gps.model_copy(update={"rate": 10.0}),
            "legs": scenario.legs * repeats,
        }
    )
    config = load_vessel(scenario.vessel).model_copy(deep=True)
    config.estimator.keyframes.min_interval = 0.3
    measurements = Simulator(scenario, config).run().measurements
    estimator, rows = Estimator(config), []
    baseline, started = resident_mb(), time.perf_counter()
    first, mark = measurements[0].stamp, MARK
    for measurement in measurements:
        estimator.add(measurement)
        if measurement.stamp - first >= mark:
            rows.append(_row(estimator, mark, resident_mb() - baseline, started))
            mark += MARK
    return rows


def _row(estimator: Estimator, mission_s: float, grown_mb: float, started: float) -> dict:
    recent = np.array([t.update_seconds for t in list(estimator.timings)[-1000:]]) * 1e3
    return {
        "hours": mission_s / 3600,
        "keyframes": estimator.num_keyframes,
        "in_graph": estimator.num_keyframes - estimator.history.first_kept,
        "p50": float(np.percentile(recent, 50)),
        "p99": float(np.percentile(recent, 99)),
        "grown_mb": grown_mb,
        "replay_s": time.perf_counter() - started,
    }


def report(rows: list[dict], hours: float) -> str:
    lines = [
        "# A long patrol, hour by hour",
        "",
        f"Command: `taskset -c 0 .venv/bin/python -m benchmarks.patrol_bench --hours {hours:g}` "
        "(one core). " + __doc__.split("\n\n")[1].replace("\n", " "),
        "",
        "| mission h | keyframes | in the graph | update p50 ms | update p99 ms | memory grown MB "
        "| replay s |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['hours']:.0f} | {row['keyframes']} | {row['in_graph']} | {row['p50']:.2f} | "
            f"{row['p99']:.2f} | {row['grown_mb']:.0f} | {row['replay_s']:.0f} |"
        )
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=12.0)
    hours = parser.parse_args().hours
    text = report(patrol(hours), hours)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
