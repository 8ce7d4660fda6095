"""The dock and vessel front-ends as their own processes against a live daemon, reading files or
raw sensor data over Zenoh: their docks and buoys reach the map."""

import subprocess
import sys

import numpy as np
import pytest
import zenoh
from scipy.spatial.transform import Rotation

from frontends.clouds import read_pcd_folder, write_pcd
from frontends.sim.lidar import OS1_128, HarborScanner
from frontends.sim.scenario import WorldObject
from slam.evaluation import reframe
from slam.geodesy import Datum, LocalFrame
from tests.daemon_harness import PREFIX, DaemonProcess, run_cli, wait_until
from tests.factories import scenario, vessel
from tests.ros_factories import cdr, compressed_image, point_cloud2
from transport.ros2.sensors import CLOUD_TYPE, COMPRESSED_TYPE
from transport.service.client import SlamClient
from transport.tools.simulate import simulate
from transport.wire.raw import encode_cloud, encode_image
from transport.wire.recording import RECORDING_NAME, read_messages

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes

PIER = WorldObject(
    id="pier",
    object_class="dock_straight",
    position=(32.5, 27.8, 0.5),
    yaw_deg=20.0,
    length=24.0,
    width=3.0,
    height=1.2,
)
SPLIT = 21.0  # s into the run: navigation before, dock scans just before it, navigation after


def _mission(tmp_path, world_object):
    """A short simulated run past one object: the run, its recording, and the index of the
    first message received after SPLIT."""
    run = simulate(
        scenario(legs=scenario().legs[:2], objects=[world_object]), vessel(), tmp_path / "sim"
    )
    recording = tmp_path / "sim" / RECORDING_NAME
    received = [r for r, _ in read_messages(recording)]
    split = next(i for i, r in enumerate(received) if r - run.scenario.start_time > SPLIT)
    return run, recording, split


def _run_frontend(frontend_args, endpoint, driver, client) -> str:
    """The front-end process; with a `driver`, it reads raw data over Zenoh, which the driver
    sends once the front-end's liveliness token says it is subscribed."""
    if driver is None:
        return run_cli(*frontend_args, "--connect", endpoint)
    process = subprocess.Popen(
        [sys.executable, "-m", "transport.cli", *frontend_args, "--connect", endpoint],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        detector = "lidar_docks" if "docks" in frontend_args else "camera_objects"
        client.wait_alive(30, who=f"frontends/{detector}")
        driver(client.session)
        out, _ = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0
    return out


def _frontend_mid_run(tmp_path, recording, split, frames, frontend_args, driver=None):
    """Navigation up to `split` into a live daemon, then the front-end process (its frames are
    stamped just before the split, within the lag), then the rest of the navigation. Returns
    the map while the frames still wait in the reorder buffer, the final map, and the status."""
    received = sum(1 for _ in read_messages(recording))
    with DaemonProcess(tmp_path / "data") as daemon, SlamClient([daemon.endpoint], PREFIX) as nav:
        changes = []
        subscription = nav.subscribe_map_changes(changes.append)
        nav.publish_recording(recording, speed=40.0, stop=split)
        daemon.wait_received(split)
        out = _run_frontend(frontend_args, daemon.endpoint, driver, nav)
        assert f'"frames": {frames}' in out
        daemon.wait_received(split + frames, timeout=30)
        waiting = daemon.client.map()
        nav.publish_recording(recording, speed=40.0, start=split)
        daemon.wait_received(received + frames)
        final = daemon.client.map()
        wait_until(lambda: _changed_ids(changes) >= {lm["id"] for lm in final["landmarks"]})
        subscription.undeclare()
        _assert_pushed_live_frames(changes, waiting, frames)
        return waiting, final, daemon.client.status()


def _changed_ids(changes) -> set[int]:
    return {lm["id"] for change in changes for lm in change["landmarks"]}


def _assert_pushed_live_frames(changes, waiting, frames) -> None:
    """Every frame with a detection was pushed on slam/map/changes as it arrived, the same
    placement the map query showed for the newest."""
    pushed = [c for c in changes if c["live_detections"]]
    assert len(pushed) == frames
    newest = pushed[-1]["live_detections"]
    assert [d["position"] for d in newest] == [d["position"] for d in waiting["live_detections"]]


def _live_stamps(snapshot) -> list[float]:
    return sorted({d["stamp"] for d in snapshot["live_detections"]})


def _assert_one_near(snapshot, run, object_class, true_position, tolerance, part="landmarks"):
    found = [lm for lm in snapshot[part] if lm["class"] == object_class]
    assert len(found) == 1
    frames = LocalFrame(Datum(**snapshot["datum"])), LocalFrame(Datum(*run.scenario.datum))
    where = reframe(np.array([found[0]["position"]]), *frames)[0]
    assert np.linalg.norm(where[:2] - np.array(true_position[:2])) < tolerance


def _cloud_driver(folder, ros: bool):
    """A LiDAR driver: the scans of `folder` as asv-slam's raw clouds over Zenoh, or as a ROS 2
    driver's PointCloud2 on /points through zenoh-bridge-ros2dds (key `points`)."""

    def send(session):
        key = "points" if ros else f"{PREFIX}/raw/lidar"
        publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        for stamp, points in read_pcd_folder(folder):
            if ros:
                publisher.put(cdr(point_cloud2(stamp, "os_sensor", points), CLOUD_TYPE))
            else:
                payload, attachment = encode_cloud(stamp, "lidar", points)
                publisher.put(payload, attachment=attachment)

    return send


@pytest.mark.parametrize("source", ["files", "zenoh", "ros2"])
def test_dock_frontend_process_puts_the_pier_on_the_map(tmp_path, source):
    run, recording, split = _mission(tmp_path, PIER)
    mount = vessel().vessel.frames["lidar"]
    scanner = HarborScanner([PIER], OS1_128)
    rng = np.random.default_rng(0)
    stamps = run.scenario.start_time + SPLIT - 0.9 + 0.1 * np.arange(8)
    for stamp in stamps:
        truth = run.truth_at(np.array([stamp]))
        rotation = truth.rotation[0] @ Rotation.from_quat(mount.rotation_xyzw).as_matrix()
        position = truth.position[0] + truth.rotation[0] @ np.array(mount.translation)
        points, _ = scanner.scan(rotation, position, 0.0, rng)
        write_pcd(tmp_path / "scans", float(stamp), points)

    frontend = ["frontend", "docks", "--clouds", str(tmp_path / "scans")]
    driver = None
    if source != "files":
        stream = (
            ["--ros-clouds", "/points"] if source == "ros2" else ["--zenoh-clouds", "raw/lidar"]
        )
        frontend = ["frontend", "docks", *stream, "--max-frames", "8", "--keep", "50"]
        driver = _cloud_driver(tmp_path / "scans", ros=source == "ros2")
    waiting, snapshot, status = _frontend_mid_run(tmp_path, recording, split, 8, frontend, driver)
    assert status["estimator"]["counts"].get("features_used") == 8
    _assert_one_near(snapshot, run, "dock_straight", PIER.position, 2.0)
    # Before the graph took the scans in, the map already showed the newest one, in place.
    assert _live_stamps(waiting) == pytest.approx([stamps[-1]], abs=1e-5)
    _assert_one_near(waiting, run, "dock_straight", PIER.position, 2.0, "live_detections")


BUOY = WorldObject(
    id="buoy", object_class="buoy", position=(55.7, 22.4, 0.3), length=1.0, width=1.0
)


def _buoy_cloud(run, stamp, rng):
    """LiDAR points on the buoy and on a far quay wall, in the LiDAR frame at `stamp`."""
    mount = vessel().vessel.frames["lidar"]
    truth = run.truth_at(np.array([stamp]))
    rotation = truth.rotation[0] @ Rotation.from_quat(mount.rotation_xyzw).as_matrix()
    position = truth.position[0] + truth.rotation[0] @ np.array(mount.translation)
    buoy = np.array(BUOY.position) + rng.normal(0, 0.25, (120, 3))
    wall = np.array(BUOY.position) + np.column_stack(
        [np.full(400, 60.0), rng.uniform(-20, 20, 400), rng.uniform(-1, 3, 400)]
    )
    return (np.vstack([buoy, wall]) - position) @ rotation


def _buoy_camera_frames(tmp_path, run, stamps) -> str:
    """Grey images with the buoy's cloud 50 ms before each, and a detector whose one box is the
    buoy seen from the middle of the sequence (in letterbox pixels). Returns the model path."""
    import cv2

    from frontends.vessels import CameraCalibration
    from tests.onnx_models import constant_yolo

    calibration = CameraCalibration()
    extrinsics = calibration.extrinsics()
    rng = np.random.default_rng(2)
    (tmp_path / "images").mkdir(exist_ok=True)
    for stamp in stamps:
        image = np.full((1080, 1440, 3), 90, np.uint8)
        cv2.imwrite(str(tmp_path / "images" / f"{stamp:.6f}.png"), image)
        write_pcd(tmp_path / "clouds", float(stamp) - 0.05, _buoy_cloud(run, stamp - 0.05, rng))
    middle = _buoy_cloud(run, float(stamps[3]), rng)[:120]
    camera = middle @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    u = calibration.fx * camera[:, 0] / camera[:, 2] + calibration.cx
    v = calibration.fy * camera[:, 1] / camera[:, 2] + calibration.cy
    scale, pad = 640 / 1440, (640 - 1080 * 640 / 1440) / 2
    row = [
        (u.min() + u.max()) / 2 * scale,
        (v.min() + v.max()) / 2 * scale + pad,
        1.4 * np.ptp(u) * scale,
        1.4 * np.ptp(v) * scale,
        0.95,
        0.05,
        0.95,
    ]
    return constant_yolo(tmp_path, np.array([row], dtype=np.float32))


@pytest.mark.parametrize("source", ["files", "zenoh", "ros2"])
def test_vessel_frontend_process_puts_the_buoy_on_the_map(tmp_path, source):
    import cv2

    run, recording, split = _mission(tmp_path, BUOY)
    stamps = run.scenario.start_time + SPLIT - 0.8 + 0.1 * np.arange(6)
    model = _buoy_camera_frames(tmp_path, run, stamps)
    frontend = ["frontend", "vessels", "--model", model]
    if source == "files":
        frontend += ["--images", str(tmp_path / "images"), "--clouds", str(tmp_path / "clouds")]
        driver = None
    else:
        ros = source == "ros2"
        if ros:  # a ROS 2 camera through image_transport's compressed topic, and the LiDAR
            frontend += ["--ros-images", "/camera/compressed", "--ros-clouds", "/points"]
        else:
            frontend += ["--zenoh-images", "raw/camera", "--zenoh-clouds", "raw/lidar"]
        frontend += ["--max-frames", "6", "--keep", "50"]

        def driver(session):
            """Camera and LiDAR drivers: each image right after the cloud captured before it."""
            block = zenoh.CongestionControl.BLOCK
            keys = ("camera/compressed", "points") if ros else (f"{PREFIX}/raw/camera", None)
            images = session.declare_publisher(keys[0], congestion_control=block)
            clouds = session.declare_publisher(
                keys[1] or f"{PREFIX}/raw/lidar", congestion_control=block
            )
            for cloud_stamp, points in read_pcd_folder(tmp_path / "clouds"):
                stamp = cloud_stamp + 0.05
                image = cv2.imread(str(tmp_path / "images" / f"{stamp:.6f}.png"))
                if ros:
                    clouds.put(cdr(point_cloud2(cloud_stamp, "os_sensor", points), CLOUD_TYPE))
                    images.put(cdr(compressed_image(stamp, "camera", image), COMPRESSED_TYPE))
                    continue
                payload, attachment = encode_cloud(cloud_stamp, "lidar", points)
                clouds.put(payload, attachment=attachment)
                payload, attachment = encode_image(stamp, "camera", image)
                images.put(payload, attachment=attachment)

    waiting, snapshot, _ = _frontend_mid_run(tmp_path, recording, split, 6, frontend, driver)
    _assert_one_near(snapshot, run, "buoy", BUOY.position, 1.5)
    assert _live_stamps(waiting) == pytest.approx([stamps[-1]], abs=1e-5)
    _assert_one_near(waiting, run, "buoy", BUOY.position, 1.5, "live_detections")
