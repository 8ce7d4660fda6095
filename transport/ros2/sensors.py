"""ROS 2 driver clouds and images for the detector front-ends: sensor_msgs/PointCloud2 (an
Ouster or Velodyne driver's), sensor_msgs/Image and sensor_msgs/CompressedImage (a camera
driver's, raw or through image_transport's `compressed`) as the front-ends' raw frames.

`header.stamp` is the capture time and `header.frame_id` maps through `ros2.frames`, as for the
daemon's inputs. What cannot be read as the topic's type (a bad CDR buffer, a cloud without
float x/y/z, an image encoding that is not 8-bit colour or mono) is a `RawDataError`: the
front-end counts it, logs it and goes on.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from transport.ros2.messages import frame_of, stamp_of, typestore
from transport.wire.raw import RawDataError, RawFrame

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"

# sensor_msgs/PointField datatypes -> numpy, for the coordinates (drivers send FLOAT32).
POINT_FIELD_TYPES = {7: "f4", 8: "f8"}
# sensor_msgs/Image encodings -> how to make 8-bit BGR of them.
IMAGE_CONVERSIONS = {
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
    "mono8": (1, cv2.COLOR_GRAY2BGR),
}


def image_type(topic: str) -> str:
    """image_transport's naming: `<camera>/compressed` carries CompressedImage, else Image."""
    return COMPRESSED_TYPE if topic.rstrip("/").endswith("/compressed") else IMAGE_TYPE


def decode_frame(payload: bytes, type_name: str, frames: Mapping[str, str]) -> RawFrame:
    """A CDR payload of `type_name` -> a raw frame: cloud (N, 3) in its frame, finite points
    only, or image (H, W, 3) BGR uint8."""
    try:
        ros = typestore().deserialize_cdr(payload, type_name)
    except Exception as error:  # rosbags raises what its parser meets: a short or bad buffer
        raise RawDataError(f"not a CDR {type_name}: {error}") from None
    return frame_of_message(ros, type_name, frames)


def frame_of_message(ros, type_name: str, frames: Mapping[str, str]) -> RawFrame:
    """A deserialized cloud or image message (from CDR, or from a bag) -> a raw frame."""
    if type_name == CLOUD_TYPE:
        data = cloud_points(ros)
    elif type_name == IMAGE_TYPE:
        data = image_bgr(ros)
    elif type_name == COMPRESSED_TYPE:
        data = compressed_bgr(ros)
    else:
        raise RawDataError(f"{type_name} is not a cloud or image type")
    stamp = stamp_of(ros.header)
    if not np.isfinite(stamp) or stamp <= 0:
        raise RawDataError(f"header.stamp {stamp} is not a time")
    return RawFrame(stamp, frame_of(ros.header, frames), data)


def cloud_points(cloud) -> np.ndarray:
    """x, y, z of a PointCloud2 as (N, 3) float64, organized or not, rows padded or not;
    NaN points (an organized cloud's no-returns) dropped."""
    fields = {field.name: field for field in cloud.fields}
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise RawDataError(f"PointCloud2 without field(s) {missing}: has {sorted(fields)}")
    order = ">" if cloud.is_bigendian else "<"
    formats = []
    for axis in "xyz":
        kind = POINT_FIELD_TYPES.get(fields[axis].datatype)
        if kind is None:
            raise RawDataError(f"PointCloud2 field {axis} is not FLOAT32/FLOAT64")
        formats.append(order + kind)
    offsets = [fields[axis].offset for axis in "xyz"]
    dtype = np.dtype(
        {"names": list("xyz"), "formats": formats, "offsets": offsets, "itemsize": cloud.point_step}
    )
    width, height = int(cloud.width), int(cloud.height)
    data = np.asarray(cloud.data, dtype=np.uint8)
    if cloud.point_step < dtype.itemsize or cloud.row_step < width * cloud.point_step:
        raise RawDataError("PointCloud2 point_step/row_step too small for its fields")
    if len(data) < height * cloud.row_step:
        raise RawDataError(f"PointCloud2 has {len(data)} bytes, {height} rows need more")
    rows = data[: height * cloud.row_step].reshape(height, cloud.row_step)
    packed = np.ascontiguousarray(rows[:, : width * cloud.point_step]).reshape(-1)
    points = packed.view(dtype)
    xyz = np.column_stack([points[axis].astype(float) for axis in "xyz"])
    return xyz[np.all(np.isfinite(xyz), axis=1)]


def image_bgr(image) -> np.ndarray:
    """A raw Image in one of the 8-bit encodings as BGR, rows padded or not."""
    conversion = IMAGE_CONVERSIONS.get(image.encoding)
    if conversion is None:
        raise RawDataError(
            f"image encoding {image.encoding!r} not supported: one of {sorted(IMAGE_CONVERSIONS)}"
        )
    channels, code = conversion
    height, width, step = int(image.height), int(image.width), int(image.step)
    data = np.asarray(image.data, dtype=np.uint8)
    if step < width * channels or len(data) < height * step or not height * width:
        raise RawDataError(f"{image.encoding} image {width}x{height}: step or size do not fit")
    pixels = data[: height * step].reshape(height, step)[:, : width * channels]
    pixels = np.ascontiguousarray(pixels).reshape(height, width, channels)
    return pixels if code is None else cv2.cvtColor(pixels, code)


def compressed_bgr(image) -> np.ndarray:
    """A CompressedImage (JPEG or PNG) decoded as BGR."""
    data = np.asarray(image.data, dtype=np.uint8)
    decoded = cv2.imdecode(data, cv2.IMREAD_COLOR) if len(data) else None
    if decoded is None:
        raise RawDataError(f"CompressedImage ({image.format!r}) is not a JPEG or PNG")
    return decoded
