"""Raw sensor data over Zenoh, for detector front-ends that do not read files: point clouds and
camera images under `<prefix>/raw/<sensor>` (docs/protocol.md).

A sample's payload is the data itself (float32 little-endian x y z rows for a cloud, a PNG or
JPEG file for an image); its attachment is a small JSON header with the schema, the capture
stamp (s since epoch) and the frame. Subscribers keep only the newest few samples: a detector
that falls behind should skip stale frames, not fall further behind (the thesis's slow detector
put a false vessel on its map).
"""

from __future__ import annotations

import json
import logging
import queue
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import zenoh

from slam.errors import SlamError
from transport.wire import strict_json

log = logging.getLogger(__name__)

CLOUD_SCHEMA = "asv.point_cloud/1"
IMAGE_SCHEMA = "asv.image/1"


class RawDataError(SlamError):
    """A raw sensor sample that cannot be decoded."""


@dataclass(frozen=True)
class RawFrame:
    stamp: float  # capture time, s since epoch
    frame_id: str
    data: np.ndarray  # cloud (N, 3) float64 in frame_id, or image (H, W, 3) BGR uint8


def encode_cloud(stamp: float, frame_id: str, points: np.ndarray) -> tuple[bytes, bytes]:
    """(payload, attachment) of a cloud sample."""
    xyz = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    header = {"schema": CLOUD_SCHEMA, "stamp": stamp, "frame_id": frame_id, "points": len(xyz)}
    return xyz.tobytes(), strict_json.dumps(header).encode()


def encode_image(stamp: float, frame_id: str, image_bgr: np.ndarray) -> tuple[bytes, bytes]:
    """(payload, attachment) of an image sample, the image as PNG (lossless)."""
    ok, png = cv2.imencode(".png", image_bgr)
    if not ok:
        raise RawDataError("image could not be encoded as PNG")
    header = {"schema": IMAGE_SCHEMA, "stamp": stamp, "frame_id": frame_id, "format": "png"}
    return png.tobytes(), strict_json.dumps(header).encode()


def decode(payload: bytes, attachment: bytes | None) -> RawFrame:
    if attachment is None:
        raise RawDataError("no attachment: the JSON header (schema, stamp, frame_id) is missing")
    try:
        header = json.loads(attachment)
        schema, stamp, frame_id = header["schema"], float(header["stamp"]), header["frame_id"]
    except (ValueError, KeyError, TypeError) as error:
        raise RawDataError(f"bad header {attachment[:200]!r}: {error}") from None
    if not np.isfinite(stamp) or stamp <= 0:
        raise RawDataError(f"stamp {stamp} is not a time")
    if schema == CLOUD_SCHEMA:
        if len(payload) % 12 or len(payload) // 12 != header.get("points", len(payload) // 12):
            raise RawDataError(f"{len(payload)} bytes are not {header.get('points')} xyz rows")
        points = np.frombuffer(payload, dtype="<f4").reshape(-1, 3).astype(float)
        return RawFrame(stamp, frame_id, points[np.all(np.isfinite(points), axis=1)])
    if schema == IMAGE_SCHEMA:
        try:
            image = cv2.imdecode(np.frombuffer(payload, dtype=np.uint8), cv2.IMREAD_COLOR)
        except cv2.error:  # an empty buffer, among others
            image = None
        if image is None:
            raise RawDataError("payload is not a PNG/JPEG image")
        return RawFrame(stamp, frame_id, image)
    raise RawDataError(f"unknown schema {schema!r}, expected {CLOUD_SCHEMA} or {IMAGE_SCHEMA}")


Decoder = Callable[[bytes, bytes | None], RawFrame]


class RawSubscriber:
    """Subscribes to a raw key; the callback only enqueues, `get` decodes (asv-slam's own raw
    schemas, or what `decoder` reads: a ROS 2 driver's messages). Holds at most `keep` samples:
    when the consumer is slower than the sensor, the oldest are dropped and counted."""

    def __init__(
        self, session: zenoh.Session, key: str, keep: int = 2, decoder: Decoder | None = None
    ) -> None:
        self.key = key
        self._decode = decoder or decode
        self.dropped = 0
        self.errors = 0
        self._queue: queue.Queue[tuple[bytes, bytes | None]] = queue.Queue(maxsize=keep)
        self._subscriber = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        item = (sample.payload.to_bytes(), attachment)
        while True:
            try:
                self._queue.put_nowait(item)
                return
            except queue.Full:
                try:
                    self._queue.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout: float | None) -> RawFrame | None:
        """The oldest held frame, or None if none came within `timeout` s. Undecodable samples
        are counted, logged and skipped."""
        while True:
            try:
                payload, attachment = self._queue.get(timeout=timeout)
            except queue.Empty:
                return None
            try:
                return self._decode(payload, attachment)
            except RawDataError as error:
                self.errors += 1
                log.warning("skipped a sample on %s: %s", self.key, error)

    def close(self) -> None:
        self._subscriber.undeclare()
