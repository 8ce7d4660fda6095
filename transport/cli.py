"""The `slam` command. Each verb wraps a reusable function; errors become one line on stderr."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table
from scipy.spatial.transform import Rotation

from frontends.clouds import read_pcd_folder
from frontends.docks import DockDetector, DockDetectorConfig
from frontends.gps import run_gps
from frontends.imu import ImuCsvParser, run_imu
from frontends.nmea import NmeaAssembler
from frontends.sources import open_source
from frontends.vessels import CameraCalibration, DepthFusion, VesselDetector, VesselDetectorConfig
from slam.config import SlamConfig
from slam.errors import SlamError
from slam.evaluation import reframe, trajectory_errors
from slam.geodesy import Datum, LocalFrame
from slam.measurements import FeatureArray
from transport.client import SlamClient
from transport.configfile import dump_toml, load_scenario, load_vessel, scenario_names
from transport.daemon import Daemon
from transport.demo import run_demo
from transport.recording import RecordingWriter, read_header
from transport.render import render_map
from transport.replay import replay
from transport.schema import Message, batch_imu, encode, from_measurement, key_for
from transport.simulate import simulate
from transport.tum import read_tum

log = logging.getLogger("slam")


def _config_command(args: argparse.Namespace) -> None:
    config = SlamConfig() if args.default else load_vessel(args.vessel)
    sys.stdout.write(dump_toml(config))


def _simulate_command(args: argparse.Namespace) -> None:
    scenario = load_scenario(args.scenario)
    vessel = load_vessel(args.vessel or scenario.vessel)
    run = simulate(scenario, vessel, Path(args.out))
    print(
        f"{scenario.name}: {len(run.measurements)} measurements, {scenario.duration:.0f} s "
        f"-> {args.out}"
    )


def _replay_command(args: argparse.Namespace) -> None:
    recording = Path(args.recording)
    config = load_vessel(args.config or read_header(recording)["vessel"])
    result = replay(recording, config, Path(args.out), flush=not args.no_flush)
    timings = result.summary["timings"]
    print(
        f"{result.estimator.num_keyframes} keyframes, "
        f"{len(result.summary['refusals'])} refusals, "
        f"{timings['speed_vs_real_time']:.1f}x real time -> {args.out}"
    )


def evaluate_folder(run_dir: Path) -> dict:
    """Errors of a replay (trajectory.tum, filtered.tum, summary.json) against the simulator's
    ground truth (ground_truth.tum, ground_truth_map.json) in the same folder."""
    truth_stamps, truth_poses = read_tum(run_dir / "ground_truth.tum")
    truth_datum = json.loads((run_dir / "ground_truth_map.json").read_text())["datum"]
    estimate_datum = json.loads((run_dir / "summary.json").read_text())["datum"]
    truth_frame, estimate_frame = (
        LocalFrame(Datum(**truth_datum)),
        LocalFrame(Datum(**estimate_datum)),
    )
    result = {}
    for name in ("trajectory", "filtered"):
        stamps, poses = read_tum(run_dir / f"{name}.tum")
        errors = trajectory_errors(
            list(zip(stamps, poses, strict=True)),
            truth_stamps,
            truth_poses,
            estimate_frame,
            truth_frame,
        )
        result[name] = {
            "horizontal_rmse": errors.horizontal_rmse,
            "rmse_3d": errors.rmse_3d,
            "max_yaw_error_deg": errors.max_yaw_deg,
        }
    return result


def _demo_command(args: argparse.Namespace) -> None:
    out = Path(args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}-{args.scenario}")
    run_demo(args.scenario, out, args.speed)


def _render_command(args: argparse.Namespace) -> None:
    snapshot = json.loads(Path(args.map).read_text())
    truth_xy = truth_objects = None
    if args.truth:
        truth = json.loads(Path(args.truth).read_text())
        frames = LocalFrame(Datum(**truth["datum"])), LocalFrame(Datum(**snapshot["datum"]))
        truth_objects = [
            {**obj, "position": reframe(np.array([obj["position"]]), *frames)[0].tolist()}
            for obj in truth["objects"]
        ]
        tum = Path(args.truth).with_name("ground_truth.tum")
        if tum.exists():
            _, poses = read_tum(tum)
            positions = np.array([p.translation() for p in poses[::10]])
            truth_xy = reframe(positions, *frames)[:, :2]
    written = render_map(snapshot, Path(args.out), truth_xy, truth_objects=truth_objects)
    print("wrote " + ", ".join(str(p) for p in written))


@contextlib.contextmanager
def _frontend_output(args: argparse.Namespace, config: SlamConfig):
    """Where a front-end's messages go: a recording (`--record`) or the daemon over Zenoh.
    Yields (emit, client); client is None when recording."""
    if getattr(args, "record", None):
        with RecordingWriter(Path(args.record), config.vessel.name) as writer:
            yield (lambda message: writer.write(message, received=time.time())), None
        return
    with SlamClient(args.connect, config.daemon.prefix) as client:
        client.wait_alive(args.timeout)
        publishers: dict = {}

        def emit(message: Message) -> None:
            key = key_for(message)
            if key not in publishers:
                publishers[key] = client.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))

        yield emit, client


def _gps_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    assembler = NmeaAssembler(frame_id=config.gps.frame_id, uere=args.uere)
    lines = open_source(args.source, timeout=args.idle_timeout)
    with _frontend_output(args, config) as (emit, _):
        run_gps(lines, lambda fix: emit(from_measurement(fix)), assembler)
    print(json.dumps({"counts": dict(assembler.counts), "covariance": dict(assembler.sources)}))


def _imu_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    parser = ImuCsvParser(frame_id=config.imu.frame_id, attitude_rate=args.attitude_rate)
    lines = open_source(args.source, timeout=args.idle_timeout)
    with _frontend_output(args, config) as (emit, _):
        run_imu(
            lines,
            lambda samples: emit(batch_imu(samples)),
            lambda attitude: emit(from_measurement(attitude)),
            parser,
            batch=args.batch,
        )
    print(json.dumps({"counts": dict(parser.counts)}))


def _docks_command(args: argparse.Namespace) -> None:
    """Dock detector over a folder of `<stamp>.pcd` scans, features to the daemon or a file."""
    config = load_vessel(args.config)
    detector = DockDetector(DockDetectorConfig(noise_sigma=args.noise_sigma))
    frame_id = config.detectors[args.detector].frame_id
    sent = 0
    with _frontend_output(args, config) as (emit, _):
        for stamp, points in read_pcd_folder(Path(args.clouds)):
            features = tuple(detector.detect(points, args.roll, args.pitch))
            emit(from_measurement(FeatureArray(stamp, args.detector, frame_id, features)))
            sent += 1
    print(json.dumps({"frames": sent}))


def _vessels_command(args: argparse.Namespace) -> None:
    """Camera detector over `<stamp>.png` images with `<stamp>.pcd` clouds nearest in time."""
    config = load_vessel(args.config)
    detector_config = VesselDetectorConfig(class_names=args.classes.split(","))
    detector = VesselDetector(args.model, detector_config)
    fusion = DepthFusion(CameraCalibration(), detector_config)
    clouds = list(read_pcd_folder(Path(args.clouds)))
    frame_id = config.detectors[args.detector].frame_id
    lidar_to_base = config.vessel.frames["lidar"]
    latest_pose: list = []

    def ego_motion(t_from: float, t_to: float) -> np.ndarray:
        """Constant-velocity motion of the LiDAR between the two times, from the daemon's pose."""
        motion = np.eye(4)
        if latest_pose:
            pose = latest_pose[-1]
            x, y, z, w = pose.quaternion_xyzw
            base = Rotation.from_quat([x, y, z, w]).as_matrix()
            mount = Rotation.from_quat(lidar_to_base.rotation_xyzw).as_matrix()
            velocity_lidar = (base @ mount).T @ np.array(pose.velocity)
            motion[:3, 3] = -velocity_lidar * (t_to - t_from)
        return motion

    def arrays():
        for path in sorted(Path(args.images).glob("*.png"), key=lambda p: float(p.stem)):
            stamp = float(path.stem)
            cloud_stamp, cloud = min(clouds, key=lambda c: abs(c[0] - stamp))
            boxes = detector.detect(cv2.imread(str(path)))
            features = fusion.fuse(boxes, cloud, stamp, cloud_stamp, ego_motion)
            yield FeatureArray(stamp, args.detector, frame_id, tuple(features))

    sent = 0
    with _frontend_output(args, config) as (emit, client):
        subscription = client.subscribe_pose(latest_pose.append)
        for array in arrays():
            emit(from_measurement(array))
            sent += 1
        subscription.undeclare()
    print(json.dumps({"frames": sent}))


def _run_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    if args.listen:
        config.zenoh.listen = [args.listen]
    daemon = Daemon(config, Path(args.data_dir) if args.data_dir else None)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    daemon.recover()
    daemon.run(stop)


def _query_command(args: argparse.Namespace) -> None:
    with SlamClient(args.connect, args.prefix) as client:
        client.wait_alive(args.timeout)
        parameters = args.parameters or ""
        result = client.query(args.what, parameters, timeout=args.timeout)
    if args.json:
        print(json.dumps(result, indent=2))
        return
    Console().print(_summary_table(args.what, result))


def _summary_table(what: str, result: dict) -> Table:
    table = Table(title=f"slam/{what}")
    table.add_column("field")
    table.add_column("value")
    pose = result if what == "pose" else result.get("pose")
    if isinstance(pose, dict) and "position" in pose:
        table.add_row("position (map, m)", ", ".join(f"{v:.2f}" for v in pose["position"]))
        sigma = [pose["covariance"][i][i] ** 0.5 for i in range(3)]
        table.add_row("sigma (m)", ", ".join(f"{v:.2f}" for v in sigma))
        if "wgs84" in pose:
            table.add_row(
                "WGS84",
                f"{pose['wgs84']['latitude_deg']:.7f}, {pose['wgs84']['longitude_deg']:.7f}",
            )
    for key, value in result.items():
        if key not in ("pose", "position", "covariance", "wgs84", "utm", "trajectory"):
            table.add_row(key, json.dumps(value)[:120])
    return table


def _publish_command(args: argparse.Namespace) -> None:
    with SlamClient(args.connect, args.prefix) as client:
        client.wait_alive(args.timeout)
        sent = client.publish_recording(Path(args.recording), speed=args.speed)
    print(f"published {sent} messages")


def _add_client_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        help="daemon endpoint (default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--prefix", default="asv/nautilus")
    parser.add_argument("--timeout", type=float, default=10.0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slam", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    verbs = parser.add_subparsers(dest="verb", required=True)

    config = verbs.add_parser("config", help="print a vessel's effective config as TOML")
    which = config.add_mutually_exclusive_group(required=True)
    which.add_argument("--default", action="store_true", help="the built-in defaults")
    which.add_argument("--vessel", help="a vessel name from configs/vessels/ or a TOML path")
    config.set_defaults(run=_config_command)

    sim = verbs.add_parser("simulate", help="write a simulated scenario's recording and truth")
    sim.add_argument("scenario", help=f"one of {', '.join(scenario_names())} or a TOML path")
    sim.add_argument("--out", required=True)
    sim.add_argument("--vessel", help="override the scenario's vessel config")
    sim.set_defaults(run=_simulate_command)

    rep = verbs.add_parser("replay", help="run a recording through the estimator offline")
    rep.add_argument("recording")
    rep.add_argument("--out", required=True)
    rep.add_argument("--config", help="vessel config (default: the recording's vessel)")
    rep.add_argument(
        "--no-flush",
        action="store_true",
        help="stop where a live daemon would be (last lag seconds unprocessed)",
    )
    rep.set_defaults(run=_replay_command)

    render = verbs.add_parser("render", help="draw a map.json to PNG and SVG")
    render.add_argument("map")
    render.add_argument("--out", required=True, help="output path (suffix replaced)")
    render.add_argument("--truth", help="ground_truth_map.json to overlay (and its .tum beside)")
    render.set_defaults(run=_render_command)

    frontend = verbs.add_parser("frontend", help="run a sensor front-end")
    kinds = frontend.add_subparsers(dest="frontend", required=True)
    gps = kinds.add_parser("gps", help="NMEA 0183 receiver -> GPS fixes")
    gps.add_argument(
        "--source",
        required=True,
        help="file:PATH, udp:PORT (10110), tcp:HOST:PORT or serial:DEVICE[:BAUD]",
    )
    gps.add_argument("--config", default="nautilus", help="vessel config (frame, key prefix)")
    gps.add_argument("--record", help="write a recording here instead of publishing")
    gps.add_argument("--uere", type=float, default=3.0, help="m, for the HDOP fallback")
    gps.add_argument(
        "--idle-timeout",
        type=float,
        help="s without data before a UDP/serial source counts as ended",
    )
    _add_client_options(gps)
    gps.set_defaults(run=_gps_command)

    imu = kinds.add_parser("imu", help="IMU CSV lines -> IMU sample batches (+ AHRS attitude)")
    imu.add_argument(
        "--source",
        required=True,
        help="file:PATH, udp:PORT, tcp:HOST:PORT or serial:DEVICE[:BAUD]; CSV layout in the docs",
    )
    imu.add_argument("--config", default="nautilus", help="vessel config (IMU frame, prefix)")
    imu.add_argument("--record", help="write a recording here instead of publishing")
    imu.add_argument("--batch", type=int, default=10, help="samples per published message")
    imu.add_argument(
        "--attitude-rate", type=float, default=50.0, help="Hz, most AHRS orientations sent"
    )
    imu.add_argument(
        "--idle-timeout", type=float, help="s without data before a stream counts as ended"
    )
    _add_client_options(imu)
    imu.set_defaults(run=_imu_command)

    docks = kinds.add_parser("docks", help="LiDAR dock detector over PCD scans")
    docks.add_argument("--clouds", required=True, help="folder of <stamp>.pcd scans")
    docks.add_argument("--config", default="nautilus")
    docks.add_argument("--detector", default="lidar_docks", help="detector name in the config")
    docks.add_argument("--noise-sigma", type=float, default=0.05, help="m, LiDAR point noise")
    docks.add_argument("--roll", type=float, default=0.0, help="rad, sensor roll (levelling)")
    docks.add_argument("--pitch", type=float, default=0.0, help="rad, sensor pitch")
    docks.add_argument("--record", help="write a recording here instead of publishing")
    _add_client_options(docks)
    docks.set_defaults(run=_docks_command)

    vessels = kinds.add_parser("vessels", help="camera vessel/buoy detector (ONNX YOLO + LiDAR)")
    vessels.add_argument("--model", required=True, help="YOLO exported to ONNX")
    vessels.add_argument("--images", required=True, help="folder of <stamp>.png images")
    vessels.add_argument("--clouds", required=True, help="folder of <stamp>.pcd LiDAR scans")
    vessels.add_argument("--classes", default="vessel,buoy", help="the model's class names")
    vessels.add_argument("--config", default="nautilus")
    vessels.add_argument("--detector", default="camera_objects")
    _add_client_options(vessels)
    vessels.set_defaults(run=_vessels_command)

    run = verbs.add_parser("run", help="the daemon: Zenoh in, estimator, Zenoh out")
    run.add_argument("--config", default="nautilus", help="vessel config name or TOML path")
    run.add_argument("--data-dir", help="recording and recovery folder (default from config)")
    run.add_argument("--listen", help="override the Zenoh listen endpoint")
    run.set_defaults(run=_run_command)

    query = verbs.add_parser("query", help="query a running daemon like an autopilot would")
    query.add_argument("what", choices=["map", "pose", "obstacles", "graph", "status"])
    query.add_argument("--parameters", help="selector parameters, e.g. trajectory=true")
    query.add_argument("--json", action="store_true", help="print the raw JSON reply")
    _add_client_options(query)
    query.set_defaults(run=_query_command)

    publish = verbs.add_parser("publish", help="play a recording into a running daemon")
    publish.add_argument("recording")
    publish.add_argument("--speed", type=float, default=1.0, help="x real time; 0 = no pacing")
    _add_client_options(publish)
    publish.set_defaults(run=_publish_command)

    demo = verbs.add_parser("demo", help="simulate a harbor scenario, estimate, report")
    demo.add_argument("--scenario", default="thesis-moving-ship")
    demo.add_argument("--out", help="results folder (default: runs/<timestamp>-<scenario>)")
    demo.add_argument("--speed", type=float, default=20.0, help="x real time")
    demo.set_defaults(run=_demo_command)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "connect", "absent") is None:
        args.connect = ["tcp/127.0.0.1:7447"]
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        args.run(args)
    except SlamError as error:
        print(f"slam: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
