"""The live view: a Foxglove WebSocket client (the protocol Foxglove speaks) subscribes to a
running daemon's scene, pose, fix and status, and decodes them with the schemas the server
advertised."""

import base64
import json
import struct
import time

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from websockets.sync.client import connect

from tests.daemon_harness import DaemonProcess, wait_until
from tests.factories import harbor_with_landmarks, vessel
from transport.service.client import SlamClient
from transport.service.configfile import dump_toml
from transport.view.live_view import COLORS

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # a real daemon process
TOPICS = ("/slam/scene", "/slam/pose", "/slam/fix", "/slam/status")
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk's server speaks (and the Foxglove app asks)
MESSAGE_DATA = 0x01  # the protocol's binary opcode of a subscribed message


class FoxgloveClient:
    """Subscribes to topics as Foxglove does; decodes protobuf payloads from the advertised
    FileDescriptorSet and JSON ones as JSON."""

    def __init__(self, socket) -> None:
        self.socket = socket
        self.channels: dict[str, dict] = {}
        self.decoders: dict[int, tuple[str, object]] = {}

    def subscribe(self, topics) -> None:
        while set(topics) - set(self.channels):
            message = json.loads(self.socket.recv(timeout=10))
            if message["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in message["channels"]})
        subscriptions = []
        for number, topic in enumerate(topics, start=1):
            channel = self.channels[topic]
            subscriptions.append({"id": number, "channelId": channel["id"]})
            self.decoders[number] = (topic, _decoder(channel))
        self.socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive(self, received: dict[str, list], duration: float = 0.5) -> None:
        """What arrives within `duration` s, decoded, appended per topic."""
        deadline = time.monotonic() + duration
        while (left := deadline - time.monotonic()) > 0:
            try:
                frame = self.socket.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
                topic, decode = self.decoders[subscription]
                received.setdefault(topic, []).append(decode(frame[13:]))


def _decoder(channel: dict):
    if channel["encoding"] == "json":
        return json.loads
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    message = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return message.FromString


def _rgba(color) -> tuple:
    return pytest.approx((color.r, color.g, color.b, color.a), abs=1e-6)


def test_foxglove_client_sees_the_map_and_the_pose_of_a_running_daemon(tmp_path):
    recording, count = harbor_with_landmarks(tmp_path / "sim")
    config = vessel()
    config = config.model_copy(
        update={"daemon": config.daemon.model_copy(update={"foxglove_port": 0, "view_mcap": True})}
    )
    path = tmp_path / "view.toml"
    path.write_text(dump_toml(config))
    received: dict[str, list] = {}
    with (
        DaemonProcess(tmp_path / "data", config=str(path)).start() as daemon,
        SlamClient([daemon.endpoint], config.daemon.prefix) as client,
        connect(_view_url(daemon), subprotocols=[SUBPROTOCOL], open_timeout=10) as socket,
    ):
        viewer = FoxgloveClient(socket)
        viewer.subscribe(TOPICS)
        client.publish_recording(recording, speed=0.0)
        daemon.wait_received(count, timeout=120)
        snapshot = daemon.client.map()
        pose = daemon.client.pose()

        def caught_up() -> bool:
            viewer.receive(received, 0.2)
            scenes = received.get("/slam/scene", [])
            return bool(scenes) and _keyframes_in(scenes[-1]) == snapshot["keyframes"]

        wait_until(caught_up, 30, "the scene of the final map")
        viewer.receive(received, 0.5)  # a few more poses at pose_rate
    in_view = received["/slam/pose"][-1]
    assert in_view.frame_id == "map"
    position = in_view.pose.position
    assert [position.x, position.y, position.z] == pytest.approx(pose.position, abs=1e-6)
    fix = received["/slam/fix"][-1]
    assert fix.latitude == pytest.approx(pose.wgs84["latitude_deg"], abs=1e-9)
    assert received["/slam/status"][-1]["schema"] == "asv.status/1"
    _assert_scene_is_the_map(received["/slam/scene"][-1], snapshot)
    # The same channels, recorded by the daemon as MCAP, as Foxglove would open the file.
    (recorded,) = (tmp_path / "data").glob("view-*.mcap")
    last = _last_messages(recorded)
    assert set(TOPICS) <= set(last)
    _assert_scene_is_the_map(last["/slam/scene"], snapshot)


def _last_messages(path) -> dict:
    """Each channel's last message of an MCAP file, decoded with the schema recorded with it."""
    last = {}
    with path.open("rb") as file:
        reader = make_reader(file)
        for schema, channel, message in reader.iter_messages():
            description = {
                "encoding": channel.message_encoding,
                "schemaEncoding": schema.encoding if schema else "",
                "schemaName": schema.name if schema else "",
                "schema": base64.b64encode(schema.data).decode() if schema else "",
            }
            last[channel.topic] = _decoder(description)(message.data)
    return last


def _view_url(daemon) -> str:
    """Where the daemon serves the view: its status says (it took a free port)."""
    url = daemon.client.status()["daemon"]["live_view"]
    assert url.startswith("ws://127.0.0.1:")
    return url


def _keyframes_in(scene) -> int:
    paths = [e for e in scene.entities if e.id == "keyframes"]
    return len(paths[0].lines[0].points) if paths and paths[0].lines else 0


def _assert_scene_is_the_map(scene, snapshot) -> None:
    assert scene.deletions[0].type == 1  # ALL: the scene is replaced whole
    entities = {e.id: e for e in scene.entities}
    assert snapshot["landmarks"]
    for landmark in snapshot["landmarks"]:
        entity = entities[f"landmark/{landmark['id']}"]
        body, ellipse = entity.spheres
        where = [body.pose.position.x, body.pose.position.y, body.pose.position.z]
        assert where == pytest.approx(landmark["position"], abs=1e-6)
        assert _rgba(body.color) == COLORS["static" if landmark["state"] == "static" else "moving"]
        sigmas = np.sqrt(np.linalg.eigvalsh(np.array(landmark["covariance"])[:2, :2]))
        assert sorted([ellipse.size.x, ellipse.size.y]) == pytest.approx(6 * sigmas, rel=1e-6)
        assert entity.texts[0].text == f"{landmark['class']} #{landmark['id']}"
    path = entities["keyframes"]
    assert _rgba(path.lines[0].color) == COLORS["path"]
    assert path.arrows and _rgba(path.arrows[0].color) == COLORS["odometry"]
