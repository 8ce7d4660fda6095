"""`slam simulate` + `slam replay` reproduce the in-process result; config handling."""

import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from slam.errors import ConfigError
from slam.evaluation import interpolate_poses, reframe
from slam.geodesy import Datum, LocalFrame
from slam.measurements import GpsFix
from tests.factories import estimate, scenario, simulate
from transport.cli.main import main
from transport.service.config import ServiceConfig
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario, scenario_names
from transport.wire.recording import RECORDING_NAME, read_messages, write_measurements
from transport.wire.tum import read_tum

pytestmark = pytest.mark.processes  # processes of its own, or real-time pacing

STABLE_SCENARIOS = {
    "open-water",
    "gps-outage",
    "gps-multipath",
    "long-mission",
    "thesis-manual-L",
    "thesis-three-docks",
    "thesis-moving-ship",
    "thesis-atlantis",
    "cluttered-buoys",
}


def test_replay_reproduces_in_process(tmp_path):
    scn = scenario(legs=scenario().legs[:3])
    scenario_file = tmp_path / "scn.toml"
    from transport.service.configfile import dump_toml

    scenario_file.write_text(dump_toml(scn))
    assert main(["simulate", str(scenario_file), "--out", str(tmp_path / "sim")]) == 0
    for name in (RECORDING_NAME, "ground_truth.tum", "ground_truth_map.json"):
        assert (tmp_path / "sim" / name).stat().st_size > 0
    assert (
        main(["replay", str(tmp_path / "sim" / RECORDING_NAME), "--out", str(tmp_path / "out")])
        == 0
    )
    stamps, poses = read_tum(tmp_path / "out" / "trajectory.tum")
    in_process = estimate(simulate(scn)).trajectory()
    assert len(poses) == len(in_process)
    assert np.allclose(stamps, [s for s, _ in in_process], atol=1e-6)
    gaps = [
        np.linalg.norm(p.translation() - q.translation())
        for p, (_, q) in zip(poses, in_process, strict=True)
    ]
    assert max(gaps) < 1e-5
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["keyframes"] == len(in_process)
    assert summary["status"]["mode"] == "attitude+gps+imu"
    effective = ServiceConfig.model_validate(
        tomllib.loads((tmp_path / "out" / "config.toml").read_text())
    )
    assert effective == load_vessel("nautilus")


def test_recording_batches_imu_and_round_trips(tmp_path):
    run = simulate(scenario(legs=scenario().legs[:1]))
    from transport.wire.recording import write_measurements

    lines = write_measurements(tmp_path / "r.jsonl", "nautilus", run.measurements)
    messages = list(read_messages(tmp_path / "r.jsonl"))
    assert len(messages) == lines < len(run.measurements)
    from transport.wire.schema import to_measurements

    decoded = [m for _, msg in messages for m in to_measurements(msg)]
    assert len(decoded) == len(run.measurements)
    assert sorted(m.stamp for m in decoded) == sorted(m.stamp for m in run.measurements)


def test_torn_last_line_is_ignored(tmp_path):
    run = simulate(scenario(legs=scenario().legs[:1]))
    from transport.wire.recording import write_measurements

    write_measurements(tmp_path / "r.jsonl", "nautilus", run.measurements[:500])
    complete = len(list(read_messages(tmp_path / "r.jsonl")))
    with (tmp_path / "r.jsonl").open("a") as file:
        file.write('{"key":"sensors/gps","received":1.0,"mess')
    assert len(list(read_messages(tmp_path / "r.jsonl"))) == complete


def test_all_stable_scenarios_exist_and_load():
    assert set(scenario_names()) >= STABLE_SCENARIOS
    for name in STABLE_SCENARIOS:
        scn = load_scenario(name)
        load_vessel(scn.vessel)
    assert load_scenario("long-mission").duration == 3600


def test_default_config_dump_round_trips():
    out = subprocess.run(
        [sys.executable, "-m", "transport.cli", "config", "--default"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert ServiceConfig.model_validate(tomllib.loads(out)) == ServiceConfig()


def test_unknown_config_key_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[estimator]\nlagg = 2.0\n")
    with pytest.raises(ConfigError, match=r"estimator\.lagg"):
        load_vessel(bad)
    assert main(["config", "--vessel", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("slam: error:")


def test_sensor_frame_must_exist(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[gps]\nframe_id = "nowhere"\n')
    with pytest.raises(ConfigError, match="nowhere"):
        load_vessel(bad)


def test_replay_writes_the_trajectory_at_every_fix(tmp_path):
    """Keyframes sit on a subset of a 10 Hz receiver's fixes; compared with a reference at the
    fixes' own stamps, the trajectory must be there too (not only at keyframes)."""
    run = simulate(scenario(legs=scenario().legs[:1]))
    path = tmp_path / "recording.jsonl"
    write_measurements(path, "nautilus", run.measurements)
    command = ["replay", str(path), "--out", str(tmp_path / "out"), "--at-fixes"]
    assert main(command) == 0
    stamps, poses = read_tum(tmp_path / "out" / "trajectory_at_fixes.tum")
    keyframes, _ = read_tum(tmp_path / "out" / "trajectory.tum")
    fixes = [m.stamp for m in run.measurements if isinstance(m, GpsFix)]
    assert len(stamps) > 2 * len(keyframes)  # 10 Hz fixes, keyframes every 0.5 s or so
    assert set(np.round(stamps, 6)) <= set(np.round(fixes, 6))
    truth, _ = interpolate_poses(run.truth_times, run.truth_poses, np.asarray(stamps))
    frame = LocalFrame(Datum(*run.scenario.datum))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    own = LocalFrame(Datum(**summary["datum"]))
    ours = reframe(np.array([p.translation() for p in poses]), own, frame)
    assert np.sqrt(np.mean(np.sum((ours[:, :2] - truth[:, :2]) ** 2, axis=1))) < 1.0
