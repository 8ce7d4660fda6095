"""Each sensor front-end as a job: input from files, line streams or raw data over Zenoh
(`transport.wire.raw`); output to the daemon over Zenoh or to a recording. The `slam frontend`
verbs only parse their arguments into these calls; each job returns its counts."""

from __future__ import annotations

import contextlib
import datetime as dt
import logging
import signal
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from frontends.ais import AisDecoder, run_ais
from frontends.gps import run_gps
from frontends.imu import ImuCsvParser, run_imu
from frontends.nmea import NmeaAssembler
from frontends.pose_aids import CloudHistory, ego_motion, sensor_attitude
from frontends.sources import open_source
from slam.errors import SlamError
from slam.measurements import FeatureArray
from transport.service.client import SlamClient
from transport.service.config import ServiceConfig
from transport.service.pacing import Pacer
from transport.wire import strict_json
from transport.wire.raw import RawFrame, RawSubscriber
from transport.wire.recording import RecordingWriter
from transport.wire.schema import (
    Message,
    PoseMsg,
    encode,
    from_measurement,
    from_measurements,
    key_for,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Output:
    """Where a front-end's messages go: a recording when `record` is set, else the daemon at
    `connect` (waited for up to `timeout` s)."""

    record: Path | None = None
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    timeout: float = 10.0


@dataclass(frozen=True)
class RawStream:
    """Raw frames over Zenoh: asv-slam's own (`asv.point_cloud/1`, `asv.image/1`) on a key under
    the daemon's prefix, or a ROS 2 driver's topic (`ros_type` set: PointCloud2, Image or
    CompressedImage as CDR) on its own key; how many newest frames are held when the detector
    falls behind, and when the stream counts as ended."""

    key: str
    keep: int = 2
    max_frames: int | None = None
    idle_timeout: float | None = None
    ros_type: str | None = None
    ros_frames: tuple[tuple[str, str], ...] = ()  # ROS frame_id -> the vessel's frame

    def subscribe(self, client: SlamClient, keep: int | None = None) -> RawSubscriber:
        keep = self.keep if keep is None else keep
        if self.ros_type is None:
            return RawSubscriber(client.session, f"{client.prefix}/{self.key}", keep)
        from transport.ros2.sensors import decode_frame

        frames = dict(self.ros_frames)

        def decoder(payload: bytes, _attachment: bytes | None) -> RawFrame:
            return decode_frame(payload, self.ros_type, frames)

        return RawSubscriber(client.session, self.key, keep, decoder)


@dataclass(frozen=True)
class LineInput:
    """A line source (`file:`, `udp:`, `tcp:`, `serial:`), paced at `pace` x its stamps (0: at
    once)."""

    source: str
    idle_timeout: float | None = None
    pace: float = 0.0


def gps_frontend(
    config: ServiceConfig,
    lines: LineInput,
    output: Output,
    uere: float,
    date: dt.date | None = None,
    declination_deg: float | None = None,
    pashr_attitude: bool = False,
) -> dict:
    """NMEA 0183 -> GPS fixes (and heading; with `pashr_attitude`, PASHR's attitude of the
    config's attitude frame). A source that gave no fix at all is an error, with what it did
    give."""
    assembler = NmeaAssembler(
        frame_id=config.gps.frame_id,
        uere=uere,
        date=date,
        declination_deg=declination_deg,
        attitude_frame_id=config.attitude.frame_id if pashr_attitude else None,
    )
    source = open_source(lines.source, timeout=lines.idle_timeout)
    pacer = Pacer(lines.pace)
    with _output(output, config) as (emit, _):
        run_gps(source, _paced(pacer, emit, assembler.counts), assembler)
    counts = {"counts": dict(assembler.counts), "covariance": dict(assembler.sources)}
    if not assembler.counts["fixes"]:
        raise SlamError(f"{lines.source} gave no GPS fix: {strict_json.dumps(counts)}")
    return counts


def ais_frontend(config: ServiceConfig, lines: LineInput, output: Output) -> dict:
    """AIS receiver sentences -> AIS reports. A source that gave no report at all is an error,
    with what it did give."""
    decoder = AisDecoder()
    source = open_source(lines.source, timeout=lines.idle_timeout)
    pacer = Pacer(lines.pace)
    with _output(output, config) as (emit, _):
        run_ais(source, _paced(pacer, emit, decoder.counts), decoder)
    counts = {"counts": dict(decoder.counts)}
    if not decoder.counts["reports"]:
        raise SlamError(f"{lines.source} gave no AIS report: {strict_json.dumps(counts)}")
    return counts


def imu_frontend(
    config: ServiceConfig, lines: LineInput, output: Output, batch: int, attitude_rate: float
) -> dict:
    """IMU CSV -> batches of `batch` samples, plus AHRS attitude at most `attitude_rate` Hz."""
    parser = ImuCsvParser(frame_id=config.imu.frame_id, attitude_rate=attitude_rate)
    source = open_source(lines.source, timeout=lines.idle_timeout)
    pacer = Pacer(lines.pace)
    with _output(output, config) as (emit, _):

        def send_samples(samples) -> None:
            pacer.wait(samples[-1].stamp)  # a batch leaves once its newest sample is due
            try:
                emit(from_measurements(samples))
            except ValueError:  # one sample the schema refuses: the others still go
                for sample in samples:
                    _send(emit, parser.counts, from_measurement, sample)

        run_imu(source, send_samples, _paced(pacer, emit, parser.counts), parser, batch=batch)
    return {"counts": dict(parser.counts)}


def dock_frontend(
    config: ServiceConfig,
    clouds: Path | RawStream,
    output: Output,
    detector_name: str,
    detector_config,
    fallback_attitude: tuple[float, float] = (0.0, 0.0),
) -> dict:
    """Dock detector over a folder of `<stamp>.pcd` scans or clouds over Zenoh. Over Zenoh each
    cloud is levelled with the daemon's latest attitude; else with `fallback_attitude` (roll,
    pitch in rad)."""
    # open3d loads only in the front-end that uses it, not in every process that builds the CLI.
    from frontends.clouds import read_pcd_folder
    from frontends.docks import DockDetector

    detector = DockDetector(detector_config)
    frame_id = config.detectors[detector_name].frame_id
    mount = config.vessel.frames[frame_id].rotation_xyzw
    latest: deque[PoseMsg] = deque(maxlen=1)
    sent = 0
    with _output(output, config) as (emit, client):
        subscription = None
        if isinstance(clouds, RawStream):
            subscription = _connected(client).subscribe_pose(latest.append)
            scans = ((f.stamp, f.data) for f in _raw_frames(client, clouds, detector_name))
        else:
            scans = read_pcd_folder(clouds)
        for stamp, points in scans:
            pose = latest[-1].quaternion_xyzw if latest else None
            roll, pitch = sensor_attitude(pose, mount, fallback_attitude)
            features = tuple(detector.detect(points, roll, pitch))
            emit(from_measurement(FeatureArray(stamp, detector_name, frame_id, features)))
            sent += 1
        if subscription is not None:
            subscription.undeclare()
    return {"frames": sent}


@dataclass(frozen=True)
class CameraInput:
    """Images with the LiDAR clouds beside them: two folders (`<stamp>.png`, `<stamp>.pcd`) or
    two raw streams, an image waiting up to `cloud_wait` s for a cloud captured after it."""

    images: Path | RawStream
    clouds: Path | RawStream
    cloud_wait: float = 0.15


def vessel_frontend(
    config: ServiceConfig,
    camera: CameraInput,
    output: Output,
    model: str,
    detector_name: str,
    detector_config,
) -> dict:
    """Camera detector (an ONNX YOLO) with depth from the LiDAR cloud nearest in time, moved by
    the vessel's ego-motion from the daemon's pose."""
    from frontends.vessels import CameraCalibration, DepthFusion, VesselDetector

    if isinstance(camera.images, RawStream) != isinstance(camera.clouds, RawStream):
        raise SlamError("give image and cloud folders, or image and cloud streams over Zenoh")
    detector = VesselDetector(model, detector_config)
    fusion = DepthFusion(CameraCalibration(), detector_config)
    frame_id = config.detectors[detector_name].frame_id
    mount = config.vessel.frames["lidar"].rotation_xyzw
    latest: deque[PoseMsg] = deque(maxlen=1)
    history = CloudHistory()
    sent = 0
    with _output(output, config) as (emit, client):
        subscription = _connected(client).subscribe_pose(latest.append)
        for stamp, image in _camera_frames(client, camera, history, detector_name):
            nearest = history.nearest(stamp)
            if nearest is None:
                continue
            pose = latest[-1] if latest else None
            motion = ego_motion(pose and pose.quaternion_xyzw, pose and pose.velocity, mount)
            features = fusion.fuse(detector.detect(image), nearest[1], stamp, nearest[0], motion)
            emit(from_measurement(FeatureArray(stamp, detector_name, frame_id, tuple(features))))
            sent += 1
        subscription.undeclare()
    return {"frames": sent}


def _camera_frames(client, camera: CameraInput, history: CloudHistory, detector_name: str):
    import cv2

    from frontends.clouds import read_pcd_folder

    if isinstance(camera.images, RawStream):
        yield from _zenoh_images(client, camera, history, detector_name)
        return
    for stamp, points in read_pcd_folder(camera.clouds):
        history.add(stamp, points)
    paths = sorted(camera.images.glob("*.png"), key=lambda p: float(p.stem))
    for path in paths:
        yield float(path.stem), cv2.imread(str(path))


def _zenoh_images(client, camera: CameraInput, history: CloudHistory, detector_name: str):
    """Images over Zenoh; clouds collected beside them, so the nearest cloud can come from
    either side of an image."""
    clouds = camera.clouds.subscribe(client, keep=20)
    try:
        for image in _raw_frames(client, camera.images, detector_name):
            deadline = time.monotonic() + camera.cloud_wait
            while True:
                frame = clouds.get(timeout=0.0)
                if frame is not None:
                    history.add(frame.stamp, frame.data)
                if frame is None and (history.newest >= image.stamp or time.monotonic() > deadline):
                    break
                if frame is None:
                    time.sleep(0.005)  # waiting on the LiDAR, with a deadline
            yield image.stamp, image.data
    finally:
        clouds.close()


@contextlib.contextmanager
def _output(output: Output, config: ServiceConfig):
    """Yields (emit, client); client is None when recording."""
    if output.record is not None:
        with RecordingWriter(output.record, config.vessel.name) as writer:
            yield (lambda message: writer.write(message, received=time.time())), None
        return
    with SlamClient(list(output.connect), config.daemon.prefix) as client:
        client.wait_alive(output.timeout)
        publishers: dict = {}

        def emit(message: Message) -> None:
            key = key_for(message)
            if key not in publishers:
                publishers[key] = client.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))

        yield emit, client


def _connected(client: SlamClient | None) -> SlamClient:
    if client is None:
        raise SlamError("this front-end needs a daemon connection (its pose), not a recording")
    return client


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def _raw_frames(client: SlamClient | None, stream: RawStream, name: str) -> Iterator[RawFrame]:
    """Frames from `<prefix>/<key>` until a signal, `idle_timeout` s without data, or
    `max_frames`."""
    client = _connected(client)
    stop = _stop_on_signals()
    subscriber = stream.subscribe(client)
    # Declared once subscribed: a sensor driver (or a test) may wait on it before sending.
    token = client.session.liveliness().declare_token(f"{client.prefix}/frontends/{name}/alive")
    taken, idle_since = 0, time.monotonic()
    try:
        while not stop.is_set() and (stream.max_frames is None or taken < stream.max_frames):
            frame = subscriber.get(timeout=0.1)
            if frame is None:
                if stream.idle_timeout and time.monotonic() - idle_since > stream.idle_timeout:
                    return
                continue
            idle_since = time.monotonic()
            taken += 1
            yield frame
    finally:
        token.undeclare()
        subscriber.close()
        if subscriber.dropped or subscriber.errors:
            log.warning(
                "%s: %d frames dropped, %d bad", stream.key, subscriber.dropped, subscriber.errors
            )


def _paced(pacer: Pacer, emit: Callable[[Message], None], counts: Counter) -> Callable:
    """A sink that sends each measurement once its stamp is due."""

    def send(measurement) -> None:
        pacer.wait(measurement.stamp)
        _send(emit, counts, from_measurement, measurement)

    return send


def _send(emit: Callable[[Message], None], counts: Counter, convert: Callable, value) -> None:
    """What the wire schema refuses (a parsed value out of its range) is counted, not sent: a
    front-end never stops on one bad reading."""
    try:
        message = convert(value)
    except ValueError as error:
        counts["refused_by_schema"] += 1
        log.warning("not sent, the schema refuses it: %s", str(error).splitlines()[:3])
        return
    emit(message)
