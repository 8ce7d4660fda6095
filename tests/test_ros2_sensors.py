"""ROS 2 drivers' clouds and images (PointCloud2, Image, CompressedImage as CDR) read as the
detector front-ends' raw frames; what cannot be read is a RawDataError, never a crash."""

import numpy as np
import pytest

from tests.ros_factories import cdr, compressed_image, image, point_cloud2
from transport.ros2.sensors import (
    CLOUD_TYPE,
    COMPRESSED_TYPE,
    IMAGE_TYPE,
    decode_frame,
    image_type,
)
from transport.wire.raw import RawDataError

STAMP = 1_760_000_000.25
FRAMES = {"os_sensor": "lidar", "camera_optical": "camera"}


def _points(count=41, seed=0):
    return np.random.default_rng(seed).uniform(-60, 60, (count, 3))


@pytest.mark.parametrize("big_endian", [False, True])
def test_a_padded_organized_cloud_gives_its_finite_points(big_endian):
    points = _points()
    cloud = point_cloud2(STAMP, "os_sensor", points, big_endian=big_endian)
    frame = decode_frame(cdr(cloud, CLOUD_TYPE), CLOUD_TYPE, FRAMES)
    assert frame.stamp == pytest.approx(STAMP, abs=1e-9)
    assert frame.frame_id == "lidar"
    # float32 on the wire; the odd count's NaN filler is dropped.
    np.testing.assert_allclose(frame.data, points.astype(np.float32), atol=0)


def test_a_cloud_without_z_or_with_integer_coordinates_is_refused():
    cloud = point_cloud2(STAMP, "os_sensor", _points())
    no_z = type(cloud)(**{**cloud.__dict__, "fields": cloud.fields[:2]})
    with pytest.raises(RawDataError, match=r"without field\(s\) \['z'\]"):
        decode_frame(cdr(no_z, CLOUD_TYPE), CLOUD_TYPE, FRAMES)
    field = type(cloud.fields[0])
    integer = [field(name=f.name, offset=f.offset, datatype=5, count=1) for f in cloud.fields]
    as_int = type(cloud)(**{**cloud.__dict__, "fields": integer})
    with pytest.raises(RawDataError, match="not FLOAT32/FLOAT64"):
        decode_frame(cdr(as_int, CLOUD_TYPE), CLOUD_TYPE, FRAMES)
    short = type(cloud)(**{**cloud.__dict__, "data": cloud.data[:100]})
    with pytest.raises(RawDataError, match="bytes"):
        decode_frame(cdr(short, CLOUD_TYPE), CLOUD_TYPE, FRAMES)


def _picture():
    rng = np.random.default_rng(1)
    return rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8"])
def test_a_raw_colour_image_is_bgr_whatever_its_channel_order(encoding):
    picture = _picture()
    message = image(STAMP, "camera_optical", picture, encoding)
    frame = decode_frame(cdr(message, IMAGE_TYPE), IMAGE_TYPE, FRAMES)
    assert frame.frame_id == "camera"
    np.testing.assert_array_equal(frame.data, picture)


def test_a_mono_image_is_grey_bgr_and_a_16_bit_one_is_refused():
    picture = _picture()
    mono = decode_frame(cdr(image(STAMP, "c", picture, "mono8"), IMAGE_TYPE), IMAGE_TYPE, {})
    assert mono.data.shape == picture.shape
    assert np.all(mono.data[..., 0] == mono.data[..., 2])
    deep = image(STAMP, "c", picture, "bgr8")
    deep = type(deep)(**{**deep.__dict__, "encoding": "16UC1"})
    with pytest.raises(RawDataError, match="16UC1"):
        decode_frame(cdr(deep, IMAGE_TYPE), IMAGE_TYPE, {})


def test_a_compressed_image_decodes_and_garbage_in_it_is_refused():
    picture = _picture()
    message = compressed_image(STAMP, "camera_optical", picture)
    frame = decode_frame(cdr(message, COMPRESSED_TYPE), COMPRESSED_TYPE, FRAMES)
    np.testing.assert_array_equal(frame.data, picture)  # PNG: lossless
    garbage = type(message)(**{**message.__dict__, "data": np.arange(50, dtype=np.uint8)})
    with pytest.raises(RawDataError, match="not a JPEG or PNG"):
        decode_frame(cdr(garbage, COMPRESSED_TYPE), COMPRESSED_TYPE, FRAMES)


def test_bad_cdr_and_a_stamp_of_zero_are_refused():
    with pytest.raises(RawDataError, match="not a CDR"):
        decode_frame(b"\x00\x01\x00\x00garbage", CLOUD_TYPE, FRAMES)
    unstamped = point_cloud2(0.0, "os_sensor", _points())
    with pytest.raises(RawDataError, match="not a time"):
        decode_frame(cdr(unstamped, CLOUD_TYPE), CLOUD_TYPE, FRAMES)


def test_image_transport_names_say_which_image_type():
    assert image_type("/camera/image_raw") == IMAGE_TYPE
    assert image_type("/camera/image_raw/compressed") == COMPRESSED_TYPE
