"""ROS 2 benchmark: what CDR costs beside asv-slam's own wire formats on the same data, in the
same process (decode per input message, encode per output), and the daemon's CPU at the
sustained load with every ROS 2 output and the Foxglove view on, beside the same daemon with
them off.

Run: `.venv/bin/python -m benchmarks.ros2_bench` (the codec part pinned with `taskset -c 0`
gives steadier numbers). Writes benchmarks/results/ros2.md.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from benchmarks.daemon_bench import sustained_load
from frontends.sim.lidar import OS1_128
from tests.factories import scenario, simulate, vessel
from tests.ros_factories import cdr, compressed_image, image, point_cloud2
from transport.ros2 import messages as ros2
from transport.ros2.markers import graph_markers
from transport.ros2.outputs import EVERY_OUTPUT, OUTPUT_TYPES, OdomFrame, encode_output, serialize
from transport.ros2.sensors import CLOUD_TYPE, COMPRESSED_TYPE, IMAGE_TYPE, decode_frame
from transport.service.configfile import dump_toml
from transport.service.views import ellipse
from transport.wire import raw
from transport.wire.schema import PoseMsg, decode_input, encode, from_measurement

RESULTS = Path(__file__).resolve().parent / "results" / "ros2.md"
STAMP = 1_760_000_000.0


def _per_call_us(work: Callable[[], object], seconds: float = 0.5) -> float:
    """Median of five timings of `work`, each as many calls as fit in `seconds` / 5."""
    work()
    timings = []
    for _ in range(5):
        calls, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds / 5:
            work()
            calls += 1
        timings.append((time.perf_counter() - started) / calls * 1e6)
    return float(np.median(timings))


def _input_rows() -> list[tuple[str, float, float]]:
    """(message, CDR decode us, JSON decode us) for the daemon's inputs: a measurement as ROS 2
    CDR into asv-slam messages, beside the same measurement as asv-slam JSON."""
    run = simulate(scenario(legs=scenario().legs[:1]))
    rows = []
    for name, kind, wanted in (("NavSatFix", "gps", "GpsFix"), ("Imu", "imu", "ImuSample")):
        measurement = next(m for m in run.measurements if type(m).__name__ == wanted)
        type_name, message = ros2.to_ros(measurement)
        payload = bytes(ros2.typestore().serialize_cdr(message, type_name))
        as_json = encode(from_measurement(measurement))
        rows.append(
            (
                name,
                _per_call_us(lambda p=payload, k=kind: ros2.decode(p, k, {})),
                _per_call_us(lambda j=as_json: decode_input(j)),
            )
        )
    return rows


def _raw_rows() -> list[tuple[str, float, float]]:
    """(message, CDR decode us, asv raw decode us) for the front-ends' clouds and images."""
    rng = np.random.default_rng(0)
    points = rng.uniform(-100, 100, (OS1_128.rings * OS1_128.azimuth_steps, 3))
    cloud = cdr(point_cloud2(STAMP, "lidar", points), CLOUD_TYPE)
    cloud_raw = raw.encode_cloud(STAMP, "lidar", points)
    picture = rng.integers(0, 255, (1080, 1440, 3), dtype=np.uint8)
    picture = cv2.GaussianBlur(picture, (0, 0), 3)  # a camera's image compresses; noise does not
    plain = cdr(image(STAMP, "camera", picture, "rgb8"), IMAGE_TYPE)
    jpeg = cdr(compressed_image(STAMP, "camera", picture, "jpg"), COMPRESSED_TYPE)
    png = raw.encode_image(STAMP, "camera", picture)
    return [
        (
            f"PointCloud2, OS1-128 ({len(points):,} points) / asv.point_cloud/1",
            _per_call_us(lambda: decode_frame(cloud, CLOUD_TYPE, {})),
            _per_call_us(lambda: raw.decode(*cloud_raw)),
        ),
        (
            "Image rgb8 1440x1080 / asv.image/1 (PNG)",
            _per_call_us(lambda: decode_frame(plain, IMAGE_TYPE, {})),
            _per_call_us(lambda: raw.decode(*png)),
        ),
        (
            "CompressedImage JPEG 1440x1080 / asv.image/1 (PNG)",
            _per_call_us(lambda: decode_frame(jpeg, COMPRESSED_TYPE, {})),
            _per_call_us(lambda: raw.decode(*png)),
        ),
    ]


def _pose() -> PoseMsg:
    return PoseMsg(
        stamp=STAMP,
        position=(10.0, 5.0, 0.2),
        quaternion_xyzw=(0.0, 0.0, 0.38268343, 0.92387953),
        velocity=(2.0, 0.5, 0.0),
        covariance=(np.eye(6) * 0.04).tolist(),
        keyframe=120,
        keyframe_stamp=STAMP - 0.1,
        propagated=True,
        wgs84={"latitude_deg": 41.18, "longitude_deg": -8.70, "altitude_m": 1.7},
    )


def _graph(keyframes: int, landmarks: int) -> dict:
    nodes = [
        {
            "id": f"x{k}",
            "type": "odometry",
            "stamp": STAMP + k,
            "position": [float(k), 0.0, 0.0],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
        }
        for k in range(keyframes)
    ]
    nodes += [
        {
            "id": f"l{n}",
            "type": "static_landmark",
            "class": "buoy",
            "position": [float(n), 20.0, 0.0],
            "covariance": (np.eye(3) * 0.5).tolist(),
            "ellipse": ellipse(np.eye(3) * 0.5),
        }
        for n in range(landmarks)
    ]
    edges = [
        {"from": f"x{k}", "to": f"l{k % landmarks}", "type": "odometry-static"}
        for k in range(keyframes)
    ]
    return {"schema": "asv.graph/1", "frame_id": "map", "nodes": nodes, "edges": edges}


def _output_rows() -> list[tuple[str, float, float]]:
    """(message, CDR encode us, the daemon's JSON pose encode us) for the outputs."""
    pose = _pose()
    as_json = _per_call_us(lambda: encode(pose))
    odom = OdomFrame()
    rows = [
        (
            f"{OUTPUT_TYPES[kind]}",
            _per_call_us(lambda k=kind: encode_output(pose, k, odom)),
            as_json,
        )
        for kind in ("odometry", "pose", "fix", "tf")
    ]
    graph = _graph(1000, 100)
    rows.append(
        (
            "MarkerArray, 1,000 keyframes and 100 landmarks",
            _per_call_us(lambda: serialize(graph_markers(graph), "markers"), seconds=2.0),
            as_json,
        )
    )
    return rows


def _daemon_cpu(folder: Path, seconds: float, repeats: int = 2) -> tuple[list, list]:
    """The sustained load on the daemon as configured by default and with every ROS 2 output
    (rmw_zenoh keys, the heavier convention) and the Foxglove view on, alternately `repeats`
    times: one run each varies by more than the difference."""
    config = vessel()
    outputs = EVERY_OUTPUT
    ros = config.ros2.model_copy(update={"keys": "rmw_zenoh", "outputs": outputs})
    daemon = config.daemon.model_copy(update={"foxglove_port": 0})
    path = folder / "ros2-outputs.toml"
    path.write_text(dump_toml(config.model_copy(update={"ros2": ros, "daemon": daemon})))
    off, on = [], []
    for _ in range(repeats):
        off.append(sustained_load(folder, seconds))
        on.append(sustained_load(folder, seconds, str(path)))
    return off, on


def _table(title: str, columns: str, rows, number: str) -> list[str]:
    """A section of (name, ours, theirs) rows with their ratio."""
    lines = ["", f"## {title}", "", f"| message | {columns} | ratio |", "|---|---|---|---|"]
    return lines + [f"| {n} | {a:{number}} | {b:{number}} | {a / b:.2f} |" for n, a, b in rows]


def report(inputs, raws, outputs, off: list, on: list, seconds: float) -> str:
    lines = [
        "# ROS 2 and the live view: cost",
        "",
        "`.venv/bin/python -m benchmarks.ros2_bench`. Codec times are the median of five "
        "timings in one process (microseconds per message), each beside asv-slam's own format "
        "for the same data; CDR through rosbags' typestore (pure Python).",
    ]
    lines += _table("Inputs: decode", "CDR -> asv-slam (us) | asv-slam JSON (us)", inputs, ".1f")
    lines += _table("Clouds and images: decode", "ROS 2 (us) | asv raw (us)", raws, ",.0f")
    lines += _table("Outputs: encode", "CDR (us) | the JSON pose (us)", outputs, ",.1f")
    lines += [
        "",
        f"## The daemon at the sustained load ({seconds:.0f} s of benchmarks.daemon_bench's load)",
        "",
        "Off: the default config. On: rmw_zenoh keys with Odometry, PoseWithCovarianceStamped, "
        "NavSatFix and TF at `pose_rate` (10 Hz, with attachments and liveliness tokens), the "
        "MarkerArray at `map_changes_rate`, and the Foxglove view serving (no client connected: "
        "what the daemon pays to offer it). The daemon pinned to core 0, the load on core 1; "
        "off and on alternate, twice.",
        "",
        "CPU is that of both daemon processes, in % of one core: over the first half with "
        "the autopilot subscribed to map changes only, and over the second with it also "
        "polling the map every 5 ms (as daemon_bench does).",
        "",
        "| | CPU, pushed only | CPU, polled | RSS max (MB) | queue depth max | keyframes |",
        "|---|---|---|---|---|---|",
    ]
    for name, loads in (("off", off), ("on", on)):
        for run, load in enumerate(loads, start=1):
            lines.append(
                f"| {name}, run {run} | {load['cpu_percent_push_only']:.1f} | "
                f"{load['cpu_percent_polled']:.1f} | {load['rss_mb_max']:.0f} | "
                f"{load['queue_depth_max']} | {load['keyframes']} |"
            )
    return "\n".join(lines) + "\n"


def main(seconds: float = 50.0) -> None:
    inputs, raws, outputs = _input_rows(), _raw_rows(), _output_rows()
    with tempfile.TemporaryDirectory() as folder:
        off, on = _daemon_cpu(Path(folder), seconds)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(inputs, raws, outputs, off, on, seconds))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
