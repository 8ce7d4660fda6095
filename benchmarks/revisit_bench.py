"""A landmark revisited hours later: the map keeps it, the association finds it, the pose is
corrected by it.

A square circuit (`circuit_scenario`): four sides at 2 m/s with 90-degree turns, back to where
it began after `--hours`, then on past its start. Four buoys beside the start of the first side
are seen in the first minute and again at the end, nothing else on the way (GPS 5 Hz, standard
grade; IMU 100 Hz, AHRS 10 Hz, the camera detector; the vessel's default 600 s window, so the
buoys leave the graph's window minutes after they were seen and return as summaries). GPS is
lost for the last `OUTAGE_S` s before the buoys are back in view and until they are passed, so
the revisit has to correct a dead-reckoned pose. Reported: for each buoy, the landmark its first
sightings made, the share of its revisit sightings that went to that landmark (the rest: other
landmarks or new ones, or refused as ambiguous), the landmarks within 3 m of it at the end (1:
no duplicate), its map error just before the revisit and at the end; the online horizontal pose
error just before the first revisit sighting and at the last; the replay's CPU time and the
last hour's update p99.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.revisit_bench --hours 6`. Writes
benchmarks/results/revisit.md.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from frontends.sim.scenario import Leg, Outage, WorldObject
from frontends.sim.scoring import labelled_associations
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.evaluation import reframe
from slam.geodesy import Datum, LocalFrame
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "revisit.md"
SPEED, TURN_S, TAIL_S = 2.0, 15.0, 150.0  # m/s; s per 90-degree turn at 6 deg/s; s past the start
OUTAGE_S = 90.0
BUOYS = [(30.0, 15.0), (60.0, -15.0), (90.0, 15.0), (120.0, -15.0)]  # along, across the start, m


def circuit_scenario(hours: float):
    side = (hours * 3600.0 - 4 * TURN_S) / 4
    legs = [Leg(duration=side, speed=SPEED), Leg(duration=TURN_S, speed=SPEED, yaw_rate_deg=6.0)]
    back = 4 * (side + TURN_S)
    base = load_scenario("cluttered-buoys")
    return base.model_copy(
        update={
            "name": f"circuit-{hours:g}h",
            "initial_heading_deg": 0.0,
            "legs": legs * 4 + [Leg(duration=TAIL_S, speed=SPEED)],
            "objects": [
                WorldObject(
                    id=f"start-{k}",
                    object_class="buoy",
                    position=(along, across, 0.3),
                    length=0.8,
                    width=0.8,
                )
                for k, (along, across) in enumerate(BUOYS)
            ],
            "imu": base.imu.model_copy(update={"rate": 100.0}),
            "gps": base.gps.model_copy(
                update={
                    "grade": "standard",
                    "rate": 5.0,
                    "outages": [Outage(start=back - OUTAGE_S, duration=OUTAGE_S + 100.0)],
                }
            ),
            "attitude": base.attitude.model_copy(update={"rate": 10.0}),
            "detectors": {"camera_objects": base.detectors["camera_objects"]},
        }
    )


def revisit(hours: float) -> dict:
    scenario = circuit_scenario(hours)
    config = load_vessel(scenario.vessel)
    started = time.perf_counter()
    run = Simulator(scenario, config).run()
    simulated = time.perf_counter() - started
    start = run.measurements[0].stamp
    back = start + scenario.duration - TAIL_S
    estimator = Estimator(config)
    before: dict | None = None
    online: list[tuple[float, np.ndarray]] = []
    cpu = time.process_time()
    for measurement in run.measurements:
        if before is None and measurement.stamp > back - OUTAGE_S + 60.0:
            before = estimator.mapped_landmarks()  # long after the first pass, GPS lost
        estimator.add(measurement)
        latest = estimator.latest()
        if latest is not None and latest.stamp > back - OUTAGE_S and _new(online, latest.stamp):
            online.append((latest.stamp, latest.position.copy()))
    estimator.flush()
    cpu = time.process_time() - cpu
    return {
        "hours": hours,
        "simulated_s": simulated,
        "cpu_s": cpu,
        "mission_s": scenario.duration,
        "p99": _last_hour_p99(estimator),
        "buoys": _buoys(estimator, run, before or {}, back),
        "pose": _pose_errors(estimator, run, online, back),
        "counts": dict(estimator.ledger.counts),
    }


def _new(online: list, stamp: float) -> bool:
    return not online or online[-1][0] != stamp


def _by_buoy(estimator, run, after: float = -np.inf, until: float = np.inf):
    """Buoy id -> Counter of the landmark ids its sightings went to (-1: ambiguous)."""
    out: dict[str, Counter] = defaultdict(Counter)
    for stamp, landmark, buoy in labelled_associations(estimator, run):
        if buoy is not None and after <= stamp <= until:
            out[buoy][landmark] += 1
    return out


def _buoys(estimator, run, before: dict, back: float) -> list[dict]:
    truth_frame = LocalFrame(Datum(*run.scenario.datum))
    first = _by_buoy(estimator, run, until=run.measurements[0].stamp + 600.0)
    again = _by_buoy(estimator, run, after=back - OUTAGE_S)
    mapped = estimator.mapped_landmarks()
    positions = {
        lid: reframe(np.array([p]), estimator.local_frame, truth_frame)[0]
        for lid, (p, _) in mapped.items()
    }
    rows = []
    for obj in run.scenario.objects:
        made = first[obj.id].most_common(1)[0][0] if first[obj.id] else None
        seen = sum(again[obj.id].values())
        truth = np.array(obj.position[:2])
        rows.append(
            {
                "id": obj.id,
                "landmark": made,
                "first": sum(first[obj.id].values()),
                "revisit": seen,
                "to_it": again[obj.id][made] / seen if seen and made is not None else 0.0,
                "ambiguous": again[obj.id][-1],
                "near": sum(1 for p in positions.values() if np.hypot(*(p[:2] - truth)) < 3.0),
                "before_m": _error(before.get(made), estimator, truth_frame, truth),
                "after_m": _error(mapped.get(made), estimator, truth_frame, truth),
            }
        )
    return rows


def _error(estimate, estimator, truth_frame, truth: np.ndarray) -> float:
    if estimate is None:
        return float("nan")
    here = reframe(np.array([estimate[0]]), estimator.local_frame, truth_frame)[0]
    return float(np.hypot(*(here[:2] - truth)))


def _pose_errors(estimator, run, online, back: float) -> dict:
    """The online horizontal error just before the buoys' first revisit sighting, and at the
    last estimate."""
    revisit_stamps = [s for s, _, lid in estimator.associations if s > back - OUTAGE_S and lid >= 0]
    truth_frame = LocalFrame(Datum(*run.scenario.datum))
    stamps = np.array([s for s, _ in online])
    errors = np.hypot(
        *(
            reframe(np.array([p for _, p in online]), estimator.local_frame, truth_frame)
            - run.truth_at(stamps).position
        )[:, :2].T
    )
    first = revisit_stamps[0] if revisit_stamps else stamps[-1]
    just_before = errors[stamps < first]
    return {
        "first_sighting_s": first - back,
        "before_m": float(just_before[-1]) if len(just_before) else float("nan"),
        "end_m": float(errors[-1]),
        "worst_in_outage_m": float(errors.max()),
    }


def _last_hour_p99(estimator) -> float:
    timings = list(estimator.timings)
    newest = timings[-1].stamp
    recent = [t.update_seconds for t in timings if newest - t.stamp <= 3600.0]
    return float(np.percentile(recent, 99) * 1e3)


def report(result: dict) -> str:
    hours = result["hours"]
    pose = result["pose"]
    lines = [
        f"# A landmark revisited after {hours:g} hours",
        "",
        f"Command: `taskset -c 0 .venv/bin/python -m benchmarks.revisit_bench --hours {hours:g}` "
        "(one core). " + " ".join(__doc__.split("\n\n")[1].split()),
        "",
        f"Mission {result['mission_s'] / 3600:.2f} h; simulated in {result['simulated_s']:.0f} s "
        f"(not in the replay's time); replay {result['cpu_s']:.0f} CPU s "
        f"({result['mission_s'] / result['cpu_s']:.0f}x real time); last hour's update p99 "
        f"{result['p99']:.1f} ms.",
        "",
        "| buoy | landmark | first-pass sightings | revisit sightings | to its landmark "
        "| ambiguous | landmarks within 3 m | map error before / after m |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in result["buoys"]:
        lines.append(
            f"| {row['id']} | {row['landmark']} | {row['first']} | {row['revisit']} | "
            f"{row['to_it']:.0%} | {row['ambiguous']} | {row['near']} | "
            f"{row['before_m']:.2f} / {row['after_m']:.2f} |"
        )
    lines += [
        "",
        f"Online horizontal pose error: {pose['before_m']:.2f} m just before the first revisit "
        f"sighting ({pose['first_sighting_s']:+.0f} s from the return to the start, "
        f"{OUTAGE_S:.0f} s into the GPS outage), {pose['end_m']:.2f} m at the end; "
        f"worst in the outage {pose['worst_in_outage_m']:.2f} m.",
        "",
        "Counts: "
        + ", ".join(
            f"{k} {v}"
            for k, v in sorted(result["counts"].items())
            if "detections" in k or "landmark" in k or "revisit" in k
        ),
    ]
    return "\n".join([*lines, ""])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=float, default=6.0)
    args = parser.parse_args()
    text = report(revisit(args.hours))
    RESULTS.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
