"""Landmark benchmark: map and trajectory RMSE on the thesis's four experiments (simulated) next to
the thesis's method and the batch optimum; association accuracy; update time and the daemon's
result snapshot with 100 landmarks (1,000 does not finish: see the report).
Run: `taskset -c 0 .venv/bin/python -m benchmarks.landmark_bench`.
Writes benchmarks/results/landmarks.md.
"""

from __future__ import annotations

import pickle
import time
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from benchmarks.thesis_baseline import thesis_map
from frontends.sim.scenario import Leg, WorldObject
from frontends.sim.scoring import LANDMARK_SCENARIOS, association_accuracy, score_positions
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.evaluation import trajectory_errors
from slam.geodesy import Datum, LocalFrame
from slam.live import MapSender, snapshot_of
from slam.measurements import FeatureArray
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "landmarks.md"


def _estimate(config, measurements) -> tuple[Estimator, float]:
    estimator = Estimator(config)
    started = time.process_time()
    for measurement in measurements:
        estimator.add(measurement)
    estimator.flush()
    return estimator, time.process_time() - started


def _batch(estimator: Estimator):
    graph, initial = estimator.factor_graph()
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
    landmarks = {
        i: (result.atPoint3(L(i)), cov) for i, (_, cov) in estimator.mapped_landmarks().items()
    }
    trajectory = [(s, result.atPose3(X(k))) for k, s in enumerate(estimator.keyframe_stamps)]
    return landmarks, trajectory


def scenario_row(name: str) -> dict:
    scenario = load_scenario(name)
    config = load_vessel(scenario.vessel)
    run = Simulator(scenario, config).run()
    ours, cpu = _estimate(config, run.measurements)
    navigation, _ = _estimate(
        config, [m for m in run.measurements if not isinstance(m, FeatureArray)]
    )
    truth_frame = LocalFrame(Datum(*scenario.datum))

    def trajectory_rmse(estimator, trajectory):
        return trajectory_errors(
            trajectory, run.truth_times, run.truth_poses, estimator.local_frame, truth_frame
        ).horizontal_rmse

    batch_landmarks, batch_trajectory = _batch(ours)
    score = {
        "ours": score_positions(ours.mapped_landmarks(), ours.local_frame, run),
        "thesis": score_positions(
            thesis_map(navigation, run.measurements), navigation.local_frame, run
        ),
        "batch": score_positions(batch_landmarks, ours.local_frame, run),
    }
    accuracy, associated = association_accuracy(ours, run)
    return {
        "name": name,
        "map": {key: value.rmse for key, value in score.items()},
        "false": {key: len(value.unmatched_landmarks) for key, value in score.items()},
        "duplicates": {key: len(value.duplicates) for key, value in score.items()},
        "objects": len(score["ours"].expected),
        "trajectory": {
            "ours": trajectory_rmse(ours, ours.trajectory()),
            "thesis": trajectory_rmse(navigation, navigation.filtered_trajectory()),
            "batch": trajectory_rmse(ours, batch_trajectory),
        },
        "accuracy": accuracy,
        "associated": associated,
        "speed": scenario.duration / cpu,
    }


def buoy_field_scenario(count: int):
    """`count` buoys 12 m apart on a square grid, surveyed line by line (lawn-mower) at 3 m/s
    with RTK GPS, IMU, AHRS and the camera and LiDAR detectors of `cluttered-buoys`."""
    side = int(np.ceil(np.sqrt(count)))
    spacing = 12.0
    objects = [
        WorldObject(
            id=f"b{i}",
            object_class="buoy",
            length=0.8,
            width=0.8,
            position=(spacing * (i % side), spacing * (i // side) - 20.0, 0.3),
        )
        for i in range(count)
    ]
    width = spacing * side
    lines = max(1, side // 3)
    legs = []
    for line in range(lines):
        legs += [
            Leg(duration=width / 3.0, speed=3.0),
            Leg(duration=30.0, speed=1.9, yaw_rate_deg=6.0 * (1 if line % 2 == 0 else -1)),
        ]
    return load_scenario("cluttered-buoys").model_copy(
        update={"objects": objects, "legs": legs, "name": f"buoys-{count}"}
    )


MARINA_LANE = 40.0  # m between pontoons: boats on both sides and a 16 m fairway between


def moored_marina_scenario(pontoons: int, boats_per_side: int, movers: int):
    """A marina: `pontoons` low pontoons (dock_straight, 0.6 m deck) 40 m apart, each with
    `boats_per_side` boats (8 x 3 m, 1.5 m high) moored bow-in on both sides at 8 m slips, and
    `movers` vessels transiting along the fairways at 1-3.5 m/s, each setting off in turn from
    out of sight (200 m off), so what is seen of them is moving. The ASV (`thesis-moving-ship`'s
    sensors: RTK GPS, IMU, AHRS, LiDAR docks, a forward camera for buoys and vessels) runs
    every fairway at 2 m/s, turning at the ends."""
    length = 8.0 * boats_per_side
    objects = []
    for p in range(pontoons):
        y = MARINA_LANE * p
        objects.append(
            WorldObject(id=f"pontoon{p}", object_class="dock_straight", position=(0.0, y, 0.5),
                        length=length, width=3.0, height=0.6)
        )  # fmt: skip
        for side in (-1, 1):
            for b in range(boats_per_side):
                objects.append(
                    WorldObject(id=f"boat{p}.{side:+d}.{b}", object_class="vessel", yaw_deg=90.0,
                                position=(-length / 2 + 8.0 * (b + 0.5), y + 7.0 * side, 1.0),
                                length=8.0, width=3.0, height=1.5)
                )  # fmt: skip
    speed, radius = 2.0, MARINA_LANE / 2
    straight = (length + 60.0) / speed
    legs = []
    for lane in range(pontoons + 1):
        legs.append(Leg(duration=straight, speed=speed))
        if lane < pontoons:
            turn = np.degrees(speed / radius) * (1 if lane % 2 == 0 else -1)
            legs.append(Leg(duration=np.pi * radius / speed, speed=speed, yaw_rate_deg=turn))
    duration = sum(leg.duration for leg in legs)
    rng = np.random.default_rng(5)
    for k in range(movers):
        lane_y = MARINA_LANE * (k % (pontoons + 1)) - MARINA_LANE / 2 + rng.uniform(-3, 3)
        sign = 1 if k % 2 == 0 else -1
        start = (-200.0 * sign, lane_y, 1.0)
        objects.append(
            WorldObject(id=f"mover{k}", object_class="vessel", position=start,
                        length=rng.uniform(8, 20), width=3.5, height=2.5,
                        velocity=(sign * rng.uniform(1.0, 3.5), 0.0, 0.0),
                        moving_from=duration * k / max(movers, 1))
        )  # fmt: skip
    return load_scenario("thesis-moving-ship").model_copy(
        update={
            "objects": objects,
            "legs": legs,
            "false_detections": [],
            "initial_position": (-(length + 60.0) / 2, -MARINA_LANE / 2, 0.0),
            "name": f"moored-marina-{pontoons}x{2 * boats_per_side}",
        }
    )


def buoy_field(count: int) -> dict:
    """Per-keyframe update and per-frame association time with `count` buoys on the map."""
    scenario = buoy_field_scenario(count)
    config = load_vessel(scenario.vessel)
    run = Simulator(scenario, config).run()
    timings, snapshots, sender = [], {"full": [], "changes": []}, MapSender()
    estimator = Estimator(config)
    for measurement in run.measurements:
        started = time.perf_counter()
        estimator.add(measurement)
        if isinstance(measurement, FeatureArray):
            timings.append(time.perf_counter() - started)
            if estimator.initialized and len(timings) % 10 == 0:
                estimator.mapped_landmarks()  # the marginals: paid once per update either way
                snapshots["full"].append(_snapshot_seconds(estimator, None))
                snapshots["changes"].append(_snapshot_seconds(estimator, sender))
    mapped = len(estimator.mapped_landmarks())
    updates = np.array([t.update_seconds for t in estimator.timings]) * 1e3
    frames = np.array(timings) * 1e3
    return {
        "count": count,
        "mapped": mapped,
        "keyframes": estimator.num_keyframes,
        "update_p50": float(np.percentile(updates, 50)),
        "update_p99": float(np.percentile(updates, 99)),
        "frame_p50": float(np.percentile(frames, 50)),
        "frame_p99": float(np.percentile(frames, 99)),
        "snapshot_ms": float(np.median(snapshots["full"]) * 1e3),
        "changes_ms": float(np.median(snapshots["changes"]) * 1e3),
    }


def _snapshot_seconds(estimator: Estimator, sender: MapSender | None) -> float:
    """What one result snapshot costs the daemon (`transport/service/estimator_process.py`):
    taken and pickled by the estimator process, unpickled by the Zenoh-facing one; the whole
    map, or with a `sender` its changes since the last."""
    started = time.perf_counter()
    pickle.loads(pickle.dumps(snapshot_of(estimator, sender)))
    return time.perf_counter() - started


def report(rows: list[dict], fields: list[dict]) -> str:
    lines = [
        "# Landmark benchmark",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.landmark_bench` (one core).",
        "Simulated versions of the thesis's experiments (4.2.1-4.2.4) plus a buoy field.",
        "",
        "- **asv-slam**: landmarks in the iSAM2 graph (BearingRangeFactor3D), poses corrected.",
        "- **thesis**: the thesis's method (3.3.2): navigation-only poses, a detection inside a "
        "feature's 3-sigma ellipse averages the last two estimates, otherwise a new feature.",
        "- **batch**: Levenberg-Marquardt on asv-slam's final factor graph (the optimum).",
        "",
        "## Map RMSE (horizontal, m, over the static objects matched within 3 sigma)",
        "",
        "| scenario | objects | asv-slam | thesis | batch | false / duplicate (asv-slam) | "
        "false / duplicate (thesis) | goal: asv-slam <= thesis / 2 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return "\n".join(
        [*lines, *_map_rows(rows), *_trajectory_section(rows), *_field_section(fields)]
    )


def _map_rows(rows: list[dict]) -> list[str]:
    lines = []
    for row in rows:
        m, f, d = row["map"], row["false"], row["duplicates"]
        goal = "met" if m["ours"] <= 0.5 * m["thesis"] else "NOT met"
        lines.append(
            f"| {row['name']} | {row['objects']} | {m['ours']:.3f} | {m['thesis']:.3f} | "
            f"{m['batch']:.3f} | {f['ours']} / {d['ours']} | {f['thesis']} / {d['thesis']} | "
            f"{goal} |"
        )
    return lines


def _section(title: str, header: str, rows: list[str]) -> list[str]:
    columns = header.count("|") - 1
    return ["", f"## {title}", "", header, "|" + "---|" * columns, *rows]


def _trajectory_section(rows: list[dict]) -> list[str]:
    header = (
        "| scenario | asv-slam (smoothed) | thesis (navigation only) | batch | association "
        "accuracy | detections associated | speed (x real time) |"
    )
    cells = [
        f"| {row['name']} | {row['trajectory']['ours']:.3f} | {row['trajectory']['thesis']:.3f} | "
        f"{row['trajectory']['batch']:.3f} | {100 * row['accuracy']:.2f}% | {row['associated']} | "
        f"{row['speed']:.0f} |"
        for row in rows
    ]
    return _section("Trajectory RMSE (horizontal, m) and association", header, cells)


def _field_section(fields: list[dict]) -> list[str]:
    header = (
        "| buoys | mapped | keyframes | iSAM2 update p50 / p99 ms | feature frame "
        "(association + factors) p50 / p99 ms | daemon result snapshot, whole map / "
        "changes ms |"
    )
    cells = [
        f"| {f['count']} | {f['mapped']} | {f['keyframes']} | "
        f"{f['update_p50']:.2f} / {f['update_p99']:.2f} | "
        f"{f['frame_p50']:.2f} / {f['frame_p99']:.2f} | {f['snapshot_ms']:.2f} / "
        f"{f['changes_ms']:.2f} |"
        for f in fields
    ]
    lines = _section(
        "Update time with many landmarks (buoy fields, lawn-mower survey)", header, cells
    )
    lines += [
        "",
        "Daemon result snapshot: what the estimator process sends the Zenoh-facing one when "
        "the map changed (taken, pickled and unpickled; at most 25 a second; median over "
        "every 10th detection frame): the whole map as before, or its changes since the last "
        "snapshot (`slam.live.MapSender`: new, moved over 1 cm, gone), as it is now sent.",
        "",
        "The 1,000-buoy field (`buoy_field_scenario(1000)`, a 1,580 s survey) is replayed "
        "whole by `benchmarks.marina_bench` (benchmarks/results/marina.md). Until association "
        "took each landmark's marginal just after its factor and, past 150 landmarks, the "
        'conservative estimate (docs/landmarks.md, "Marginals on a large map") it did not '
        "finish: 200 s of replay reached 224 s of the mission, 161 s of it in "
        "`jointMarginalCovariance` (117 ms a call, a second at 250 s of the mission).",
        "",
    ]
    return lines


def main() -> None:
    rows = [scenario_row(name) for name in LANDMARK_SCENARIOS]
    fields = [buoy_field(100)]  # 1,000: see the note in the report
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(rows, fields))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
