"""The README's main job, end to end: daemon and publisher processes, autopilot queries."""

import json

import pytest

from tests.factories import scenario
from transport.service.configfile import dump_toml
from transport.tools.demo import run_demo

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes


def test_demo_runs_and_reports(tmp_path):
    short = tmp_path / "short.toml"
    short.write_text(dump_toml(scenario(legs=scenario().legs[:3])))
    metrics = run_demo(str(short), tmp_path / "out", speed=40.0)
    assert metrics["horizontal_rmse_m"] < 0.5
    assert metrics["poses_received"] > 0 and not metrics["dropped"]
    assert json.loads((tmp_path / "out" / "metrics.json").read_text()) == metrics
    for picture in metrics["pictures"]:
        assert (tmp_path / "out" / picture.split("/")[-1]).stat().st_size > 1000
