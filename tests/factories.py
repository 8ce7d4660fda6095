"""Small synthetic scenarios and runs for tests (kept short so the suite stays quick)."""

from __future__ import annotations

from functools import cache

from frontends.sim.scenario import Leg, Scenario
from frontends.sim.simulator import SimulatedRun, Simulator
from slam.config import SlamConfig
from slam.estimator import Estimator
from slam.evaluation import TrajectoryErrors, trajectory_errors
from slam.geodesy import Datum, LocalFrame
from transport.service.configfile import load_vessel

LEGS = [
    Leg(duration=25, speed=2.0),
    Leg(duration=20, speed=2.0, yaw_rate_deg=8.0),
    Leg(duration=30, speed=2.5),
    Leg(duration=20, speed=1.5, yaw_rate_deg=-9.0),
    Leg(duration=25, speed=2.0),
]


def scenario(name: str = "test", **overrides) -> Scenario:
    # No detectors unless a test asks: these runs are about navigation, not landmarks.
    data = {"name": name, "seed": 7, "initial_heading_deg": 20.0, "legs": LEGS, "detectors": {}}
    data.update(overrides)
    return Scenario.model_validate(data)


@cache
def vessel(name: str = "nautilus") -> SlamConfig:
    return load_vessel(name)


def simulate(scn: Scenario, config: SlamConfig | None = None) -> SimulatedRun:
    return Simulator(scn, config or vessel(scn.vessel)).run()


def estimate(run: SimulatedRun, config: SlamConfig | None = None) -> Estimator:
    estimator = Estimator(config or vessel(run.scenario.vessel))
    for measurement in run.measurements:
        estimator.add(measurement)
    estimator.flush()
    return estimator


def truth_frame(run: SimulatedRun) -> LocalFrame:
    return LocalFrame(Datum(*run.scenario.datum))


def errors(estimator: Estimator, run: SimulatedRun, smoothed: bool = True) -> TrajectoryErrors:
    trajectory = estimator.trajectory() if smoothed else estimator.filtered_trajectory()
    return trajectory_errors(
        trajectory, run.truth_times, run.truth_poses, estimator.local_frame, truth_frame(run)
    )
