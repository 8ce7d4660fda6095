"""One bad message never takes a real daemon down nor poisons it, now or after a restart: the
inputs that once did (each refused with its reason), then 1,000 fuzzed ones among valid traffic,
leave the trajectory the clean recording gives."""

import json

import numpy as np
import pytest
import zenoh

from tests import fuzz
from tests.daemon_harness import PREFIX, DaemonProcess, listen_diagnostics
from tests.factories import vessel
from transport.service.client import SlamClient
from transport.service.pacing import Pacer
from transport.tools.replay import run_recording
from transport.tools.simulate import load_scenario, simulate
from transport.wire.recording import RECORDING_NAME, read_messages
from transport.wire.schema import encode, from_measurement, key_for, to_measurements

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes

LIVE_CASES = 1_000


@pytest.fixture(scope="module")
def harbor(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim")
    scenario = load_scenario("thesis-three-docks")
    simulate(scenario.model_copy(update={"legs": scenario.legs[:2]}), vessel(), folder)
    path = folder / RECORDING_NAME
    return path, list(read_messages(path))


def _dump(message) -> dict:
    return json.loads(encode(message))


def _table(messages) -> list[tuple[str, bytes, str]]:
    """(key suffix, payload, expected reason) of each input in the issue's table."""
    half = len(messages) // 2
    imu = next(m for _, m in messages[half:] if m.schema_.startswith("asv.imu"))
    gps = next(m for _, m in messages[half:] if m.schema_.startswith("asv.gps"))
    frames = (m for _, m in messages[half:] if m.schema_.startswith("asv.feature"))
    docks = next(m for m in frames if m.features)
    one = _dump(imu)
    one["samples"] = one["samples"][:1]
    one["samples"][0]["stamp"] += 0.001  # between two valid samples: new, not a duplicate

    def imu_with(field: str, axis: int, value) -> bytes:
        sample = {**one["samples"][0], field: list(one["samples"][0][field])}
        sample[field][axis] = value
        return json.dumps({**one, "samples": [sample]}).encode()

    feature = _dump(docks)
    feature["stamp"] += 0.001
    feature["features"] = feature["features"][:1]
    feature["features"][0]["covariance"] = [[1e30, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]
    future = {**_dump(gps), "stamp": gps.stamp + 3600.0}
    return [
        ("sensors/imu", imu_with("accel", 0, 1e30), "out_of_bounds"),
        ("sensors/imu", imu_with("gyro", 2, 1e308), "out_of_bounds"),
        ("sensors/imu", imu_with("accel", 2, "1e308"), "invalid_message"),
        (key_for(docks), json.dumps(feature).encode(), "covariance_absurd"),
        ("sensors/gps", json.dumps(future).encode(), "future_timestamp"),
        (key_for(gps), encode(gps).encode(), "duplicate"),  # sent again right after itself
    ]


def _fuzzed(rng, message) -> bytes:
    measurement = to_measurements(message)[0]
    if rng.random() < 0.5:
        try:
            return encode(from_measurement(fuzz.malformed(rng, measurement))).encode()
        except ValueError:  # the schema itself would refuse it: send it as a fuzzer would
            pass
    return fuzz.malformed_payload(rng, measurement)


def _play(pub: SlamClient, items: list[tuple[float, str, bytes]]) -> None:
    publishers: dict[str, zenoh.Publisher] = {}
    pacer = Pacer(40.0)
    for received, key, payload in items:
        pacer.wait(received)
        if key not in publishers:
            schema = "application/json"
            publishers[key] = pub.session.declare_publisher(
                f"{PREFIX}/{key}",
                encoding=zenoh.Encoding(schema),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        publishers[key].put(payload)


def test_poison_inputs_and_live_fuzz_change_nothing_and_survive_a_restart(tmp_path, harbor):
    path, messages = harbor
    half = len(messages) // 2
    valid = [(r, key_for(m), encode(m).encode()) for r, m in messages]
    table = _table(messages)
    rng = np.random.default_rng(5)
    picks = set(rng.choice(np.arange(half + 1, len(messages)), LIVE_CASES, replace=False).tolist())
    second = []
    for index in range(half, len(messages)):
        second.append(valid[index])
        if index in picks:
            second.append((valid[index][0], valid[index][1], _fuzzed(rng, messages[index][1])))
    duplicate_of = next(i for i, item in enumerate(second) if item[2] == table[-1][1])
    second.insert(duplicate_of + 1, second[duplicate_of])
    sent = half + len(table) - 1 + len(second)

    data = tmp_path / "data"
    daemon = DaemonProcess(data, log_format="json")
    with daemon, SlamClient([daemon.endpoint], PREFIX) as pub:
        diagnostics, subscription = listen_diagnostics(daemon, pub)
        sent += daemon.received()  # the probes
        _play(pub, valid[:half])
        stamp = valid[half][0]
        _play(pub, [(stamp, f"{key}", payload) for key, payload, _ in table[:-1]])
        _play(pub, second)
        daemon.wait_received(sent, timeout=120)
        live = np.array(daemon.client.map(trajectory=True)["trajectory"])
        status = daemon.client.status()
        subscription.undeclare()
    reasons = [d["reason"] for d in diagnostics]
    for _, _, reason in table:
        assert reason in reasons
    assert len(diagnostics) >= len(table) + LIVE_CASES
    assert "poison" not in reasons
    assert status["daemon"]["counts"].get("refused_duplicate", 0) >= 1

    offline = run_recording(path, vessel(), flush=False).estimator
    clean = np.array([[s, *p.translation()] for s, p in offline.trajectory()])
    assert live[:, :4].shape == clean.shape
    assert np.abs(live[:, :4] - clean).max() < 1e-6

    with DaemonProcess(data) as restarted:
        restarted.wait_received(0)
        again = np.array(restarted.client.map(trajectory=True)["trajectory"])
    assert again.shape == live.shape and np.abs(again - live).max() < 1e-6
    # Every line the daemon wrote to stderr is JSON, warnings and all.
    lines = daemon.log_path.read_text().splitlines()
    assert lines and all(isinstance(json.loads(line), dict) for line in lines)
