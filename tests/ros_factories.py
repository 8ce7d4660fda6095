"""ROS 2 sensor messages as drivers send them, built with rosbags' types: an Ouster-like
PointCloud2 (x y z intensity, padded points and rows, NaN no-returns), Image and
CompressedImage."""

import cv2
import numpy as np

from transport.ros2.messages import ros_header, typestore
from transport.ros2.sensors import CLOUD_TYPE, COMPRESSED_TYPE, IMAGE_TYPE

POINT_STEP = 24  # x y z intensity (float32) and 8 bytes of padding, as Ouster's driver pads


def point_cloud2(stamp: float, frame: str, points: np.ndarray, big_endian=False, row_pad=4):
    """`points` (N, 3) as a 2-row organized PointCloud2 (a NaN point added when N is odd)."""
    types = typestore().types
    points = np.asarray(points, dtype=float)
    if len(points) % 2:
        points = np.vstack([points, np.full(3, np.nan)])
    height, width = 2, len(points) // 2
    order = ">" if big_endian else "<"
    record = np.zeros(
        len(points),
        np.dtype(
            {
                "names": ["x", "y", "z", "intensity"],
                "formats": [order + "f4"] * 4,
                "offsets": [0, 4, 8, 16],
                "itemsize": POINT_STEP,
            }
        ),
    )
    for index, axis in enumerate("xyz"):
        record[axis] = points[:, index]
    record["intensity"] = 100.0
    row_step = width * POINT_STEP + row_pad
    rows = np.zeros((height, row_step), np.uint8)
    rows[:, : width * POINT_STEP] = record.view(np.uint8).reshape(height, -1)
    field = types["sensor_msgs/msg/PointField"]
    offsets = {"x": 0, "y": 4, "z": 8, "intensity": 16}
    fields = [field(name=n, offset=o, datatype=7, count=1) for n, o in offsets.items()]
    return types[CLOUD_TYPE](
        header=ros_header(stamp, frame),
        height=height,
        width=width,
        fields=fields,
        is_bigendian=big_endian,
        point_step=POINT_STEP,
        row_step=row_step,
        data=rows.ravel(),
        is_dense=False,
    )


def image(stamp: float, frame: str, bgr: np.ndarray, encoding="rgb8", row_pad=8):
    """A raw Image of a BGR array in `encoding` (rgb8, bgr8 or mono8), rows padded."""
    converted = {
        "rgb8": lambda: cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
        "bgr8": lambda: bgr,
        "mono8": lambda: cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)[:, :, None],
    }[encoding]()
    height, width, channels = converted.shape
    step = width * channels + row_pad
    rows = np.zeros((height, step), np.uint8)
    rows[:, : width * channels] = converted.reshape(height, -1)
    return typestore().types[IMAGE_TYPE](
        header=ros_header(stamp, frame),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
        data=rows.ravel(),
    )


def compressed_image(stamp: float, frame: str, bgr: np.ndarray, fmt="png"):
    ok, data = cv2.imencode(f".{fmt}", bgr)
    assert ok
    return typestore().types[COMPRESSED_TYPE](
        header=ros_header(stamp, frame), format=fmt, data=data.ravel()
    )


def cdr(message, type_name: str) -> bytes:
    return bytes(typestore().serialize_cdr(message, type_name))
