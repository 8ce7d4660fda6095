"""RFC 8259 on the wire: every query reply, push, recording line and log line of a daemon run,
from before its first input to the end, reads with a strict parser (NaN and Infinity refused,
as JavaScript's JSON.parse refuses them)."""

import logging

import pytest

from tests.daemon_harness import PREFIX, DaemonProcess, listen_diagnostics, wait_until
from tests.factories import harbor_with_landmarks
from transport.service.client import SlamClient
from transport.service.estimator_process import segment_paths
from transport.wire import strict_json

pytestmark = pytest.mark.processes  # processes of its own, or real-time pacing

QUERIES = ("status", "map", "obstacles", "graph", "map?trajectory=true&graph=true")


def test_the_strict_writer_writes_null_for_what_json_cannot_hold(caplog):
    with caplog.at_level(logging.ERROR):
        text = strict_json.dumps({"watermark": float("-inf"), "list": [1.0, float("nan")]})
    assert strict_json.loads(text) == {"watermark": None, "list": [1.0, None]}
    assert "$.watermark, $.list[1]" in caplog.text
    for constant in ("NaN", "Infinity", "-Infinity"):
        with pytest.raises(ValueError, match="is not JSON"):
            strict_json.loads(f'{{"x": {constant}}}')


def _replies(client: SlamClient) -> list[bytes]:
    payloads = []
    for selector in QUERIES:
        path, _, parameters = selector.partition("?")
        key = f"{PREFIX}/slam/{path}" + (f"?{parameters}" if parameters else "")
        payloads += [r.ok.payload.to_bytes() for r in client.session.get(key, timeout=10) if r.ok]
    return payloads


@pytest.mark.slow
def test_every_payload_and_line_of_a_daemon_run_is_strict_json(tmp_path):
    recording, count = harbor_with_landmarks(tmp_path / "sim")  # landmarks: map changes too
    pushed: dict[str, list[bytes]] = {}
    with (
        DaemonProcess(tmp_path / "data", log_format="json").start() as daemon,
        SlamClient([daemon.endpoint], PREFIX) as client,
    ):
        subscription = client.session.declare_subscriber(
            f"{PREFIX}/slam/**",
            lambda sample: pushed.setdefault(str(sample.key_expr), []).append(
                sample.payload.to_bytes()
            ),
        )
        before = _replies(client)  # nothing in yet: the clock has no time
        diagnostics, listening = listen_diagnostics(daemon, client)
        client.session.put(f"{PREFIX}/sensors/gps", b'{"schema": "asv.gps_fix/1", "stamp": NaN')
        client.publish_recording(recording, speed=0.0)
        daemon.wait_received(count, timeout=120)
        wait_until(lambda: diagnostics, 20, "the bad message's diagnostic")
        after = _replies(client)
        subscription.undeclare()
        listening.undeclare()
    assert len(before) == len(after) == len(QUERIES)
    assert strict_json.loads(before[0])["estimator"]["watermark"] is None
    lines = [
        line for path in segment_paths(tmp_path / "data") for line in path.read_bytes().splitlines()
    ]
    log_lines = daemon.log_path.read_bytes().splitlines()
    kinds = {key.removeprefix(f"{PREFIX}/slam/") for key in pushed}
    assert {"pose", "status", "diagnostics", "map/changes"} <= kinds
    assert len(lines) > count and log_lines
    every_push = [payload for payloads in pushed.values() for payload in payloads]
    for payload in before + after + every_push + lines + log_lines:
        strict_json.loads(payload)
    assert b"non-finite" not in daemon.log_path.read_bytes()
