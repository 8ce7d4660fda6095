"""A marina of moored boats and movers: hundreds of vessels that never move beside a few that do.

`moored_marina_scenario(10, 12, 12)` (benchmarks/landmark_bench.py): ten pontoons 40 m apart,
240 boats moored bow-in along them, twelve vessels transiting the fairways in turn; the ASV runs
every fairway with RTK GPS, IMU, AHRS, the LiDAR dock detector and a forward camera. Simulated
once, then replayed into one estimator at a 120 s window (the moored boats are seen for a few
seconds each, from one fairway and again from the next). The baseline in the same process: the
same run with the movers taken out, so what the movers cost is the difference. Per run: CPU
time and speed against real time, the iSAM2 update's and a feature frame's p50 / p99, the static
map against the true pontoons and boats (seen at least 30 times: mapped, false, duplicate, RMSE,
by class), and the tracks against the true movers (movers seen at least 30 times, those
tracked, tracks per mover, tracks of no mover, the velocity error at each track's end).

Run: `taskset -c 0 .venv/bin/python -m benchmarks.moored_marina_bench`. Writes
benchmarks/results/moored_marina.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from benchmarks.landmark_bench import moored_marina_scenario
from benchmarks.marina_bench import timed_replay
from frontends.sim.scoring import score_map, score_tracks
from frontends.sim.simulator import Simulator
from transport.service.configfile import load_vessel

RESULTS = Path(__file__).resolve().parent / "results" / "moored_marina.md"
WINDOW = 120.0  # s


def replay(scenario, window: float = WINDOW) -> dict:
    config = load_vessel(scenario.vessel)
    run = Simulator(scenario, config).run()
    estimator, cpu, frames = timed_replay(run, config, window)
    score, tracks = score_map(estimator, run), score_tracks(estimator, run)
    classes = {o.id: o.object_class for o in scenario.objects}
    by_class = {}
    for name in ("dock_straight", "vessel"):
        ids = [i for i in classes if classes[i] == name]
        matched = sum(i in score.errors for i in ids)
        expected = sum(classes[i] == name for i in score.expected)
        by_class[name] = (matched, expected, score.rmse_of(ids))
    updates = np.array([t.update_seconds for t in estimator.timings]) * 1e3
    return {
        "name": scenario.name,
        "objects": len(scenario.objects),
        "cpu": cpu,
        "speed": scenario.duration / cpu,
        "update": np.percentile(updates, [50, 99]),
        "frame": np.percentile(frames, [50, 99]),
        "score": score,
        "by_class": by_class,
        "tracks": tracks,
    }


def _rows(results: list[tuple[str, dict]]) -> list[str]:
    lines = [
        "| run | objects | CPU s | x real time | update p50 / p99 ms | frame p50 / p99 ms "
        "| pontoons mapped, RMSE m | boats mapped, RMSE m | false / duplicate "
        "| movers tracked | tracks per mover | false tracks | velocity error median / max m/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, r in results:
        score, tracks = r["score"], r["tracks"]
        docks, boats = r["by_class"]["dock_straight"], r["by_class"]["vessel"]
        tracked = sum(1 for i in tracks.seen if i in tracks.tracked)
        per_mover = [len(ids) for ids in tracks.tracked.values()]
        errors = tracks.speed_errors
        velocity = f"{np.median(errors):.2f} / {max(errors):.2f}" if errors else "-"
        lines.append(
            f"| {label} | {r['objects']} | {r['cpu']:.0f} | {r['speed']:.1f} "
            f"| {r['update'][0]:.2f} / {r['update'][1]:.1f} "
            f"| {r['frame'][0]:.2f} / {r['frame'][1]:.2f} "
            f"| {_mapped(docks)} | {_mapped(boats)} "
            f"| {len(score.unmatched_landmarks)} / {len(score.duplicates)} "
            f"| {tracked}/{len(tracks.seen)} | {max(per_mover, default=0)} at most "
            f"| {len(tracks.false_tracks)} | {velocity} |"
        )
    return lines


def _mapped(tally: tuple[int, int, float]) -> str:
    mapped, expected, rmse = tally
    return f"{mapped}/{expected}, {rmse:.3f}" if expected else "none seen 30 times"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pontoons", type=int, default=10)
    parser.add_argument("--boats-per-side", type=int, default=12)
    parser.add_argument("--movers", type=int, default=12)
    args = parser.parse_args()
    scenario = moored_marina_scenario(args.pontoons, args.boats_per_side, args.movers)
    still = scenario.model_copy(
        update={"objects": [o for o in scenario.objects if not any(o.velocity)]}
    )
    results = [("with movers", replay(scenario)), ("baseline: movers taken out", replay(still))]
    text = "\n".join(
        [
            "# A marina of moored boats and movers",
            "",
            "Command: `taskset -c 0 .venv/bin/python -m benchmarks.moored_marina_bench` "
            "(one core). " + (__doc__ or "").split("\n\n")[1].replace("\n", " "),
            "",
            *_rows(results),
            "",
            f"Mission: {scenario.duration:.0f} s. Simulation not in the times. The simulator "
            "detects a dock at its centre, which the boats moored along a pontoon hide from "
            "the fairways; so the pontoons are not scored here (docks are: "
            "benchmarks/results/landmarks.md). Fewer boats are seen 30 times with the movers "
            "in: they hide some.",
            "",
        ]
    )
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
