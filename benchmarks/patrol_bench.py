"""A long patrol: update time and memory of the bounded estimator hour after hour.

The `long-mission` scenario's legs (an hour) repeated to `--hours` (GPS 10 Hz, IMU 100 Hz,
AHRS 10 Hz, keyframes at least 0.3 s apart, the default 600 s window), simulated first and
then replayed into one estimator. Every hour of mission: the iSAM2 update's p50 and p99 over
the last 1,000 keyframes, the keyframes in the graph, the process's resident memory and how much
it grew since the replay began (the simulated measurements are all in memory before it; what
grows after is the estimator's), and the checkpoint the daemon would write then (the pickled
estimator, `transport.service.checkpoint`): its size and the time to write and to load it, which
is most of a restart's recovery (the rest: the messages recorded since, at most
`daemon.checkpoint_interval` of them). The checkpoints' time is not in the replay's. After the
patrol, the first hour again into an unbounded graph (no window): the trajectory's horizontal
RMSE against the truth at the end of that hour, bounded and unbounded. Also writes
benchmarks/results/patrol.png (update time and RSS against mission time).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.patrol_bench --hours 24`. Writes
benchmarks/results/patrol.md.
"""

from __future__ import annotations

import argparse
import math
import pickle
import time
from pathlib import Path

import numpy as np

from benchmarks import resident_mb
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.evaluation import trajectory_errors
from slam.geodesy import Datum, LocalFrame
from tests.factories import with_estimator
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "patrol.md"
PLOT = RESULTS.with_suffix(".png")
MARK = 3600.0  # s of mission between rows


def patrol(hours: float) -> tuple[list[dict], dict]:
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
    run = Simulator(scenario, config).run()
    measurements = run.measurements
    estimator, rows, first_hour = Estimator(config), [], None
    baseline, replay_s, began = resident_mb(), 0.0, time.perf_counter()
    first, mark = measurements[0].stamp, MARK
    for measurement in measurements:
        estimator.add(measurement)
        if measurement.stamp - first >= mark:
            replay_s += time.perf_counter() - began
            rows.append(_row(estimator, mark, baseline, replay_s))
            first_hour = first_hour or (estimator.trajectory(), estimator.local_frame)
            mark += MARK
            began = time.perf_counter()
    unbounded = _unbounded_first_hour(config, [m for m in measurements if m.stamp - first < MARK])
    accuracy = {
        name: _horizontal_rmse(*estimate, run)
        for name, estimate in (("bounded", first_hour), ("unbounded", unbounded))
    }
    return rows, accuracy


def _row(estimator: Estimator, mission_s: float, baseline_mb: float, replay_s: float) -> dict:
    recent = np.array([t.update_seconds for t in list(estimator.timings)[-1000:]]) * 1e3
    rss = resident_mb()
    started = time.perf_counter()
    checkpoint = pickle.dumps(estimator, protocol=pickle.HIGHEST_PROTOCOL)
    dumped = time.perf_counter()
    pickle.loads(checkpoint)
    loaded = time.perf_counter()
    return {
        "hours": mission_s / 3600,
        "keyframes": estimator.num_keyframes,
        "in_graph": estimator.num_keyframes - estimator.history.first_kept,
        "p50": float(np.percentile(recent, 50)),
        "p99": float(np.percentile(recent, 99)),
        "rss_mb": rss,
        "grown_mb": rss - baseline_mb,
        "checkpoint_mb": len(checkpoint) / 1e6,
        "dump_s": dumped - started,
        "load_s": loaded - dumped,
        "replay_s": replay_s,
    }


def _unbounded_first_hour(config, measurements) -> tuple[list, LocalFrame]:
    estimator = Estimator(with_estimator(config, window=None))
    for measurement in measurements:
        estimator.add(measurement)
    return estimator.trajectory(), estimator.local_frame


def _horizontal_rmse(trajectory: list, frame: LocalFrame, run) -> float:
    truth = LocalFrame(Datum(*run.scenario.datum))
    errors = trajectory_errors(trajectory, run.truth_times, run.truth_poses, frame, truth)
    return errors.horizontal_rmse


def report(rows: list[dict], accuracy: dict, hours: float) -> str:
    lines = [
        "# A long patrol, hour by hour",
        "",
        f"Command: `taskset -c 0 .venv/bin/python -m benchmarks.patrol_bench --hours {hours:g}` "
        "(one core). " + __doc__.split("\n\n")[1].replace("\n", " "),
        "",
        "| mission h | keyframes | in the graph | update p50 ms | update p99 ms | RSS MB "
        "| grown MB | checkpoint MB | write / load s | replay s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['hours']:.0f} | {row['keyframes']} | {row['in_graph']} | {row['p50']:.2f} | "
            f"{row['p99']:.2f} | {row['rss_mb']:.0f} | {row['grown_mb']:.0f} | "
            f"{row['checkpoint_mb']:.1f} | {row['dump_s']:.2f} / {row['load_s']:.2f} | "
            f"{row['replay_s']:.0f} |"
        )
    lines += [
        "",
        "The first hour's trajectory, horizontal RMSE against the truth at its end: "
        f"{accuracy['bounded']:.3f} m with the window, {accuracy['unbounded']:.3f} m unbounded.",
    ]
    return "\n".join([*lines, ""])


def plot(rows: list[dict], path: Path) -> None:
    """Update p50 / p99 and RSS against mission time."""
    import matplotlib

    matplotlib.use("Agg")  # a file, no display
    from matplotlib import pyplot

    hours = [row["hours"] for row in rows]
    figure, (updates, memory) = pyplot.subplots(2, 1, sharex=True, figsize=(7, 5))
    updates.plot(hours, [row["p50"] for row in rows], "o-", label="p50")
    updates.plot(hours, [row["p99"] for row in rows], "s-", label="p99")
    updates.set_ylabel("iSAM2 update, ms")
    updates.legend()
    memory.plot(hours, [row["rss_mb"] for row in rows], "o-")
    memory.set_ylabel("RSS, MB")
    memory.set_xlabel("mission time, h")
    figure.suptitle("patrol: the last 1,000 updates at each hour")
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    pyplot.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=12.0)
    hours = parser.parse_args().hours
    rows, accuracy = patrol(hours)
    text = report(rows, accuracy, hours)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text)
    plot(rows, PLOT)
    print(text)


if __name__ == "__main__":
    main()
