"""Each sensor set of docs/estimator.md on the simulator's buoy field, scored against the truth:
the figures of the table there (tests/test_sensor_sets.py holds each to its bounds).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.sensor_sets_bench`. Writes
benchmarks/results/sensor_sets.md.
"""

from __future__ import annotations

import time
from pathlib import Path

from tests.factories import errors
from tests.sensor_sets import SETS, SensorSet, relative_drift, run_set, start_delay

RESULTS = Path(__file__).parent / "results" / "sensor_sets.md"


def row(sensor_set: SensorSet) -> str:
    started = time.perf_counter()
    run, estimator = run_set(sensor_set)
    seconds = time.perf_counter() - started
    if "gps" in sensor_set.sensors:
        result = errors(estimator, run)
        error = f"{result.horizontal_rmse:.2f} m, yaw {result.rms_yaw_deg:.1f} deg"
    else:
        error = f"{100 * relative_drift(run, estimator):.2f}% of the distance travelled"
    landmarks = estimator.status()["landmarks"].get("static", 0) if sensor_set.detections else "-"
    start = start_delay(sensor_set, run, estimator)
    return (
        f"| {sensor_set.name} | {start:.1f} s | {error} | {landmarks} | "
        f"{estimator.num_keyframes} | {seconds:.1f} s |"
    )


def main() -> None:
    lines = [
        "# Sensor sets",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.sensor_sets_bench`. Each set of "
        "docs/estimator.md on the simulator's 29-buoy field (`cluttered-buoys`, its first 120 s: "
        "a straight run, a turn and back), the sensors of the set only (`tests/sensor_sets.py`). "
        "Start: after the first fix (with GPS) or the first measurement. With GPS, horizontal "
        "RMSE and RMS yaw error in the map frame; without it the map starts at the first pose, "
        "so the error is taken with the first poses aligned, as a fraction of the distance "
        "travelled. Time: simulation and replay.",
        "",
        "| sensor set | starts after | error | static landmarks | keyframes | time |",
        "|---|---|---|---|---|---|",
        *[row(sensor_set) for sensor_set in SETS],
        "",
    ]
    RESULTS.write_text("\n".join(lines))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
