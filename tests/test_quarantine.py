"""A measurement that broke processing is quarantined beside the recording, and recovery skips
it: the rebuilt state is the one without it, on every restart."""

import numpy as np

from slam.estimator import Estimator
from slam.measurements import Attitude
from slam.sensors.attitude import AttitudeSensor
from slam.validation import POISON
from tests.factories import scenario, simulate, vessel
from transport.service.estimator_process import recover
from transport.service.quarantine import QUARANTINE_NAME, Quarantine
from transport.wire.recording import write_measurements


class _FaultyAttitude(AttitudeSensor):
    """An AHRS module with a bug that one message triggers."""

    fault_at = 0.0

    def process(self, attitude, context) -> None:
        if attitude.stamp == self.fault_at:
            raise ZeroDivisionError("division by zero")
        super().process(attitude, context)


def _trajectory(estimator: Estimator) -> np.ndarray:
    return np.array([pose.translation() for _, pose in estimator.trajectory()])


def test_poison_is_quarantined_and_skipped_on_recovery(tmp_path):
    run = simulate(scenario(legs=scenario().legs[:1]))
    attitudes = [m for m in run.measurements if isinstance(m, Attitude)]
    poison = attitudes[len(attitudes) // 2]
    write_measurements(tmp_path / "recording-000001.jsonl", "nautilus", run.measurements)

    first = Estimator(vessel())
    faulty = _FaultyAttitude(first.config, first.frames, first.graph)
    faulty.fault_at = poison.stamp
    first.sensors[Attitude] = faulty
    quarantine = Quarantine(tmp_path)
    recover(first, tmp_path, quarantine)
    for decision in first.ledger.decisions:
        if decision.reason == POISON:
            quarantine.add(decision)
    assert len(quarantine) == 1 and (tmp_path / QUARANTINE_NAME).exists()

    restarted = Estimator(vessel())  # no fault: only the quarantine keeps the message out
    reloaded = Quarantine(tmp_path)
    recover(restarted, tmp_path, reloaded)
    assert reloaded.holds(poison) and POISON not in restarted.ledger.refusals

    without = Estimator(vessel())
    for measurement in run.measurements:
        if measurement is not poison:
            without.add(measurement)
    np.testing.assert_array_equal(_trajectory(restarted), _trajectory(without))
    assert restarted.ledger.counts["attitude_queued"] == without.ledger.counts["attitude_queued"]
