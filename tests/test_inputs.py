"""The daemon's input queue is bounded in bytes as well as in messages."""

import queue

import pytest

from transport.service.inputs import Input, InputQueue


def _item(size: int) -> Input:
    return Input("asv/nautilus/sensors/imu", b"x" * size, "application/json", 0.0)


def test_bounded_by_bytes_and_by_count():
    inputs = InputQueue(maxsize=100, max_bytes=10 * 2**20)
    for _ in range(10):
        inputs.put_nowait(_item(2**20 - 100))
    with pytest.raises(queue.Full):  # the 11th MiB: 782 MB peaked here with a count bound only
        inputs.put_nowait(_item(2**20))
    inputs.put_nowait(_item(500))  # what still fits
    assert inputs.qsize() == 11 and inputs.bytes == 10 * (2**20 - 100) + 500
    inputs.get_nowait()
    assert inputs.bytes == 9 * (2**20 - 100) + 500
    small = InputQueue(maxsize=3, max_bytes=2**20)
    for _ in range(3):
        small.put_nowait(_item(1))
    with pytest.raises(queue.Full):
        small.put_nowait(_item(1))


def test_one_oversize_payload_reaches_the_decoder_to_be_refused_with_its_reason():
    inputs = InputQueue(maxsize=10, max_bytes=2**20)
    inputs.put_nowait(_item(3 * 2**20))
    assert inputs.get(timeout=1).payload == b"x" * (3 * 2**20) and inputs.bytes == 0
