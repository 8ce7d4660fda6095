"""Crash consistency, the short run (benchmarks/reliability_bench.py runs 20 kills of each):
kill -9 of the daemon, and of its estimator process, at random points of a publish."""

import pytest

from benchmarks import reliability_bench as bench

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes, restarted


@pytest.fixture(scope="module")
def harbor(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim")
    recording, count = bench.harbor_recording(folder)
    return recording, count, bench.reference_trajectory(recording)


@pytest.mark.parametrize("target", ["daemon", "estimator"])
def test_kill_9_at_random_points_loses_nothing(tmp_path, harbor, target):
    recording, count, reference = harbor
    runs = {"daemon": bench.kill_daemon_runs, "estimator": bench.kill_estimator_runs}
    run = runs[target](tmp_path, recording, count, kills=3, seed=7)
    assert run["lost"] == 0
    assert bench.difference_mm(run["final"], reference) < 1.0
    # Recovery started from a checkpoint, not from the first message.
    # Each restart after the first kill started from a checkpoint: it replayed only part of
    # what had been taken (the first kill may come before the first checkpoint).
    assert all(
        replayed < taken
        for replayed, taken in list(zip(run["replayed"], run["published"], strict=True))[1:]
    )
